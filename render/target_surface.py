"""Targets drawn on the object's surface: one BSDF for the whole object that knows where
every target lies (Mitsuba plugin ``kembla_targets``).

Why not discs lifted above the surface. Mitsuba (float32) starts every secondary ray
(1 + max|p|) · 8.9e-5 scene units off its surface, to clear its own intersection. A disc
at a height h above the paper meets that epsilon: wherever it is smaller than h (near the
origin of the scene), paper seen just beyond a disc's rim sends its shadow ray from a
point below the disc, the disc blocks it, and a sliver of lit paper renders black; the
printed dots near the origin moved by 0.05 px. Any fixed h meets a scale-dependent
epsilon somewhere. Drawn on the surface, a target has no height at all: the shading
point decides which material it sees, and every ray leaves the surface as anywhere else.
The truth (``render.truth``) refers to the target centre on the surface.

Which target a shading point belongs to (:func:`target_layout`, :meth:`TargetLayout.lookup`):
a spatial hash of cubic cells 2.2 r wide (r the outer radius), each listing the targets
whose disc, grown by 0.05 r, reaches into it. A point p belongs to target k when

    |(p − c_k)·n_k| ≤ 0.25 r   and   |p − c_k|² − ((p − c_k)·n_k)² ≤ r²,

the disc of radius r in the target's plane, seen along its normal; the tolerance admits
targets on curved surfaces (a cylinder of radius 2 r still holds the whole disc). Within
r_core the target's material applies, between r_core and r (``ring_diameter``) a dark ring,
outside the object's own material.

Materials:

* ``printed`` — Lambertian ink of ``dot_reflectance`` on a Lambertian surface;
* ``retro`` — retro-reflective sheeting (``render.retro_sheeting``): a retro lobe around
  the direction back to the light, falling off with the entrance angle, plus the
  sheeting's Lambertian part. Sampled as a mixture of the cosine hemisphere and a
  Gaussian cone around the viewing direction, so that ambient light has no fireflies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .retro_sheeting import RetroSheeting

_HASH = (73856093, 19349663, 83492791)   # Teschner et al. (2003) spatial hash primes
PLANE_TOLERANCE = 0.25                   # |distance from the target's plane| ≤ this · r
CELL = 2.2                               # cell edge in outer radii
GROW = 0.05                              # a disc's reach into cells, grown by this · r


@dataclass
class TargetLayout:
    """Targets in the scene frame and their spatial hash (CSR lists per bucket)."""

    centres: np.ndarray       # (n, 3)
    normals: np.ndarray       # (n, 3) unit
    core_radius: float
    outer_radius: float       # = core_radius without a ring
    cell: float
    start: np.ndarray         # (T,) uint32: first item of each bucket
    count: np.ndarray         # (T,) uint32
    items: np.ndarray         # (M,) uint32: target indices
    max_count: int

    @property
    def table_mask(self) -> int:
        return len(self.start) - 1

    def buckets(self, cells: np.ndarray) -> np.ndarray:
        """Bucket of integer cells (k, 3): the hash with 32-bit wrap-around, as the
        Dr.Jit lookup computes it."""
        c = cells.astype(np.int64) & 0xFFFFFFFF
        h = np.zeros(len(c), np.int64)
        for a, prime in enumerate(_HASH):
            h ^= (c[:, a] * prime) & 0xFFFFFFFF
        return (h & self.table_mask).astype(np.int64)

    def lookup(self, points: np.ndarray):
        """Target index (−1 where none) and zone (1 core, 2 ring, 0 outside) of each point
        (k, 3): the reference the BSDF's own lookup is tested against."""
        points = np.asarray(points, float)
        b = self.buckets(np.floor(points / self.cell))
        best = np.full(len(points), -1)
        best_r2 = np.full(len(points), np.inf)
        for j in range(self.max_count):  # a loop over bucket slots (a few)
            valid = j < self.count[b]
            t = self.items[np.minimum(self.start[b] + j, len(self.items) - 1)].astype(np.int64)
            d = points - self.centres[t]
            h = np.einsum("ka,ka->k", d, self.normals[t])
            r2 = np.einsum("ka,ka->k", d, d) - h * h
            hit = valid & (np.abs(h) <= PLANE_TOLERANCE * self.outer_radius) & (r2 <= self.outer_radius ** 2)
            take = hit & (r2 < best_r2)
            best = np.where(take, t, best)
            best_r2 = np.where(take, r2, best_r2)
        zone = np.where(best < 0, 0, np.where(best_r2 <= self.core_radius ** 2, 1, 2))
        return best, zone


def target_layout(centres, normals, core_radius: float, outer_radius: float | None = None) -> TargetLayout:
    """The spatial hash of the targets (module docstring)."""
    centres = np.asarray(centres, float).reshape(-1, 3)
    normals = np.asarray(normals, float).reshape(-1, 3)
    R = float(outer_radius or core_radius)
    cell = CELL * R
    lo = np.floor((centres - (1 + GROW) * R) / cell).astype(np.int64)
    hi = np.floor((centres + (1 + GROW) * R) / cell).astype(np.int64)
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T  # (8, 3)
    cells = lo[:, None, :] + corners[None, :, :]                                              # (n, 8, 3)
    ok = (cells <= hi[:, None, :]).all(axis=2)
    target = np.broadcast_to(np.arange(len(centres))[:, None], ok.shape)[ok]
    cells = cells[ok]
    size = 1 << int(np.ceil(np.log2(max(2 * len(cells), 2))))
    layout = TargetLayout(centres, normals, float(core_radius), R, cell, np.zeros(size, np.uint32),
                          np.zeros(size, np.uint32), np.zeros(0, np.uint32), 0)
    bucket = layout.buckets(cells)
    order = np.argsort(bucket, kind="stable")
    count = np.bincount(bucket, minlength=size)
    layout.items = target[order].astype(np.uint32)
    layout.count = count.astype(np.uint32)
    layout.start = (np.cumsum(count) - count).astype(np.uint32)
    layout.max_count = int(count.max()) if len(count) else 0
    if len(layout.items) == 0:
        layout.items = np.zeros(1, np.uint32)
    return layout


@dataclass(frozen=True)
class SurfaceMaterials:
    """What the object's surface is made of (``[render]``, docs/render.md)."""

    kind: str                       # printed | retro
    surface_reflectance: float      # the object outside the targets
    dot_reflectance: float          # printed ink
    ring_reflectance: float         # the dark ring between core and outer radius
    retro: RetroSheeting = RetroSheeting()


_REGISTRY: dict[str, tuple[TargetLayout, SurfaceMaterials]] = {}
LOBE_WEIGHT = 0.5   # probability of sampling the retro lobe inside a retro target


def register_surface(key: str, layout: TargetLayout, materials: SurfaceMaterials) -> None:
    """Make a layout and its materials known to ``kembla_targets`` plugins of that key."""
    _REGISTRY[key] = (layout, materials)


def register() -> None:
    """Register the plugin ``kembla_targets`` with the current variant (once)."""
    import mitsuba as mi
    if getattr(register, "_done", None) != mi.variant():
        cls = _plugin_class()
        mi.register_bsdf("kembla_targets", lambda props: cls(props))
        register._done = mi.variant()


def _plugin_class():
    """The BSDF class for the variant set now (defined after ``mi.set_variant``)."""
    import drjit as dr
    import mitsuba as mi
    jit = dr.is_jit_v(mi.Float)

    class TargetSurface(mi.BSDF):
        """The object's BSDF with its targets (module docstring)."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.layout, self.materials = _REGISTRY[props.get("key", "default")]
            L, m = self.layout, self.materials
            if jit:
                def floats(a):
                    return mi.Float(np.ascontiguousarray(a, np.float32))
                self.c = [floats(L.centres[:, a]) for a in range(3)]
                self.n = [floats(L.normals[:, a]) for a in range(3)]
                self.start, self.count = mi.UInt32(L.start), mi.UInt32(L.count)
                self.items = mi.UInt32(L.items)
            diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [diffuse, glossy] if m.kind == "retro" else [diffuse]
            self.m_flags = diffuse | glossy if m.kind == "retro" else diffuse
            s = m.retro
            self.lobe_rad = float(np.radians(s.lobe_deg))

        # -- which target ------------------------------------------------------------------
        def zones(self, si):
            """(core, ring) masks of the shading points."""
            if not jit:
                _, zone = self.layout.lookup(np.array([[si.p[0], si.p[1], si.p[2]]]))
                return bool(zone[0] == 1), bool(zone[0] == 2)
            return _hashed_zones(self, si.p)

        # -- the model ---------------------------------------------------------------------
        def _reflectance(self, core, ring):
            m = self.materials
            inner = m.retro.diffuse if m.kind == "retro" else m.dot_reflectance
            return dr.select(core, inner, dr.select(ring, m.ring_reflectance, m.surface_reflectance))

        def _alpha(self, wi, wo):
            """Angle between the two directions (2 asin(|a − b|/2): exact near zero)."""
            dx, dy, dz = wi[0] - wo[0], wi[1] - wo[1], wi[2] - wo[2]
            return 2.0 * dr.safe_asin(0.5 * dr.sqrt(dx * dx + dy * dy + dz * dz))

        def _value(self, si, wo, core, ring):
            """f(wi, wo) · cos θ_o."""
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            v = self._reflectance(core, ring) * dr.inv_pi * cos_o
            if self.materials.kind == "retro":
                s = self.materials.retro
                a = self._alpha(si.wi, wo) / self.lobe_rad
                lobe = s.coefficient * dr.exp(-dr.power(a, s.lobe_exponent))
                # R_A with the entrance angle taken symmetrically (reciprocity), per unit
                # projected area of the view: f cos θ_o = R_A / cos θ_i
                fall = dr.power(dr.maximum(cos_i * cos_o, 0.0), 0.5 * s.incidence_exponent)
                v += dr.select(core, lobe * fall / dr.maximum(cos_i, 1e-6), 0.0)
            return dr.select((cos_i > 0) & (cos_o > 0), v, 0.0)

        def _lobe_pdf(self, wi, wo):
            """Solid-angle density of the Gaussian cone around wi (Rayleigh in α)."""
            a = self._alpha(wi, wo)
            s = self.lobe_rad
            ratio = dr.select(a > 1e-4, a / dr.maximum(dr.sin(a), 1e-12), 1.0)
            return dr.exp(-0.5 * (a / s) ** 2) * ratio / (2.0 * dr.pi * s * s)

        def _pdf(self, si, wo, core):
            cos_o = mi.Frame3f.cos_theta(wo)
            p = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            if self.materials.kind == "retro":
                p = dr.select(core, (1 - LOBE_WEIGHT) * p + LOBE_WEIGHT * self._lobe_pdf(si.wi, wo), p)
            return dr.select((mi.Frame3f.cos_theta(si.wi) > 0) & (cos_o > 0), p, 0.0)

        # -- Mitsuba interface ---------------------------------------------------------------
        def sample(self, ctx, si, sample1, sample2, active=True):
            core, ring = self.zones(si)
            wo = mi.warp.square_to_cosine_hemisphere(sample2)
            if self.materials.kind == "retro":
                wo = dr.select(core & (sample1 < LOBE_WEIGHT), _lobe_direction(self.lobe_rad, si.wi, sample2), wo)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = wo
            bs.pdf = self._pdf(si, wo, core)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            value = self._value(si, wo, core, ring)
            weight = dr.select(bs.pdf > 0, value / dr.maximum(bs.pdf, 1e-30), 0.0)
            return bs, mi.Spectrum(dr.select(active, weight, 0.0))

        def eval(self, ctx, si, wo, active=True):
            core, ring = self.zones(si)
            return mi.Spectrum(dr.select(active, self._value(si, wo, core, ring), 0.0))

        def pdf(self, ctx, si, wo, active=True):
            core, _ = self.zones(si)
            return dr.select(active, self._pdf(si, wo, core), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            core, ring = self.zones(si)
            return (mi.Spectrum(dr.select(active, self._value(si, wo, core, ring), 0.0)),
                    dr.select(active, self._pdf(si, wo, core), 0.0))

        def to_string(self):
            return f"TargetSurface[{len(self.layout.centres)} targets, {self.materials.kind}]"

    return TargetSurface


def _hashed_zones(bsdf, p):
    """(core, ring) masks of the points p under the JIT variants: the nearest target in
    the spatial hash's bucket of p's cell (``TargetLayout``), within the plane tolerance."""
    import drjit as dr
    import mitsuba as mi
    L = bsdf.layout
    cell = [mi.Int32(dr.floor(p[a] * (1.0 / L.cell))) for a in range(3)]
    h = mi.UInt32(0)
    for a, prime in enumerate(_HASH):
        h ^= dr.reinterpret_array(mi.UInt32, cell[a]) * mi.UInt32(prime)
    b = h & mi.UInt32(L.table_mask)
    start = dr.gather(mi.UInt32, bsdf.start, b)
    count = dr.gather(mi.UInt32, bsdf.count, b)
    best_r2 = mi.Float(dr.inf)
    for j in range(L.max_count):  # bucket slots, unrolled (a few)
        valid = mi.UInt32(j) < count
        t = dr.gather(mi.UInt32, bsdf.items, start + j, valid)
        d = [p[a] - dr.gather(mi.Float, bsdf.c[a], t, valid) for a in range(3)]
        nn = [dr.gather(mi.Float, bsdf.n[a], t, valid) for a in range(3)]
        hh = d[0] * nn[0] + d[1] * nn[1] + d[2] * nn[2]
        r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - hh * hh
        hit = valid & (dr.abs(hh) <= PLANE_TOLERANCE * L.outer_radius) & (r2 <= L.outer_radius ** 2)
        best_r2 = dr.select(hit & (r2 < best_r2), r2, best_r2)
    inside = best_r2 <= L.outer_radius ** 2
    core = inside & (best_r2 <= L.core_radius ** 2)
    return core, inside & ~core


def _lobe_direction(lobe_rad, wi, sample2):
    """A direction in the retro lobe around wi: α Rayleigh-distributed with scale
    ``lobe_rad`` (the Gaussian cone whose density ``_lobe_pdf`` gives), φ uniform."""
    import drjit as dr
    import mitsuba as mi
    a = lobe_rad * dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - sample2[0], 1e-12)))
    phi = 2.0 * dr.pi * sample2[1]
    sa, ca = dr.sin(a), dr.cos(a)
    return mi.Frame3f(wi).to_world(mi.Vector3f(sa * dr.cos(phi), sa * dr.sin(phi), ca))
