"""Project files: approximate orientations in either angle convention, observed exterior
orientation, scale bars and requested distances, through the command line."""

import json

import numpy as np
import pytest

from kembla.adjust.rotation import atk_from_rotation, opk_from_rotation
from kembla.adjust.simulate import convergent_network
from kembla.experiments.cli import main


def write_project(tmp_path, rng, angles):
    sim = convergent_network(rng, n_points=40, n_images=8, sigma_px=0.1)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    rows = [f"{net.image_ids[i]}, {net.point_ids[p]}, {u:.6f}, {v:.6f}, 0.1"
            for i, p, (u, v) in zip(net.obs_image, net.obs_point, net.obs_uv)]
    (tmp_path / "obs.txt").write_text("\n".join(rows) + "\n")
    conv = opk_from_rotation if angles == "omega_phi_kappa" else atk_from_rotation
    a = np.degrees(np.stack(conv(truth.R), axis=1)) + rng.normal(0, 0.05, (8, 3))
    names = "omega_deg, phi_deg, kappa_deg" if angles == "omega_phi_kappa" else "azimuth_deg, tilt_deg, kappa_deg"
    eo = [f"image, X0, Y0, Z0, {names}, sigma_xyz, sigma_deg"]
    for j in range(8):
        x = truth.X0[j] + rng.normal(0, 0.005, 3)
        eo.append(f"{net.image_ids[j]}, {x[0]}, {x[1]}, {x[2]}, {a[j, 0]}, {a[j, 1]}, {a[j, 2]}, 0.01, 0.1")
    (tmp_path / "eo.txt").write_text("\n".join(eo) + "\n")
    d = np.linalg.norm(truth.xyz[0] - truth.xyz[1])
    (tmp_path / "p.toml").write_text(f"""
[[camera]]
id = "sim"
width_px = {cam.width_px}
height_px = {cam.height_px}
pixel_pitch_mm = {cam.pixel_pitch_mm[0]}
c = {cam.c}
free = ["c", "xp", "yp", "K1", "K2", "P1", "P2", "B1", "B2"]
[observations]
file = "obs.txt"
[exterior]
file = "eo.txt"
angles = "{angles}"
observed = true
[[distance]]
from = "1"
to = "2"
length = {d}
sigma = 0.0001
[datum]
type = "control"
[output]
distances = [["3", "4"]]
""")
    return truth


@pytest.mark.parametrize("angles", ["omega_phi_kappa", "azimuth_tilt_kappa"])
def test_observed_orientations_define_the_datum(tmp_path, rng, angles):
    truth = write_project(tmp_path, rng, angles)
    out = tmp_path / "out"
    assert main(["adjust", str(tmp_path / "p.toml"), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and 0.8 < s["sigma0"] < 1.2
    assert s["datum"]["type"] == "control"
    pts = np.genfromtxt(out / "points.csv", delimiter=",", names=True, dtype=None, encoding=None)
    xyz = np.stack([pts["X"], pts["Y"], pts["Z"]], 1)
    sig = np.stack([pts["sigma_X"], pts["sigma_Y"], pts["sigma_Z"]], 1)
    order = np.argsort(pts["point"].astype(int))
    err = xyz[order] - truth.xyz
    assert np.all(np.abs(err) < 5 * sig[order])  # the observed orientations fix the datum
    assert (out / "exterior_residuals.csv").exists()
    dist = (out / "distances.csv").read_text().splitlines()
    assert len(dist) == 3 and [f.strip() for f in dist[2].split(",")][:3] == ["3", "4", "nan"]


def test_a_text_only_table_with_a_header(tmp_path):
    """A header of a table without numeric columns (images: id, path, camera) is read
    as a header, in any column order, and the same table without it as data."""
    from kembla.adjust.tables import read_table
    cols = [("id", "id"), ("path", "text"), ("camera", "id")]
    f = tmp_path / "images.csv"
    f.write_text("camera, id, path\nC1, a, a.png\nC2, b, b.png\n")
    t = read_table(f, cols, optional=("path", "camera"))
    assert list(t["id"]) == ["a", "b"] and list(t["camera"]) == ["C1", "C2"]
    f.write_text("a, a.png, C1\nb, b.png, C2\n")
    t = read_table(f, cols, optional=("path", "camera"))
    assert list(t["id"]) == ["a", "b"] and list(t["path"]) == ["a.png", "b.png"]
