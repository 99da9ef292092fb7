"""Memory estimated before it is allocated (``adjust.size_limits``) and special files
refused before they are read (``adjust.tables.regular_file``).

A design, render, measurement or adjustment whose estimate exceeds the limit is refused
at once with one line giving the estimate and the limit, and leaves nothing behind; the
limit comes from --memory-limit, KEMBLA_MEMORY_LIMIT_GB or half the physical memory.
The estimates are checked against the real peaks of moderate runs: numpy's allocations
(``tracemalloc``) of the visibility check, of adjustments and of a measurement, and the
growth of a process's resident size (``ru_maxrss``) from one large render to a larger
one, where Mitsuba allocates outside numpy. A FIFO given as a table must not block: it runs in a subprocess with a
timeout, so that a hang fails the test instead of blocking the suite."""

import os
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust import size_limits
from kembla.adjust.errors import InputError
from kembla.experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-ring.toml"
DBAT = ROOT / "examples" / "dbat-camcal"
from cases_resources import HUGE_CAMERA


@pytest.fixture(autouse=True)
def _no_limit_left_over(monkeypatch):
    """Each test starts from the default limit and leaves none behind."""
    monkeypatch.delenv(size_limits.ENVIRONMENT_VARIABLE, raising=False)
    size_limits.set_memory_limit_gb(None)
    yield
    size_limits.set_memory_limit_gb(None)


def _error_lines(capsys, command):
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return [ln for ln in err.splitlines() if ln.startswith(f"kembla {command}: error:")]


def _study(tmp_path, *edits, name="s.toml") -> Path:
    text = STUDY.read_text(encoding="utf-8")
    for old, new in edits:
        assert old in text
        text = text.replace(old, new, 1)
    (tmp_path / name).write_text(text)
    return tmp_path / name


def _huge_camera(tmp_path) -> Path:
    return _study(tmp_path, ('catalogue = "machine_vision_2mp"', HUGE_CAMERA.replace("[camera]\n", "", 1)))


def _nothing_left(tmp_path, out="out"):
    """No --out folder, no staging folder, no cache/scene."""
    assert not (tmp_path / out).exists()
    assert not [p for p in tmp_path.iterdir() if ".staging-" in p.name]
    assert not list(tmp_path.rglob("scene"))


# -- refusals ---------------------------------------------------------------------------
def test_a_target_spacing_of_a_tenth_of_a_millimetre_is_refused_in_well_under_a_second(tmp_path, capsys):
    # 0.1 mm targets (0.012 mm ones would overlap, refused before any size is estimated), the same margin
    study = _study(tmp_path, ("spacing = 0.15", "spacing = 1e-4"), ("diameter = 0.012", "diameter = 1e-4\nmargin = 0.012"))
    import kembla.adjust.design.preanalysis  # noqa: F401  imports (scipy.stats) and the mesh code warm:
    from kembla.adjust.design.design_file import load_design
    load_design(STUDY)  # the time is the refusal's own
    t0 = time.perf_counter()
    rc = main(["design", str(study), "--out", str(tmp_path / "out"), "--memory-limit", "12"])
    took = time.perf_counter() - t0
    assert rc == 2 and took < 0.5, took
    (line,) = _error_lines(capsys, "design")
    # five 1 m faces less the 12 mm margin, at 0.1 mm: 5 x 9761^2 targets, seen from the ring's 8 stations
    assert "gives 4.8e8 targets x 8 stations" in line and 5 * 9761 ** 2 == pytest.approx(4.8e8, rel=0.01)
    assert line.endswith("the limit is 12 GB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)")
    _nothing_left(tmp_path)


@pytest.mark.parametrize("command", ["render", "measure"])
def test_a_camera_of_1e5_by_1e5_pixels_is_refused_and_leaves_nothing_behind(tmp_path, capsys, monkeypatch, command):
    study = _huge_camera(tmp_path)
    monkeypatch.chdir(tmp_path)
    if command == "measure":
        (tmp_path / "images").mkdir()
        (tmp_path / "images" / "R1.1.png").write_bytes(b"")
        (tmp_path / "m.toml").write_text('[images]\nfolder = "images"\n\n[identification]\nsource = "design"\n'
                                         f'design = "{study.name}"\n')
        argv = ["measure", "m.toml"]
    else:
        argv = ["render", study.name]
    t0 = time.perf_counter()
    assert main(argv + ["--out", "out", "--memory-limit", "12"]) == 2
    assert time.perf_counter() - t0 < 5
    (line,) = _error_lines(capsys, command)
    # 1e10 pixels: at least 1e10 bytes whatever the bytes per pixel
    assert "100000 x 100000 px" in line and "the limit is 12 GB" in line
    _nothing_left(tmp_path)


def test_the_design_of_a_huge_camera_runs_it_has_no_pixels(tmp_path, capsys):
    """The pre-analysis works on projections, not pixels: the format alone costs nothing."""
    study = _huge_camera(tmp_path)
    assert main(["design", str(study), "--out", str(tmp_path / "out"), "--no-pictures", "--quiet"]) == 0


def test_the_limit_from_the_environment_and_the_command_line(tmp_path, capsys, monkeypatch):
    out = str(tmp_path / "out")
    monkeypatch.setenv(size_limits.ENVIRONMENT_VARIABLE, "0.001")
    assert main(["design", str(STUDY), "--out", out, "--no-pictures", "--quiet"]) == 2
    (line,) = _error_lines(capsys, "design")
    assert "the limit is 1.0 MB" in line
    # the command line wins over the environment
    assert main(["design", str(STUDY), "--out", out, "--no-pictures", "--quiet", "--memory-limit", "12"]) == 0
    monkeypatch.delenv(size_limits.ENVIRONMENT_VARIABLE)
    assert main(["design", str(STUDY), "--out", out, "--no-pictures", "--quiet"]) == 0
    monkeypatch.setenv(size_limits.ENVIRONMENT_VARIABLE, "lots")
    assert main(["design", str(STUDY), "--out", out, "--no-pictures", "--quiet"]) == 2
    assert _error_lines(capsys, "design") == [
        "kembla design: error: environment variable KEMBLA_MEMORY_LIMIT_GB: 'lots' is not a positive number of GB"]


def test_the_default_limit_is_half_the_physical_memory_else_8_gb(monkeypatch):
    phys = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert size_limits.memory_limit_bytes() == pytest.approx(phys / 2)

    def no_sysconf(name):
        raise ValueError(name)
    monkeypatch.setattr(os, "sysconf", no_sysconf)
    assert size_limits.memory_limit_bytes() == 8e9


def test_the_refusal_line_names_the_parts_the_estimate_and_the_limit():
    size_limits.set_memory_limit_gb(12)
    size_limits.check_size({"visibility": 5e9, "the adjustment": 6e9}, "fits", "d.toml")  # 11 GB: fine
    with pytest.raises(InputError) as exc:
        size_limits.check_size({"visibility": 1.4e12, "the adjustment": 2.9e20}, "x gives y", "d.toml")
    assert str(exc.value) == ("d.toml: x gives y (about 1.4 TB for visibility and 2.9e20 B for the adjustment); "
                              "the limit is 12 GB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)")
    with pytest.raises(InputError, match="positive number"):
        size_limits.set_memory_limit_gb(float("nan"))


def test_the_adjustment_of_a_project_is_refused_before_it_starts(tmp_path, capsys):
    assert main(["adjust", str(DBAT / "project.toml"), "--out", str(tmp_path / "out"), "--memory-limit", "0.001"]) == 2
    (line,) = _error_lines(capsys, "adjust")
    # the numbers of the DBAT example (docs/dbat-camcal.md): 21 images, 100 points
    assert "2074 observations of 100 points in 21 images" in line
    _nothing_left(tmp_path)


def test_too_many_detection_windows_are_refused_before_they_are_cut(rng):
    from kembla.adjust.camera import Camera
    from kembla.measure.identify import Approximation
    from kembla.measure.run import MeasureOptions, measure_image
    img = np.full((400, 400), 100, np.uint16)
    img[10:390:19, 10:390:19] = 4000   # 400 lone bright pixels of 3 x 3 blobs after blurring
    img[11:390:19, 10:390:19] = 4000
    img[10:390:19, 11:390:19] = 4000
    img[11:390:19, 11:390:19] = 4000
    cam = Camera(c=10.0, width_px=400, height_px=400, pixel_pitch_mm=(0.01, 0.01))
    ap = Approximation(cam, np.eye(3), np.zeros(3), [], np.zeros((0, 3)))
    opts = MeasureOptions(min_area=4)
    rows, summary = measure_image(img, ap, "i", opts, "m.toml")
    assert summary["found"] == 400
    size_limits.set_memory_limit_gb(0.001)
    with pytest.raises(InputError, match=r"m.toml: image 'i': 400 detection windows of 12 x 12 px \(check"):
        measure_image(img, ap, "i", opts, "m.toml")


# -- the estimates against real peaks ---------------------------------------------------
def test_the_grid_estimate_bounds_the_targets_made():
    import trimesh
    from kembla.adjust.design import objects
    from kembla.adjust.design.targets import grid_target_count, grid_targets
    mesh = objects.build({"shape": "box", "extents": [1.0, 1.0, 1.0], "centre": [0, 0, 0.5]}, "t", ROOT)
    for spacing in (0.3, 0.1, 0.02):
        made = len(grid_targets(mesh, spacing, 0.012)[0])
        est = grid_target_count(mesh, spacing, 0.012)
        # six square faces, 1 m less the margins: (floor(0.976 / s) + 1)^2 grid points each
        assert est == 6 * (np.floor(0.976 / spacing) + 1) ** 2 == made
    # a triangle holds about half the grid points of its bounding square
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    made = len(grid_targets(tri, 0.01, 0.0)[0])
    assert made <= grid_target_count(tri, 0.01, 0.0) <= 2.1 * made


def _peak(fn, *args, **kw):
    """The peak of numpy's allocations (tracemalloc) during fn, above what was there."""
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        start = tracemalloc.get_traced_memory()[0]
        result = fn(*args, **kw)
        return result, tracemalloc.get_traced_memory()[1] - start
    finally:
        tracemalloc.stop()


def test_the_visibility_and_pre_analysis_estimates_are_within_a_factor_2(tmp_path, monkeypatch):
    from kembla.adjust.design import preanalysis
    from kembla.adjust.design.design_file import load_design
    from kembla.adjust.design.intersect import SIGHT_LINE_CHUNK
    from kembla.adjust.design.visibility import visibility
    d = load_design(_study(tmp_path, ("spacing = 0.15", "spacing = 0.02"), ("n = 8", "n = 32")))
    t = d.targets
    cams = [d.cameras[s.camera].camera for s in d.stations]
    R, X0 = np.array([s.R for s in d.stations]), np.array([s.X0 for s in d.stations])
    vis, peak = _peak(visibility, cams, R, X0, t.xyz, t.normal, t.diameter, d.triangles, d.margin_px,
                      d.max_incidence_deg, d.min_diameter_px)
    est = size_limits.visibility_bytes(len(R), len(t.ids), len(d.triangles), SIGHT_LINE_CHUNK)
    assert 0.5 < est / peak < 2, (est, peak)
    # the adjustment of the pre-analysis: its own peak against the estimate from its network
    d = load_design(_study(tmp_path, ("spacing = 0.15", "spacing = 0.05"), ("n = 8", "n = 32")))
    seen = {}
    real = preanalysis.run_adjustment

    def measured(net, **kw):
        result, seen["peak"] = _peak(real, net, **kw)
        seen["net"] = net
        return result
    monkeypatch.setattr(preanalysis, "run_adjustment", measured)
    preanalysis.analyse(d)
    net = seen["net"]
    est = size_limits.adjustment_bytes(len(net.obs_point), size_limits.camera_unknowns(net.n_images, net.n_blocks),
                                       net.n_points)
    assert 0.5 < est / seen["peak"] < 2, (est, seen["peak"])


def test_the_adjustment_estimate_of_the_dbat_project_is_within_a_factor_2():
    from kembla.adjust.project_file import load_project
    from kembla.adjust.run import adjust_project
    project = load_project(DBAT / "project.toml")
    net = project.net
    _, peak = _peak(adjust_project, project)   # with reliability: every observation's redundancy
    est = size_limits.adjustment_bytes(len(net.obs_point), size_limits.camera_unknowns(net.n_images, net.n_blocks),
                                       net.n_points)
    assert 0.5 < est / peak < 2, (est, peak)


def _max_rss_bytes(script: str, tmp_path: Path) -> list[float]:
    """Run ``script`` in a fresh interpreter (Mitsuba's memory is its own, not numpy's);
    it prints "maxrss" and ru_maxrss (kB) after each stage."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return [1e3 * float(ln.split()[1]) for ln in proc.stdout.splitlines() if ln.startswith("maxrss ")]


def test_the_measure_estimate_per_pixel_is_within_a_factor_2(tmp_path, rng, monkeypatch):
    """``kembla measure`` of a synthetic 16-bit image of 4000 x 3000 px (after one of
    200 x 150 px, which loads what every run loads): its peak of allocations per pixel
    against the estimate's bytes per pixel. OpenCV's arrays are numpy's, so tracemalloc
    sees them."""
    import cv2
    for w, h in ((200, 150), (4000, 3000)):
        _study(tmp_path, ('catalogue = "machine_vision_2mp"', f'c = 12.0\nwidth_px = {w}\nheight_px = {h}\n'
                          f'pixel_pitch_mm = {8.0 / w}'), name=f"d{w}.toml")
        img = rng.normal(1000, 20, (h, w))
        for cy, cx in rng.uniform(40, [h - 40, w - 40], (30, 2)).astype(int):   # a few bright discs
            cv2.circle(img, (int(cx), int(cy)), 5, 20000, -1)
        (tmp_path / f"i{w}").mkdir()
        cv2.imwrite(str(tmp_path / f"i{w}" / "R1.1.png"), img.astype(np.uint16))
        (tmp_path / f"m{w}.toml").write_text(f'[images]\nfolder = "i{w}"\n\n[identification]\nsource = "design"\n'
                                             f'design = "d{w}.toml"\n')
    del img
    monkeypatch.chdir(tmp_path)
    main(["measure", "m200.toml", "--out", "out200", "--quiet"])
    _, peak = _peak(main, ["measure", "m4000.toml", "--out", "out4000", "--quiet"])
    per_pixel = peak / (4000 * 3000)
    assert 0.5 < size_limits.MEASURE_BYTES_PER_PIXEL / per_pixel < 2, per_pixel


@pytest.mark.slow
def test_the_render_estimate_per_pixel_is_within_a_factor_2(tmp_path):
    """Full frames of 2048 x 1536 and then 4096 x 3072 px in one process: the growth of
    its peak resident size per added pixel (a small frame fits in memory the renderer
    holds anyway, so the first frame is large too), the peak reset before each frame
    where Linux allows it (one-time costs of the first frame not counted)."""
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: its film and memory differ")
    sizes = ((2048, 1536), (4096, 3072))
    for w, h in sizes:
        _study(tmp_path, ('catalogue = "machine_vision_2mp"', f'c = 12.0\nwidth_px = {w}\nheight_px = {h}\n'
                          f'pixel_pitch_mm = {8.0 / w}'), ("spp = 64", "spp = 1"), ("crop = true", "crop = false"),
               ("n = 8", "n = 1"), ("min_diameter_px = 4", "min_diameter_px = 0"),
               name=f"r{w}.toml")
    reset = Path("/proc/self/clear_refs").exists()  # Linux: the peak reset before each frame
    rss = _max_rss_bytes(f"""
        import resource
        from kembla.render.photographs import render_study
        for w, h in {sizes!r}:
            if {reset!r}:
                with open("/proc/self/clear_refs", "w") as f:
                    f.write("5")
            render_study(f"r{{w}}.toml", f"out{{w}}", True)
            if {reset!r}:
                print("maxrss", [ln.split()[1] for ln in open("/proc/self/status") if ln.startswith("VmHWM")][0])
            else:
                print("maxrss", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        """, tmp_path)
    per_pixel = (rss[1] - rss[0]) / (4096 * 3072 - 2048 * 1536)
    assert 0.5 < size_limits.RENDER_BYTES_PER_PIXEL / per_pixel < 2, per_pixel


# -- special files ----------------------------------------------------------------------
def test_a_fifo_as_the_observation_table_is_refused_not_waited_on(tmp_path):
    for f in DBAT.iterdir():
        if f.is_file():
            (tmp_path / f.name).write_bytes(f.read_bytes())
    (tmp_path / "markpts.txt").unlink()
    os.mkfifo(tmp_path / "markpts.txt")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "adjust", "project.toml", "--out", "out"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=30)
    assert time.perf_counter() - t0 < 20
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "kembla adjust: error: project.toml: [observations] field 'file': not a regular file: markpts.txt")


def test_every_table_reader_refuses_a_fifo(tmp_path):
    """read_table, first_row, the TOML loader and the mesh reader, each given a FIFO (in
    a subprocess: a reader that opened it would wait for a writer for ever)."""
    os.mkfifo(tmp_path / "f")
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        from kembla.adjust.errors import InputError
        from kembla.adjust.tables import first_row, read_table
        from kembla.adjust.toml_fields import load_toml
        from kembla.adjust.design.objects import from_file
        for read in (lambda: read_table("f", [("id", "id")]), lambda: first_row("f"), lambda: load_toml("f"),
                     lambda: from_file("f", "d.toml: [object]")):
            try:
                read()
            except InputError as exc:
                print(exc)
        """)], cwd=tmp_path, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["f: not a regular file"] * 3 + ["d.toml: [object]: f: not a regular file"]


@pytest.mark.slow
def test_the_adjustment_estimate_of_a_few_rays_network_is_within_a_factor_2(tmp_path):
    """A network with 3-4 rays per point (N̄'s blocks, no dense camera x point arrays): the
    growth of the adjustment's peak resident size from 20,000 to 60,000 points (the
    kernels' arrays are numba's, which tracemalloc does not see) against the estimate's
    growth. The peak is reset before each adjustment (Linux's clear_refs), so that a
    compilation of the kernels in the first run is not counted."""
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("needs Linux's /proc/self/clear_refs to reset the peak resident size")
    rss = _max_rss_bytes(f"""
        import sys
        import numpy as np
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1] / "bench")!r})
        from bench_sparse_network import few_rays_network
        from kembla.adjust.run import run_adjustment
        for n in (3000, 20000, 60000):  # the first loads (or compiles) the kernels
            net, initial = few_rays_network(np.random.default_rng(1), n_points=n)
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")            # the peak resident size from here on
            run_adjustment(net, initial=initial)
            peak = [ln.split()[1] for ln in open("/proc/self/status") if ln.startswith("VmHWM")][0]
            print("maxrss", peak, len(net.obs_point), net.n_images)
            del net, initial
        """, tmp_path)
    grown = rss[2] - rss[1]
    est = [size_limits.adjustment_bytes(m, size_limits.camera_unknowns(60, 1), n)
           for m, n in ((3.5 * 20000, 20000), (3.5 * 60000, 60000))]
    assert 0.5 < (est[1] - est[0]) / grown < 2, (est, rss)
