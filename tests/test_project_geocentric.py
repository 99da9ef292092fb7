"""Project files with [control] crs: photographs from orbit over Windsor, Ontario, control
rounded to a 100 m grid (Ali & Brandenberger 1981), adjusted in the geocentric frame and
written back in the control CRS; the weights of rounding_m; the refusals of the new keys."""

import json

import numpy as np
import pyproj
import pytest

from kembla.adjust.project_file import load_project
from kembla.adjust.rotation import rotation_from_opk
from kembla.experiments.cli import main
from test_geocentric import closed_form_geocentric, enu_rows, radii

LAT0, LON0, HEIGHT = 42.3, -83.0, 435e3        # Skylab's orbit: 435 km
BASE_DEG = 0.585                              # 65 km: 60 % overlap of 163 km photographs
SIGMA_PX, PITCH, C, SIZE = 1.0, 0.01, 152.0, 5700   # S-190A: 57 mm format, 152 mm lens; 10 µm
UTM = "EPSG:32617"


class Block:
    """Three vertical photographs along a north-south track and a grid of points seen in
    at least two, all in geodetic coordinates; observations exact plus N(0, SIGMA_PX²)."""

    def __init__(self, rng):
        self.centre_lat = LAT0 + BASE_DEG * np.array([-1.0, 0.0, 1.0])
        self.centre_lon = np.full(3, LON0)
        self.X0 = closed_form_geocentric(self.centre_lat, self.centre_lon, np.full(3, HEIGHT))
        self.opk_deg = rng.uniform(-0.5, 0.5, (3, 3))
        R_local = rotation_from_opk(*np.radians(self.opk_deg.T))
        self.R = R_local @ enu_rows(self.centre_lat, self.centre_lon)     # R_cam_world = R_cam_local A
        lat, lon = np.meshgrid(LAT0 + np.linspace(-0.62, 0.62, 9), LON0 + np.linspace(-0.8, 0.8, 7), indexing="ij")
        self.lat, self.lon = lat.ravel(), lon.ravel()
        self.h = rng.uniform(170.0, 350.0, self.lat.size)
        self.xyz = closed_form_geocentric(self.lat, self.lon, self.h)
        self.obs = self._observe(rng)
        self.control = np.arange(self.lat.size)[::5]          # 13 control points over the block

    def _observe(self, rng):
        Xc = np.einsum("iab,ipb->ipa", self.R, self.xyz[None] - self.X0[:, None])
        x, y = -C * Xc[..., 0] / Xc[..., 2], -C * Xc[..., 1] / Xc[..., 2]
        u, v = x / PITCH + SIZE / 2, SIZE / 2 - y / PITCH
        inside = (np.abs(u - SIZE / 2) < SIZE / 2 - 20) & (np.abs(v - SIZE / 2) < SIZE / 2 - 20)
        assert (inside.sum(axis=0) >= 2).all(), "every point in two photographs"
        img, pt = np.nonzero(inside)
        uv = np.stack([u[img, pt], v[img, pt]], 1) + rng.normal(0, SIGMA_PX, (len(img), 2))
        return img, pt, uv

    def utm(self, lat, lon, h):
        t = pyproj.Transformer.from_crs("EPSG:4326", UTM, always_xy=True)
        e, n = t.transform(lon, lat)
        return np.stack([e, n, h], 1)

    def rounded_control(self, step):
        """The control's UTM coordinates rounded to ``step`` (E, N, h) and the geodetic
        coordinates of the rounded values."""
        k = self.control
        enh = np.round(self.utm(self.lat[k], self.lon[k], self.h[k]) / step) * step
        lon, lat = pyproj.Transformer.from_crs(UTM, "EPSG:4326", always_xy=True).transform(enh[:, 0], enh[:, 1])
        return enh, np.stack([lat, lon, enh[:, 2]], 1)


def write_block(d, block, crs, rng, rounding="[100.0, 100.0, 20.0]", exterior=False, control_extra=""):
    step = np.array([100.0, 100.0, 20.0])
    enh, llh = block.rounded_control(step)
    coords = enh if crs == UTM else llh
    head = "id, E_m, N_m, h_m" if crs == UTM else "id, lat_deg, lon_deg, h_m"
    (d / "control.csv").write_text(head + "\n" + "".join(
        f"{k + 1}, {c[0]:.17g}, {c[1]:.17g}, {c[2]:.17g}\n" for k, c in zip(block.control, coords)))
    near = block.lat + rng.normal(0, 0.005, block.lat.size), block.lon + rng.normal(0, 0.005, block.lat.size)
    approx = block.utm(*near, block.h + 200) if crs == UTM else np.stack([*near, block.h + 200], 1)
    (d / "points.csv").write_text(head + "\n" + "".join(f"{k + 1}, {c[0]:.17g}, {c[1]:.17g}, {c[2]:.17g}\n"
                                                         for k, c in enumerate(approx)))
    img, pt, uv = block.obs
    (d / "obs.csv").write_text("image, point, x_px, y_px, sigma_px\n" + "".join(
        f"{i + 1}, {p + 1}, {a:.17g}, {b:.17g}, {SIGMA_PX}\n" for i, p, (a, b) in zip(img, pt, uv)))
    text = f"""[[camera]]
id = "S190A"
width_px = {SIZE}
height_px = {SIZE}
pixel_pitch_mm = {PITCH}
c = {C}
[observations]
file = "obs.csv"
[control]
file = "control.csv"
crs = "{crs}"
rounding_m = {rounding}
{control_extra}
[points]
file = "points.csv"
[reliability]
test = "none"
"""
    if exterior:
        (d / "eo.csv").write_text("image, X0, Y0, Z0, omega_deg, phi_deg, kappa_deg\n" + "".join(
            f"{j + 1}, {block.centre_lat[j]:.17g}, {block.centre_lon[j]:.17g}, {HEIGHT + 3000.0}, "
            f"{o + 0.2}, {p - 0.1}, {q + 0.3}\n" for j, (o, p, q) in enumerate(block.opk_deg)))
        text += '[exterior]\nfile = "eo.csv"\n'
    (d / "p.toml").write_text(text)
    return d / "p.toml"


@pytest.mark.parametrize("crs", ["geodetic", UTM])
def test_a_block_from_orbit_adjusts_in_the_geocentric_frame(tmp_path, rng, crs):
    """The adjusted points, written back in the control CRS, lie within their predicted
    sigmas of the truth (the control rounded to 100 m in plan and 20 m in height); the
    geocentric points.csv agrees with points_crs.csv."""
    block = Block(rng)
    p = write_block(tmp_path, block, crs, rng, exterior=crs == "geodetic")
    out = tmp_path / "out"
    assert main(["adjust", str(p), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and 0.75 < s["sigma0"] < 1.25
    assert s["object_frame"]["control_crs"] == crs and s["object_frame"]["type"] == "geocentric"
    pts = np.genfromtxt(out / "points_crs.csv", delimiter=",", names=True, dtype=None, encoding=None)
    order = np.argsort(pts["point"].astype(int))
    pts = pts[order]
    if crs == UTM:
        truth = block.utm(block.lat, block.lon, block.h)
        err = np.stack([pts["E_m"], pts["N_m"], pts["h_m"]], 1) - truth
        sig = np.stack([pts["sigma_E_m"], pts["sigma_N_m"], pts["sigma_h_m"]], 1)
    else:
        M, N = radii(block.lat)
        err = np.stack([np.radians(pts["lon_deg"] - block.lon) * (N + block.h) * np.cos(np.radians(block.lat)),
                        np.radians(pts["lat_deg"] - block.lat) * (M + block.h), pts["h_m"] - block.h], 1)
        sig = np.stack([pts["sigma_east_m"], pts["sigma_north_m"], pts["sigma_up_m"]], 1)
    z = err / sig
    assert np.abs(z).max() < 4.5, np.abs(z).max()
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 1.6
    assert 10 < np.median(sig[:, :2]) < 60 and 60 < np.median(sig[:, 2]) < 400    # metres: plan, height
    geo = np.genfromtxt(out / "points.csv", delimiter=",", names=True, dtype=None, encoding=None)[order]
    xyz = np.stack([geo["X"], geo["Y"], geo["Z"]], 1)
    np.testing.assert_array_less(np.linalg.norm(xyz - block.xyz, axis=1), 4.5 * np.linalg.norm(
        np.stack([geo["sigma_X"], geo["sigma_Y"], geo["sigma_Z"]], 1), axis=1))
    # the CRS table is the geocentric one turned to the local frame (the trace is kept) and
    # in UTM scaled by the map's k, within 3e-4 of 1 over this block
    np.testing.assert_allclose(np.sum(sig ** 2, axis=1), geo["sigma_X"] ** 2 + geo["sigma_Y"] ** 2
                               + geo["sigma_Z"] ** 2, rtol=1e-9 if crs == "geodetic" else 1e-3)


def test_exterior_angles_are_relative_to_the_local_level_frame(tmp_path, rng):
    block = Block(rng)
    project = load_project(write_block(tmp_path, block, "geodetic", rng, exterior=True))
    R, X0, given = project.initial_eo
    assert given.all()
    R_local = rotation_from_opk(*np.radians((block.opk_deg + [0.2, -0.1, 0.3]).T))
    np.testing.assert_allclose(R, R_local @ enu_rows(block.centre_lat, block.centre_lon), atol=1e-9)
    np.testing.assert_allclose(X0, closed_form_geocentric(block.centre_lat, block.centre_lon,
                                                          np.full(3, HEIGHT + 3000.0)), atol=1e-6)


@pytest.mark.parametrize("crs", ["geodetic", UTM])
def test_rounding_adds_a_twelfth_of_the_step_squared(tmp_path, rng, crs):
    """Control weights: σ² + Δ²/12 per coordinate in the CRS's metres, carried to the
    geocentric frame by the local rotation (geodetic) or by the map's scale and
    convergence (PROJ's get_factors); the rounding alone when the file has no sigma."""
    block = Block(rng)
    for extra, sigma in (("", 0.0), ("sigma = 7.0", 7.0)):
        project = load_project(write_block(tmp_path, block, crs, rng, control_extra=extra))
        net = project.net
        assert not project.net.fixed_coordinates.any()
        wanted = np.diag(sigma ** 2 + np.array([100.0, 100.0, 20.0]) ** 2 / 12)
        _, llh = block.rounded_control(np.array([100.0, 100.0, 20.0]))    # the control as the file gives it
        lat, lon = llh[:, 0], llh[:, 1]
        A = enu_rows(lat, lon)
        local = np.einsum("nij,njk,nlk->nil", A, net.control_cov, A)
        if crs == UTM:
            fac = pyproj.Proj(UTM).get_factors(lon, lat)
            k, g = np.asarray(fac.meridional_scale), np.radians(fac.meridian_convergence)
            S = np.zeros((len(lat), 3, 3))
            S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1] = np.cos(g) / k, np.sin(g) / k, -np.sin(g) / k, np.cos(g) / k
            M, N = radii(lat)
            S[:, 0] *= ((N + llh[:, 2]) / N)[:, None]     # lifted to the point's height
            S[:, 1] *= ((M + llh[:, 2]) / M)[:, None]
            S[:, 2, 2] = 1.0
            expected = np.einsum("nij,jk,nlk->nil", S, wanted, S)
            np.testing.assert_allclose(local, expected, rtol=0, atol=1e-9 * wanted.max())
        else:
            np.testing.assert_allclose(local, np.broadcast_to(wanted, local.shape), rtol=0, atol=1e-9 * wanted.max())


def test_rounding_without_crs_is_in_metres_of_the_object_units(tmp_path, rng):
    block = Block(rng)
    p = write_block(tmp_path, block, "geodetic", rng, rounding="50.0", control_extra="sigma = 0.002")
    text = p.read_text().replace('crs = "geodetic"\n', "").replace("[[camera]]", '[project]\nunits = "km"\n[[camera]]')
    # the same file as Cartesian kilometres: the control's numbers are just numbers now
    p.write_text(text)
    for name in ("control.csv", "points.csv"):
        f = tmp_path / name
        f.write_text(f.read_text().replace("lat_deg, lon_deg, h_m", "X, Y, Z"))
    project = load_project(p)
    expected = 0.002 ** 2 + 0.050 ** 2 / 12          # km²
    np.testing.assert_allclose(project.net.control_cov, np.broadcast_to(np.eye(3) * expected,
                                                                        project.net.control_cov.shape), rtol=1e-12)


def test_control_that_shares_its_rounded_values_is_warned_about(tmp_path, rng):
    """Heights rounded to 300 m over a block whose heights span about 130 m all share one
    grid value: if they lie closer than a step their rounding errors are one offset,
    which the rounded values cannot show, so the project warns (and still adjusts); with
    that coordinate not rounded (0) and a sigma there is no warning and the heights carry
    their sigma alone."""
    block = Block(rng)
    for crs in (UTM, "geodetic"):
        project = load_project(write_block(tmp_path, block, crs, rng, rounding="[100.0, 100.0, 300.0]",
                                           control_extra="sigma = 7.0"))
        n = len(block.control)
        assert [w for w in project.warnings if "rounding grid" in w] == [
            f"warning: {n} of the {n} control heights share one value on the 300 m rounding grid: where they lie "
            f"closer together than a step their rounding errors are largely one common offset, which weights of "
            f"step²/12 each understate up to {n} times for their mean, and the predicted precision is then "
            f"optimistic (docs/geocentric-frame.md)"]
    project = load_project(write_block(tmp_path, block, UTM, rng, rounding="[100.0, 100.0, 0]",
                                       control_extra="sigma = 7.0"))
    assert not [w for w in project.warnings if "rounding grid" in w]
    unit = project.net.control_xyz / np.linalg.norm(project.net.control_xyz, axis=1)[:, None]
    up = np.einsum("na,nab,nb->n", unit, project.net.control_cov, unit)
    np.testing.assert_allclose(up, 49.0, rtol=5e-3)     # geocentric radial ≈ up: the height's 7 m alone
