"""Start values for an aerial bundle from strips (Faig 1976 §7.2): where resection from
sparse control cannot orient the block, the strips formed from the stereo models and
adjusted by polynomials give the start, and the bundle converges to the solution it
reaches from the truth."""

import numpy as np
import pytest

from kembla.adjust.aerial.network_models import strips_from_labels
from kembla.adjust.datum import DatumSpec
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.initial_values import approximate_orientations
from kembla.adjust.network import State
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.experiments.block_study import configuration, twin_network, twin_strips
from kembla.experiments.block_twin import BlockSpec, build_twin, observe
from kembla.experiments.triangulation import control_network


def block():
    spec = BlockSpec(models_per_strip=(5, 5, 5), photo_scale=10000, ground_height_m=200, relief_m=60,
                     horizontal=6, vertical=30, earth_curvature=False, refraction=False)
    twin = build_twin(spec)
    net = twin_network(twin, observe(twin, np.random.default_rng(4)))

    class Corners:
        horizontal, vertical, bands, band_width, name = "corners", "bands", 2, 0.6, "corners"
    conf = configuration(twin, Corners, np.random.default_rng(5))
    return twin, control_network(net, conf.control), conf


def test_strips_are_read_from_the_image_labels():
    assert strips_from_labels(["a.2", "a.1", "b.1", "b.10", "b.9"]) == {"a": [1, 0], "b": [2, 4, 3]}
    assert strips_from_labels(["a.1", "left"]) is None
    assert strips_from_labels(["a.1", "b.1"]) is None


def test_sparse_control_is_started_from_strips_and_reaches_the_solution_from_the_truth():
    twin, net, conf = block()
    known = np.zeros(net.n_points, bool)
    known[net.control_point] = True
    xyz = np.zeros((net.n_points, 3))
    xyz[net.control_point] = net.control_xyz
    with pytest.raises(AdjustmentError):
        approximate_orientations(net, xyz, known, strips_fallback=False)
    start = approximate_orientations(net, xyz, known)           # the strips' start
    assert sorted(strips_from_labels(net.image_ids).values()) == sorted(twin_strips(twin).values())
    opts = dict(datum=DatumSpec("control"), reliability=ReliabilityOptions(test="none"))
    from_strips = run_adjustment(net, initial=start, **opts).solution
    truth = State.from_network(net, twin.R_map, twin.X0_map, twin.xyz_map)
    from_truth = run_adjustment(net, initial=truth, **opts).solution
    assert from_strips.converged
    assert np.abs(from_strips.state.xyz - from_truth.state.xyz).max() < 1e-6
    # a start, not a solution: with heights at the ends of the strips only, the strips'
    # height curves are weak (metres); 1 % of the flying height is close enough
    assert np.abs(start.xyz - twin.xyz_map).max() < 0.01 * twin.spec.flying_height_m
