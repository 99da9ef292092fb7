"""Control with unobserved components (horizontal-only or vertical-only control, an
infinite sigma): the same solution as a component given a vast sigma, one observation
less per unobserved component, and reliability that tests only what was observed."""

from dataclasses import replace

import numpy as np

from kembla.adjust.datum import DatumSpec
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.simulate import convergent_network


def networks(rng):
    sim = convergent_network(rng, n_images=6, n_points=30, free=())
    k = np.arange(8)
    sigma = np.full((8, 3), 0.002)
    sigma[:4, 2] = np.inf          # horizontal control
    sigma[4:, :2] = np.inf         # vertical control
    truth = sim.truth.xyz[k]
    given = truth + rng.normal(0, 0.002, truth.shape)

    def with_sigma(s):
        return replace(sim.net, control_point=k, control_xyz=given, control_cov=np.einsum("ka,ab->kab", s ** 2, np.eye(3)))
    return sim, with_sigma(sigma), with_sigma(np.where(np.isfinite(sigma), sigma, 1e6))


def test_an_unobserved_component_is_a_component_of_vast_sigma_less_one_observation(rng):
    sim, partial, vast = networks(rng)
    opts = dict(initial=sim.initial, datum=DatumSpec("control"), reliability=ReliabilityOptions(test="none"))
    a, b = run_adjustment(partial, **opts).solution, run_adjustment(vast, **opts).solution
    assert np.abs(a.state.xyz - b.state.xyz).max() < 1e-9
    assert b.redundancy - a.redundancy == 12            # 4 heights and 4 x 2 planimetric components
    assert abs(a.cost - b.cost) < 1e-9 * b.cost
    cov_a = run_adjustment(partial, covariance="a_priori", **opts).precision.points.covariance
    cov_b = run_adjustment(vast, covariance="a_priori", **opts).precision.points.covariance
    assert np.allclose(cov_a, cov_b, rtol=1e-6, atol=1e-15)


def test_reliability_tests_only_the_observed_components(rng):
    sim, partial, _ = networks(rng)
    rel = run_adjustment(partial, initial=sim.initial, datum=DatumSpec("control")).reliability.control
    observed = np.isfinite(np.sqrt(np.einsum("kaa->ka", partial.control_cov)))
    assert np.all(rel.testable <= observed)
    assert np.all(rel.redundancy[~observed] == 0)
    assert np.all((rel.redundancy[observed] > 0) & (rel.redundancy[observed] < 1))
