"""Are the pass points' RMSEs of two tests significantly different?

Two questions, two tests (docs/space.md):

* *On one survey* (the paper's question): the F test of the variance ratio
  F = RMSE_k² / RMSE_ref², each RMSE from the n pass points' errors against the truth
  (n degrees of freedom), two-sided at 95 %: different if F lies outside
  [F(0.025; n, n), F(0.975; n, n)]. It treats the points' errors as independent, which
  a common datum error is not, so it is a screening test; the draws show how often it
  fires.
* *In expectation* (over photographings): the paired t test of RMSE_k − RMSE_ref over
  the draws, two-sided at 95 %: does rounding the control change the accuracy one can
  expect, whatever a single survey shows.

The reference is the first test of the first method with unrounded control.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LEVEL = 0.95


def reference_test(f) -> str:
    for t in f.test:
        if t.method == "first" and t.rounding_m == 0:
            return t.name
    return f.test[0].name


def f_test(rmse: np.ndarray, rmse_ref: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Variance ratios and whether each lies outside the two-sided 95 % interval."""
    ratio = (np.asarray(rmse) / np.asarray(rmse_ref)) ** 2
    lo, hi = stats.f.ppf([(1 - LEVEL) / 2, (1 + LEVEL) / 2], n, n)
    return ratio, (ratio < lo) | (ratio > hi)


def paired_t(a: np.ndarray, b: np.ndarray) -> dict:
    """Paired t test of a − b over the draws (axis 0), per coordinate."""
    d = np.asarray(a) - np.asarray(b)
    t, p = stats.ttest_rel(a, b, axis=0)
    return {"mean_difference_m": d.mean(axis=0).tolist(), "t": np.atleast_1d(t).tolist(),
            "p": np.atleast_1d(p).tolist(), "significant": (np.atleast_1d(p) < 1 - LEVEL).tolist()}


def significance(runs: list, f, n_pass: int) -> dict:
    """For every test against the reference: the F test on the first draw, how often it
    is significant over all draws, and (with two draws or more) the paired t test."""
    ref = reference_test(f)
    lo, hi = stats.f.ppf([(1 - LEVEL) / 2, (1 + LEVEL) / 2], n_pass, n_pass)
    out = {"reference": ref, "level": LEVEL, "degrees_of_freedom": n_pass, "f_interval": [float(lo), float(hi)],
           "tests": {}}
    ref_rmse = np.array([r[ref]["pass_rmse_m"] for r in runs])
    for t in f.test:
        if t.name == ref:
            continue
        rmse = np.array([r[t.name]["pass_rmse_m"] for r in runs])
        ratio, sig = f_test(rmse, ref_rmse, n_pass)
        entry = {"f_ratio_draw0": ratio[0].tolist(), "significant_draw0": sig[0].tolist(),
                 "significant_fraction": sig.mean(axis=0).tolist()}
        if len(runs) >= 2:
            entry["paired_t"] = paired_t(rmse, ref_rmse)
        out["tests"][t.name] = entry
    return out
