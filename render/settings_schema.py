"""The schema of a study file's ``[render]`` and ``[render.sensor]`` tables
(docs/render.md): every key of ``RenderSettings`` and ``SensorModel``, what it accepts
(with the defaults of those classes), and the checks between keys."""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from kembla.adjust.schema import (Bool, Count, NonNegative, Positive, Table, choice, field_problem,
                                  number, problem, value_type, vector, whole)

from .imaging import BAYER_PATTERNS, DEMOSAICING, TONES
from .renderer import RenderSettings
from .sensor_model import SensorModel

Reflectance = number(0, 1, lo_open=False, hi_open=False)


def _vignetting(v):
    if not (isinstance(v, list) and len(v) <= 3 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise problem("must be up to three numbers v1, v2, v3 (mm^-2, ^-4, ^-6)", v)
    return tuple(float(x) for x in v)


def _colour_response(v):
    if not (isinstance(v, list) and len(v) == 3 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < float("inf") for x in v)):
        raise problem("must be three positive numbers (R, G, B)", v)
    return tuple(float(x) for x in v)


class SensorTable(Table):
    quantum_efficiency: number(0, 1, hi_open=False) = Field(
        SensorModel.quantum_efficiency, description="electrons per photon")
    photons_per_radiance: Positive = Field(
        SensorModel.photons_per_radiance, description="photons per pixel per unit rendered radiance (the exposure)")
    full_well_e: Positive = Field(SensorModel.full_well_e, description="saturation, electrons")
    dark_current_e_s: NonNegative = Field(SensorModel.dark_current_e_s, description="electrons per second")
    exposure_s: Positive = Field(SensorModel.exposure_s, description="exposure time, s")
    read_noise_e: NonNegative = Field(SensorModel.read_noise_e, description="electrons, 1 sigma")
    gain_dn_per_e: Positive = Field(SensorModel.gain_dn_per_e, description="K, DN per electron")
    offset_dn: NonNegative = Field(SensorModel.offset_dn, description="black level, DN")
    bits: whole(8, 16) = Field(SensorModel.bits, description="DN range")
    prnu: number(0, 1, lo_open=False) = Field(SensorModel.prnu, description="photo-response non-uniformity, relative")
    dsnu_e: NonNegative = Field(SensorModel.dsnu_e, description="dark-signal non-uniformity, electrons")
    pattern_seed: Count = Field(SensorModel.pattern_seed, description="seed of the fixed-pattern maps")
    jpeg_quality: whole(1, 100) = Field(
        SensorModel.jpeg_quality, description="JPEG compression (8-bit) at this quality")
    bayer: choice(BAYER_PATTERNS, "list") = Field(
        SensorModel.bayer, description="a colour filter mosaic, demosaiced to colour")
    colour_response: value_type(tuple, _colour_response, "three positive numbers") = Field(
        SensorModel.colour_response, description="each filter's response to a grey scene, R, G, B")
    demosaicing: choice(DEMOSAICING, "list") = Field(SensorModel.demosaicing, description="OpenCV's demosaicing")
    tone: choice(TONES, "list") = Field(SensorModel.tone, description="the tone curve of a camera's JPEG engine")

    @model_validator(mode="after")
    def _mosaic_options_need_a_mosaic(self):
        for k in ("colour_response", "demosaicing"):
            if k in self.given() and self.bayer is None:
                raise field_problem((k,), "needs 'bayer' (a colour filter mosaic)")
        return self


class RenderTable(Table):
    spp: whole(1, most=1_000_000) = Field(RenderSettings.spp, description="samples per pixel")
    material: choice(("retro", "printed")) = Field(
        RenderSettings.material, description="retro-reflective targets on a dark object, or dark printed dots on white")
    retro_coefficient: Positive = Field(
        RenderSettings.retro_coefficient, description="R_A of the retro sheeting, sr^-1")
    dark_reflectance: Reflectance = Field(
        RenderSettings.dark_reflectance, description="the object behind retro targets")
    object_reflectance: Reflectance = Field(
        RenderSettings.object_reflectance, description="the white surface of printed targets")
    dot_reflectance: Reflectance = Field(RenderSettings.dot_reflectance, description="printed dots")
    ring_diameter: NonNegative = Field(
        RenderSettings.ring_diameter, description="a dark ring around every target, object units")
    ring_reflectance: Reflectance = Field(RenderSettings.ring_reflectance, description="the ring")
    flash_intensity: NonNegative = Field(
        RenderSettings.flash_intensity, description="point light at each projection centre")
    flash_offset: vector(2) = Field(
        list(RenderSettings.flash_offset), description="the flash's offset, camera x, y, object units")
    ambient: NonNegative = Field(RenderSettings.ambient, description="constant environment radiance")
    crop: Bool = Field(RenderSettings.crop, description="render windows around the predicted target images only")
    window_margin_px: whole(0, most=1000) = Field(RenderSettings.window_margin_px, description="margin of the windows")
    psf_sigma_px: NonNegative = Field(RenderSettings.psf_sigma_px, description="Gaussian point-spread function")
    vignetting: value_type(tuple, _vignetting, "up to three numbers") = Field(
        RenderSettings.vignetting, description="V(r) = 1 + v1 r^2 + v2 r^4 + v3 r^6, r in mm")
    natural_vignetting: Bool = Field(RenderSettings.natural_vignetting, description="and the cos^4 law")
    f_number: NonNegative = Field(RenderSettings.f_number, description="thin-lens defocus; 0 = pinhole")
    focus_distance: NonNegative = Field(RenderSettings.focus_distance, description="object units")
    exr: Bool = Field(RenderSettings.exr, description="also write the noiseless linear radiance as EXR")
    seed: Count = Field(RenderSettings.seed, description="render seed")
    variant: choice(("cuda", "llvm", "scalar")) = Field(
        RenderSettings.variant, description="force a Mitsuba variant family")
    sensor: SensorTable = SensorTable()

    @model_validator(mode="after")
    def _lens_focused(self):
        if self.f_number > 0 and not self.focus_distance > 0:
            raise field_problem(("focus_distance",), "a lens with f_number > 0 needs a focus distance > 0")
        return self

    def settings(self, raw: dict) -> RenderSettings:
        """RenderSettings of the table ``raw`` this model validated: its values as the
        file gives them (so that the render cache keys stay those of the file), the
        vectors as tuples, ``sensor`` the file's table (``SensorModel.from_dict``)."""
        values = {k: v for k, v in raw.items() if k != "sensor"}
        for k in ("flash_offset", "vignetting"):
            if k in values:
                values[k] = tuple(getattr(self, k))
        return RenderSettings(**values, sensor=dict(raw.get("sensor", {})))


class RenderSection(Table):
    """The ``[render]`` table of a study file (the rest is read by the other commands)."""

    SECTIONS = True
    render: RenderTable = RenderTable()
