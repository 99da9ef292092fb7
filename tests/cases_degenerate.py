"""Degenerate networks given to ``kembla adjust``: images that cannot be resected and a
point that runs away during the iterations, each with the line that names the real
cause (docs/bad-input.md). Also the simulated networks and the project writer that
tests/test_degenerate_networks.py uses."""

from dataclasses import replace
from pathlib import Path

import numpy as np

from kembla.adjust.network import Network, State
from kembla.adjust.rotation import opk_from_rotation, rotation_from_vector
from kembla.adjust.simulate import convergent_network, simulate_observations, visible_pairs
from refusals import Case

IO_FIELDS = ("xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2")


def write_network_project(folder: Path, net, *, control=None, approx=None, exterior=None) -> Path:
    """A project file of ``net`` (its one camera with every interior parameter, held)
    and its tables: ``control`` (point indices, xyz) held fixed with datum 'control',
    else ``approx`` (n_points, 3) approximations with a free datum; ``exterior``
    (image indices, R, X0) start orientations. Numbers in shortest round-trip form."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = [f"{net.image_ids[a]},{net.point_ids[b]},{u!r},{v!r},0.1"
            for a, b, (u, v) in zip(net.obs_image.tolist(), net.obs_point.tolist(), net.obs_uv.tolist())]
    (folder / "obs.csv").write_text("image,point,x_px,y_px,sigma_px\n" + "\n".join(rows) + "\n")
    cam = net.cameras[0].camera
    io = "\n".join(f"{n} = {float(getattr(cam, n))!r}" for n in IO_FIELDS)
    text = (f'[[camera]]\nid = "cam"\nwidth_px = {cam.width_px}\nheight_px = {cam.height_px}\n'
            f"pixel_pitch_mm = {float(cam.pixel_pitch_mm[0])!r}\nc = {float(cam.c)!r}\n{io}\nfree = []\n\n"
            f'[observations]\nfile = "obs.csv"\n\n')
    if control is not None:
        idx, xyz = control
        (folder / "control.csv").write_text("id,X,Y,Z\n" + "".join(
            f"{net.point_ids[k]},{x!r},{y!r},{z!r}\n" for k, (x, y, z) in zip(idx, np.asarray(xyz).tolist())))
        text += '[control]\nfile = "control.csv"\nfixed = true\n\n[datum]\ntype = "control"\n\n'
    else:
        (folder / "points.csv").write_text("id,X,Y,Z\n" + "".join(
            f"{p},{x!r},{y!r},{z!r}\n" for p, (x, y, z) in zip(net.point_ids, np.asarray(approx).tolist())))
        text += '[points]\nfile = "points.csv"\n\n[datum]\ntype = "free"\n\n'
    if exterior is not None:
        idx, R, X0 = exterior
        angles = np.degrees(np.stack(opk_from_rotation(R), axis=1)).tolist()
        (folder / "exterior.csv").write_text("image,X0,Y0,Z0,omega_deg,phi_deg,kappa_deg\n" + "".join(
            f"{net.image_ids[j]},{x!r},{y!r},{z!r},{o!r},{p!r},{k!r}\n"
            for j, (x, y, z), (o, p, k) in zip(idx, np.asarray(X0).tolist(), angles)))
        text += '[exterior]\nfile = "exterior.csv"\n'
    (folder / "p.toml").write_text(text)
    return folder / "p.toml"


def three_control_points(seed: int = 31):
    """Eight convergent images of 40 points (fixed interior orientation) with only
    points 1-3 known: no image can be resected from them. (sim, control)."""
    sim = convergent_network(np.random.default_rng(seed), n_images=8, n_points=40, sigma_px=0.1, free=())
    return sim, ([0, 1, 2], sim.truth.xyz[:3])


def start_orientations(truth, images, rng):
    """Start orientations of ``images``: the truth off by about 5e-3 (rad, units)."""
    R = rotation_from_vector(rng.normal(0, 5e-3, (len(images), 3))) @ truth.R[images]
    return list(images), R, truth.X0[images] + rng.normal(0, 5e-3, (len(images), 3))


def network_with_a_narrow_point(rng, blunder_px: float):
    """Eight convergent images of 60 points (noiseless) and a ninth 2 cm from the first;
    point 61 is seen only by images 1 and 9 (rays 0.4° apart), with a blunder of
    ``blunder_px`` in v in image 9. Returns (net, truth, initial)."""
    sim = convergent_network(rng, n_images=8, n_points=60)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    R = np.concatenate([truth.R, truth.R[:1]])
    X0 = np.concatenate([truth.X0, truth.X0[:1] + np.array([0.0, 0.0, 0.02])])
    xyz = np.concatenate([truth.xyz, [[0.1, 0.1, 0.1]]])
    img, pt = visible_pairs(cam, R, X0, xyz, margin_px=10)
    keep = (pt < 60) | np.isin(img, [0, 8])
    template = Network(net.cameras, [str(j + 1) for j in range(9)], np.zeros(9, int),
                       [str(i + 1) for i in range(61)], img[keep], pt[keep], np.zeros((keep.sum(), 2)),
                       np.full(keep.sum(), 0.1))
    tr = State.from_network(template, R, X0, xyz)
    tr.io = truth.io.copy()
    clean, _ = simulate_observations(template, tr, [cam], 0.0, rng)
    uv = clean.obs_uv.copy()
    uv[(clean.obs_point == 60) & (clean.obs_image == 8), 1] += blunder_px
    initial = tr.copy()
    initial.xyz = tr.xyz + rng.normal(0, 5e-3, tr.xyz.shape)
    return replace(clean, obs_uv=uv), tr, initial


def _only_three_control_points(d):
    sim, control = three_control_points()
    p = write_network_project(d / "p", sim.net, control=control)
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


def _collinear_control(d):
    sim = convergent_network(np.random.default_rng(4), n_images=6, n_points=40, sigma_px=0.1, free=())
    line = np.outer(np.linspace(-0.4, 0.4, 5), [1.0, 0.3, 0.2])
    xyz = sim.truth.xyz.copy()
    xyz[:5] = line
    truth = sim.truth.copy()
    truth.xyz = xyz
    img, pt = visible_pairs(sim.net.cameras[0].camera, truth.R, truth.X0, xyz, margin_px=10)
    tmpl = replace(sim.net, obs_image=img, obs_point=pt, obs_uv=np.zeros((len(img), 2)),
                   obs_cov_px=np.full(len(img), 0.1))
    net, _ = simulate_observations(tmpl, truth, [sim.net.cameras[0].camera], 0.1, np.random.default_rng(5))
    p = write_network_project(d / "p", net, control=(list(range(5)), line))
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


def _runaway_point(d):
    rng = np.random.default_rng(5)
    net, truth, initial = network_with_a_narrow_point(rng, -20.0)
    p = write_network_project(d / "p", net, approx=initial.xyz)
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


CASES = [
    Case("only three control points and no start orientations: no image can be resected (it said 'fewer than "
         "four known or intersected points' also of images that saw five or more)", "adjust",
         _only_three_control_points,
         "kembla adjust: error: cannot find approximate orientations by resection (images 1, 2, 3, 4, 5 and 3 more: "
         "only 3 known or intersected points, a resection needs four); give start orientations ([exterior] file) "
         "or more control"),
    Case("the control points lie on one line", "adjust", _collinear_control,
         "kembla adjust: error: cannot find approximate orientations by resection (images 1, 2, 3, 4, 5 and 1 more: "
         "the 5 known or intersected points are nearly collinear, a resection needs points off one line); give "
         "start orientations ([exterior] file) or more control"),
    Case("a point seen along nearly parallel rays, with a blunder: it runs away during the iterations (the message "
         "blamed another unknown: 'the normal equations of point(s) 61 are singular')", "adjust", _runaway_point,
         "kembla adjust: error: point 61 ran away during iteration 4 (moved 1.5e+03 object units in one step, to "
         "1.6e+03 from the network's centre; the network's radius is 3): its rays are nearly parallel or it is "
         "misidentified in images 1, 9"),
]
