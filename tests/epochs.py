"""Epochs of one small simulated network (6 convergent images, 25 points, full
self-calibration, 0.1 px), adjusted by ``run_adjustment``, for the congruency and
sensitivity tests. Epoch 2 takes a displacement of the true points."""

from dataclasses import replace
from functools import lru_cache

import numpy as np

from kembla.adjust.bundle import SolverOptions
from kembla.adjust.congruency import epoch_from_result
from kembla.adjust.datum import DatumSpec
from kembla.adjust.project_file import auto_minimal_constraints
from kembla.adjust.run import run_adjustment
from kembla.adjust.simulate import convergent_network, project_state, simulate_observations

SIGMA_PX = 0.1
TIGHT = SolverOptions(tolerance=1e-13, max_iterations=60)


@lru_cache(maxsize=None)
def small_network(seed: int = 7, n_points: int = 25, n_images: int = 6):
    """The simulated network (truth, approximations, observation template) of a seed."""
    return convergent_network(np.random.default_rng(seed), n_images=n_images, n_points=n_points,
                              sigma_px=SIGMA_PX)


def with_scale_bar(net, truth, rng):
    """The network with one observed distance (1e-4) between two far-apart points."""
    a = 0
    b = int(np.argmax(np.linalg.norm(truth.xyz - truth.xyz[a], axis=1)))
    d = np.linalg.norm(truth.xyz[a] - truth.xyz[b]) + rng.normal(0, 1e-4)
    return replace(net, distance_points=np.array([[a, b]]), distance_value=np.array([d]),
                   distance_sigma=np.array([1e-4]))


def observe(sim, rng, displacement=None, noise=True):
    """Image observations of the true points plus ``displacement`` (n, 3), with noise
    (or exact)."""
    truth = sim.truth.copy()
    if displacement is not None:
        truth.xyz = truth.xyz + displacement
    cameras = [sim.net.cameras[0].camera]
    if noise:
        return simulate_observations(sim.net, truth, cameras, SIGMA_PX, rng)[0]
    return replace(sim.net, obs_uv=project_state(sim.net, truth, cameras)[0])


def adjust(sim, net, datum: str = "free", solver=None):
    """An :class:`Epoch` of ``net`` adjusted in a datum: "free" (inner constraints),
    "minimal" (seven, or six with a distance, coordinates held at their approximations)
    or "image" (a held image)."""
    if datum == "minimal":
        scale_defined = len(net.distance_value) > 0
        fixed = auto_minimal_constraints(sim.initial.xyz, np.ones(net.n_points, bool), net.obs_point, scale_defined)
        net, spec = replace(net, fixed_coordinates=fixed), DatumSpec("control")
    else:
        spec = DatumSpec(datum)
    result = run_adjustment(net, initial=sim.initial, datum=spec, solver=solver, reliability=None,
                            covariance="a_priori")
    return epoch_from_result(result)


@lru_cache(maxsize=None)
def first_epochs(seed: int, draws: int):
    """``draws`` independent epoch-1 adjustments (free network) of the small network."""
    sim = small_network()
    rng = np.random.default_rng(seed)
    return tuple(adjust(sim, observe(sim, rng)) for _ in range(draws))


def design_epoch():
    """The small network adjusted from exact observations (free network): the truth
    with the cofactors a noisy epoch has to first order."""
    sim = small_network()
    return adjust(sim, observe(sim, None, noise=False))
