"""Trial steps judged by their residuals alone: the residual-only cost is the cost of the
full linearisation, the normals formed from those residuals are the normals formed from
scratch, and the solver's answer is the one of the former step control that linearised
every trial point (kept as ``SolverOptions._linearise_trials`` for this comparison)."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.datum import DatumSpec, computational_base, held_exterior
from kembla.adjust.normals import evaluate_residuals, linearise
from kembla.adjust.simulate import convergent_network, perturbed
from kembla.adjust.unknowns import build_unknown_index

from dense import residual_vector
from networks import kitchen_sink


def _free(seed, space="image", perturb=1e-2, n_points=50):
    sim = convergent_network(np.random.default_rng(seed), n_points=n_points, perturb=perturb)
    return replace(sim.net, residual_space=space), sim.initial, DatumSpec()


def _kitchen_sink(seed, space="image"):
    net, _, initial, _ = kitchen_sink(np.random.default_rng(seed))
    return replace(net, residual_space=space), initial, DatumSpec(kind="control")


def _correlated(seed):
    """Image observations with a full 2x2 covariance (the whitening's off-diagonal term)."""
    net, initial, datum = _free(seed)
    rng = np.random.default_rng(seed + 100)
    a = rng.uniform(0.5, 1.5, (len(net.obs_point), 2))
    rho = rng.uniform(-0.6, 0.6, len(net.obs_point))
    cov = np.empty((len(rho), 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = a[:, 0] ** 2, a[:, 1] ** 2
    cov[:, 0, 1] = cov[:, 1, 0] = rho * a[:, 0] * a[:, 1]
    return replace(net, obs_cov_px=cov * 0.01), initial, datum


NETWORKS = {
    "free, image space": lambda: _free(1),
    "free, corrected space": lambda: _free(2, "corrected"),
    "kitchen sink, image space": lambda: _kitchen_sink(3),
    "kitchen sink, corrected space": lambda: _kitchen_sink(4, "corrected"),
    "correlated image observations": lambda: _correlated(5),
    "poor approximations": lambda: _free(1, perturb=0.3, n_points=60),  # two trial steps rejected
}


def _unknowns(net, initial, datum):
    free = datum.kind == "free"
    fixed = (computational_base(net, initial, len(net.distance_value) > 0) if free
             else held_exterior(net, initial, datum))
    return build_unknown_index(net, fixed)


def _states(net, initial):
    """The approximations and two random states around them: trial points as a solver meets them."""
    rng = np.random.default_rng(7)
    return [initial] + [perturbed(initial, rng, 1e-3, 1.0) for _ in range(2)]


@pytest.mark.parametrize("name", NETWORKS)
def test_the_residual_only_cost_is_the_linearisations_cost(name):
    net, initial, datum = NETWORKS[name]()
    ix = _unknowns(net, initial, datum)
    xy, cov = net.observations_mm()
    for st in _states(net, initial):
        res = evaluate_residuals(net, st, ix, xy, cov)
        full = linearise(net, st, ix, xy, cov)
        assert res.cost == pytest.approx(full.cost, rel=1e-12, abs=0)
        # and the sum of squares of the dense residual vector, assembled term by term
        dense = residual_vector(net, st, ix, xy, cov)
        assert res.cost == pytest.approx(float(dense @ dense), rel=1e-12, abs=0)
        np.testing.assert_array_equal(res.image["e"], full.image["e"])


@pytest.mark.parametrize("name", NETWORKS)
def test_normals_from_evaluated_residuals_are_the_normals_formed_from_scratch(name):
    net, initial, datum = NETWORKS[name]()
    ix = _unknowns(net, initial, datum)
    xy, cov = net.observations_mm()
    st = _states(net, initial)[1]
    scratch = linearise(net, st, ix, xy, cov)
    reused = linearise(net, st, ix, xy, cov, residuals=evaluate_residuals(net, st, ix, xy, cov))
    for what in ("N1", "Nbar", "N2", "rhs1", "rhs2"):
        np.testing.assert_array_equal(getattr(reused, what), getattr(scratch, what), err_msg=what)
    np.testing.assert_array_equal(reused.image["J"], scratch.image["J"])
    assert reused.cost == scratch.cost


@pytest.mark.parametrize("name", NETWORKS)
def test_the_solution_is_that_of_linearising_every_trial(name):
    net, initial, datum = NETWORKS[name]()
    new = solve_bundle(net, initial, datum)
    old = solve_bundle(net, initial, datum, SolverOptions(_linearise_trials=True))
    assert new.converged and old.converged
    assert new.iterations == old.iterations
    np.testing.assert_allclose(new.history, old.history, rtol=1e-10, atol=0)
    for what in ("io", "R", "X0", "xyz"):
        a, b = getattr(new.state, what), getattr(old.state, what)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(np.abs(b).max(), 1.0), err_msg=what)
    np.testing.assert_allclose(new.lin.N1, old.lin.N1, rtol=0, atol=1e-10 * np.abs(old.lin.N1).max())
    assert new.sigma0 == pytest.approx(old.sigma0, rel=1e-10)
    # the work: every trial judged by residuals, the normals formed once per accepted step
    trials = old.evaluations["linearisations"] - 1
    assert old.evaluations["residual_evaluations"] == 0
    assert new.evaluations == {"linearisations": 1 + new.iterations, "residual_evaluations": trials}
    assert trials >= new.iterations
    if name == "poor approximations":
        assert trials > new.iterations  # the damped retries are exercised


def test_a_diverging_adjustment_fails_as_it_did():
    from kembla.adjust.errors import AdjustmentError
    net, initial, datum = _free(0, perturb=0.3)
    messages = []
    for options in (SolverOptions(), SolverOptions(_linearise_trials=True)):
        with pytest.raises(AdjustmentError) as err:
            solve_bundle(net, initial, datum, options)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "no step lowers" in messages[0]


def _blas_threads_now():
    from threadpoolctl import threadpool_info
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


@pytest.fixture
def threads_reset():
    from kembla.adjust import blas_threads
    yield blas_threads
    blas_threads.set_threads(None)


def test_the_thread_rule_holds_small_problems_to_one_thread(threads_reset):
    bt = threads_reset
    assert bt.threads_for(bt.SIZE_FOR_MORE_THREADS - 1) == 1
    assert bt.threads_for(bt.SIZE_FOR_MORE_THREADS) is None  # BLAS as it is
    bt.set_threads(3)
    assert bt.threads_for(10) == 3 and bt.threads_for(10 ** 6) == 3
    bt.set_threads(None)
    assert bt.threads_for(10) == 1
    from kembla.adjust.errors import InputError
    with pytest.raises(InputError, match="--threads must be at least 1"):
        bt.set_threads(0)


def test_the_solver_runs_under_the_chosen_number_of_blas_threads(threads_reset):
    bt = threads_reset
    before = _blas_threads_now()
    net, initial, datum = _free(1)
    seen = []
    solve_bundle(net, initial, datum, progress=lambda *a: seen.append(_blas_threads_now()))
    assert seen and all(n == [1] * len(before) for n in seen)  # a small network: one thread
    assert _blas_threads_now() == before
    bt.set_threads(2)  # --threads 2: the whole process, the solver included
    assert _blas_threads_now() == [2] * len(before)
    seen.clear()
    solve_bundle(net, initial, datum, progress=lambda *a: seen.append(_blas_threads_now()))
    assert all(n == [2] * len(before) for n in seen)
    bt.set_threads(None)
    assert _blas_threads_now() == before


def test_the_command_line_passes_threads_and_ends_them_with_the_run(tmp_path, monkeypatch, threads_reset):
    from kembla.experiments import cli
    from networks import write_project_files
    sim = convergent_network(np.random.default_rng(3), n_points=40)
    project = write_project_files(tmp_path / "p", sim.net, sim.initial.xyz, ("c", "xp", "yp", "K1"))
    calls = []
    real = threads_reset.set_threads
    monkeypatch.setattr(threads_reset, "set_threads", lambda n: (calls.append(n), real(n))[1])
    before = _blas_threads_now()
    assert cli.main(["adjust", str(project), "--out", str(tmp_path / "out"), "--threads", "2", "--quiet"]) == 0
    assert calls == [2, None] and _blas_threads_now() == before
    assert cli.main(["adjust", str(project), "--out", str(tmp_path / "out2"), "--threads", "0", "--quiet"]) == 2
    help_text = {c: _help(cli, c) for c in ("adjust", "design", "study", "demo", "render", "measure")}
    assert all("--threads" in help_text[c] for c in ("adjust", "design", "study", "demo"))
    assert not any("--threads" in help_text[c] for c in ("render", "measure"))


def _help(cli, command):
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        cli.main([command, "--help"])
    return out.getvalue()
