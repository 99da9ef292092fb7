"""Retro-reflective sheeting: how bright a target is for a given observation and
entrance angle.

A retro-reflector returns the light of a source towards it. Its photometric measure is
the coefficient of retroreflection R_A (cd·lx⁻¹·m⁻²): the luminous intensity returned
towards the observer per unit illuminance on a plane normal to the incident light, per
unit area of the sheeting (ASTM E808, CIE 54). It depends on

* the observation angle α between the illumination and the observation directions (the
  retro lobe: a fraction of a degree wide), and
* the entrance angle β between the illumination direction and the sheeting's normal
  (the fall-off with incidence).

The radiance an observer sees is L = R_A(α, β) · E⊥ / cos θ_v, with E⊥ = I / d² from a
point source of intensity I at distance d and θ_v the viewing angle from the normal
(R_A is per unit area of sheeting, radiance per unit projected area).

The model here is separable, R_A(α, β) = R_0 · exp(−(α/α_0)^p) · cos^k β, fitted to the
minimum values of ASTM D4956 for Type III (encapsulated glass-bead, "high intensity")
white sheeting, the kind photogrammetric targets are cut from:

=================  ==============  ===============
observation angle  entrance −4°    entrance +30°
=================  ==============  ===============
0.1°               300             180
0.2°               250             150
0.5°               95              65
=================  ==============  ===============

α_0 = 0.444° and p = 1.65 reproduce the observation-angle ratios at −4° (300 : 250 : 95),
k = 3.6 the entrance ratio at 0.1° and 0.2° (0.60; it is 0.68 at 0.5°, where a
flash does not sit). ``tests/test_render.py`` checks the fit against the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: ASTM D4956 Type III white, minimum R_A: (observation deg, entrance deg) -> cd/(lx m²)
ASTM_D4956_TYPE_III_WHITE = {(0.1, -4.0): 300.0, (0.1, 30.0): 180.0, (0.2, -4.0): 250.0, (0.2, 30.0): 150.0,
                             (0.5, -4.0): 95.0, (0.5, 30.0): 65.0}


@dataclass(frozen=True)
class RetroSheeting:
    """R_A(α, β) = coefficient · exp(−(α/lobe_deg)^lobe_exponent) · cos^incidence_exponent β,
    plus a Lambertian part of reflectance ``diffuse`` (the sheeting's daylight
    luminance factor; ASTM D4956 asks at least 0.27 of Type III white)."""

    coefficient: float = 329.0        # R_0, cd·lx⁻¹·m⁻² = sr⁻¹ (radiance per irradiance)
    lobe_deg: float = 0.444           # α_0
    lobe_exponent: float = 1.65       # p
    incidence_exponent: float = 3.6   # k
    diffuse: float = 0.27

    def coefficient_of_retroreflection(self, observation_deg, entrance_deg):
        """R_A (sr⁻¹) at the given angles (degrees, arrays broadcast)."""
        a = np.abs(np.asarray(observation_deg, float)) / self.lobe_deg
        cb = np.cos(np.radians(np.asarray(entrance_deg, float)))
        return self.coefficient * np.exp(-a ** self.lobe_exponent) * np.maximum(cb, 0.0) ** self.incidence_exponent

    def radiance(self, observation_deg, entrance_deg, viewing_deg, irradiance_normal):
        """Radiance seen from the sheeting: R_A · E⊥ / cos θ_v (retro part only)."""
        return (self.coefficient_of_retroreflection(observation_deg, entrance_deg) * irradiance_normal
                / np.cos(np.radians(viewing_deg)))
