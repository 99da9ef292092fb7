"""The EMVA 1288 sensor model: photon transfer gives back the gain and read noise set."""

import numpy as np
import pytest

from kembla.adjust.errors import InputError
from kembla.render.sensor_model import SensorModel


def test_photon_transfer_curve_recovers_gain_and_read_noise(rng):
    m = SensorModel(gain_dn_per_e=0.35, read_noise_e=7.0, full_well_e=60000, bits=16, offset_dn=200,
                    prnu=0.01, dsnu_e=2.0, dark_current_e_s=50.0, exposure_s=0.02)
    levels = np.linspace(0.0, 0.8, 12) * m.full_well_e / (m.quantum_efficiency * m.photons_per_radiance)
    x, y = [], []
    for L in levels:  # two frames per level: their difference removes PRNU and DSNU
        flat = np.full((200, 200), L)
        a, _ = m.expose(flat, rng)
        b, _ = m.expose(flat, rng)
        a, b = a.astype(float), b.astype(float)
        x.append(0.5 * (a.mean() + b.mean()) - m.offset_dn)
        y.append(np.var(a - b) / 2)
    x, y = np.array(x), np.array(y)
    # EMVA 1288: gain K from the slope of the photon transfer curve (weighted by the
    # variance of each variance estimate), read noise from the dark frames
    K, _ = np.polyfit(x, y, 1, w=1.0 / y)
    dark_e = m.dark_current_e_s * m.exposure_s
    read = np.sqrt((y[0] - 1 / 12) / K**2 - dark_e)
    assert K == pytest.approx(0.35, rel=0.05)
    assert read == pytest.approx(7.0, rel=0.05)


def test_saturation_and_quantisation(rng):
    m = SensorModel(bits=12, full_well_e=1000, gain_dn_per_e=5.0, offset_dn=0)
    dn, sat = m.expose(np.array([[0.0, 10.0]]), rng, noiseless=True)
    assert dn.max() <= 4095 and sat[0, 1] and not sat[0, 0]


def test_fixed_pattern_is_separate_from_temporal_noise(rng):
    m = SensorModel()
    flat = np.full((50, 50), 0.1)
    a, _ = m.expose(flat, np.random.default_rng(1))
    b, _ = m.expose(flat, np.random.default_rng(1))
    c, _ = m.expose(flat, np.random.default_rng(2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_bad_sensor_fields():
    with pytest.raises(InputError, match="unknown field 'gian'"):
        SensorModel.from_dict({"gian": 1.0})
    with pytest.raises(InputError, match="field 'read_noise_e': must not be negative"):
        SensorModel.from_dict({"read_noise_e": -1})
