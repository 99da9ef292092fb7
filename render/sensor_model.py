"""EMVA 1288 camera model applied to the noiseless linear render.

Per pixel: mean photons μ_p = exposure · L (``photons_per_radiance`` · radiance);
electrons = Poisson(η μ_p (1 + PRNU)) + Poisson(dark current · exposure time) + DSNU;
saturation at the full-well capacity; read noise N(0, σ_d²) in electrons; digital
numbers DN = round(K · e + offset) clipped to [0, 2^bits − 1]; then, optionally, the
camera's processing (``render.imaging``): a Bayer mosaic (each pixel's quantum
efficiency scaled by its filter's response) demosaiced to colour, a tone curve, JPEG. PRNU and
DSNU are fixed-pattern maps drawn once from ``pattern_seed``; the temporal noise from
the seed of each exposure, separately from the render, so many noise draws can reuse
one render.

The photon transfer relation tested in tests/test_sensor_model.py: the temporal
variance of DN is σ_DN² = K² σ_d² + σ_q² + K (μ_DN − offset − K μ_dark), with slope K
(the gain) and intercept K² σ_d² + 1/12 (EMVA 1288 eq. 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .imaging import bayer_channels, demosaic, jpeg, tone


@dataclass
class SensorModel:
    quantum_efficiency: float = 0.6
    photons_per_radiance: float = 40000.0   # photons per pixel per unit rendered radiance
    full_well_e: float = 20000.0
    dark_current_e_s: float = 10.0
    exposure_s: float = 0.01
    read_noise_e: float = 5.0
    gain_dn_per_e: float = 0.2              # K
    offset_dn: float = 100.0
    bits: int = 16
    prnu: float = 0.005                     # relative, 1 sigma
    dsnu_e: float = 1.0                     # electrons, 1 sigma
    pattern_seed: int = 7
    jpeg_quality: int | None = None
    bayer: str | None = None                # colour filter mosaic, e.g. "RGGB" (render.imaging)
    colour_response: tuple = (0.55, 1.0, 0.75)   # R, G, B relative to a grey scene
    demosaicing: str = "bilinear"           # bilinear | vng | ea
    tone: str = "linear"                    # linear | srgb

    @classmethod
    def from_dict(cls, d: dict, where: str = "[render.sensor]") -> "SensorModel":
        """The model of a ``[render.sensor]`` table, validated against its schema
        (``render.settings_schema.SensorTable``); ``where`` starts the error line."""
        from kembla.adjust.schema import validate
        from .settings_schema import SensorTable
        return cls(**validate(SensorTable, d, where).as_dict())

    @property
    def linear(self) -> bool:
        """Whether the photograph is the sensor's linear DN (no mosaic, tone curve or JPEG):
        then its noise follows the EMVA model, and a measurement may use it."""
        return self.bayer is None and self.tone == "linear" and not self.jpeg_quality

    @property
    def black_level_dn(self) -> float:
        """Mean DN of a pixel without light: the offset plus the mean dark signal."""
        return self.offset_dn + self.gain_dn_per_e * self.dark_current_e_s * self.exposure_s

    @property
    def dark_noise_dn(self) -> float:
        """Standard deviation (DN) of a pixel without light, quantisation left out: read
        noise, dark-current shot noise and DSNU (fixed, but random from pixel to pixel)."""
        return self.gain_dn_per_e * float(np.sqrt(self.read_noise_e ** 2 + self.dsnu_e ** 2
                                                  + self.dark_current_e_s * self.exposure_s))

    @property
    def max_dn(self) -> int:
        return 2 ** int(self.bits) - 1

    def patterns(self, shape):
        rng = np.random.default_rng(self.pattern_seed)
        return 1.0 + self.prnu * rng.standard_normal(shape), self.dsnu_e * rng.standard_normal(shape)

    def expose(self, radiance: np.ndarray, rng: np.random.Generator, noiseless: bool = False):
        """The photograph (uint16 grey, or BGR with a Bayer mosaic; 8-bit values after
        JPEG) and the saturation mask of one exposure."""
        prnu, dsnu = self.patterns(radiance.shape)
        mean_e = self.quantum_efficiency * self.photons_per_radiance * np.maximum(radiance, 0.0)
        if self.bayer:
            mean_e = mean_e * np.asarray(self.colour_response, float)[bayer_channels(radiance.shape, self.bayer)]
        dark = self.dark_current_e_s * self.exposure_s
        if noiseless:
            e = mean_e + dark
        else:
            e = rng.poisson(mean_e * prnu).astype(float) + rng.poisson(dark, radiance.shape) + dsnu
        saturated = e >= self.full_well_e
        e = np.minimum(e, self.full_well_e)
        if not noiseless:
            e = e + rng.normal(0.0, self.read_noise_e, radiance.shape)
        dn = np.clip(np.round(self.gain_dn_per_e * e + self.offset_dn), 0, self.max_dn)
        saturated |= dn >= self.max_dn
        if self.linear:
            return dn.astype(np.uint16), saturated
        image = dn
        if self.bayer:
            image = demosaic(dn, self.bayer, self.demosaicing, self.colour_response, self.black_level_dn, self.max_dn)
        image = tone(image, self.black_level_dn, self.max_dn, self.tone)
        if self.jpeg_quality:
            return jpeg(image, int(self.bits), int(self.jpeg_quality)).astype(np.uint16), saturated
        return np.round(image).astype(np.uint16), saturated
