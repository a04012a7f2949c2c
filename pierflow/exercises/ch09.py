"""Checks of chapter 09's graded exercises (an exact test between rows, latency per step, straightness)."""
from __future__ import annotations

import numpy as np

from . import call, expect, number, on_val_cases, projection

SLOPE = (0.017106, -0.017974, 0.087133)   # projection of the shipped latency slope [ms per step]
SHIFT = (0.026825, 0.011413, 0.001062)    # projection of the k = 1 / k = 10 end-point shifts, val 0-2


def fisher_p(fn) -> None:
    """``fisher_p(s1, n1, s2, n2)``: the two-sided exact test, against ``scipy.stats.fisher_exact``."""
    from scipy.stats import fisher_exact
    for s1, n1, s2, n2 in ((1955, 2000, 1978, 2000), (18, 20, 12, 20), (5, 5, 0, 5), (40, 50, 41, 50)):
        got = number(call(fn, "fisher_p", s1, n1, s2, n2, about="the exact test's p-value against scipy's"),
                     "fisher_p(...)")
        want = float(fisher_exact([[s1, n1 - s1], [s2, n2 - s2]]).pvalue)
        expect(abs(got - want) <= 1e-6 + 1e-4 * want,
               f"for {s1}/{n1} against {s2}/{n2} your p-value is {got:.4g}, scipy.stats.fisher_exact gives {want:.4g}: "
               "with the margins fixed, the first row's successes follow a hypergeometric law; the two-sided p sums "
               "the probabilities of every table no more likely than the observed one")


def ms_per_step(fn) -> None:
    """``ms_per_step(abl)``: the latency slope of the shipped step sweep (least squares)."""
    import json

    from ..config import DATA_DIR
    abl = json.loads((DATA_DIR / "results" / "ablations.json").read_text())
    got = number(call(fn, "ms_per_step", abl, about="the shipped latency's growth per Euler step"), "ms_per_step(abl)")
    expect(np.allclose(projection([got]), SLOPE, rtol=1e-3),
           f"your slope is {got:.4f} ms per step, not the hidden one: fit mean decision latency "
           "(`row[\"latency_ms\"][\"mean\"]`) against `row[\"k\"]` over the rows of `abl[\"steps\"]` by least squares; "
           "each Euler step is one more network call, so the slope is close to one call's cost")


def candidate_shift(fn) -> None:
    """``candidate_shift(case)``: how far 10 Euler steps move the first chunk's end point from 1 step's."""
    got = on_val_cases(fn, "candidate_shift", 3, about="the end-point shift between k = 1 and k = 10")
    expect(all(g >= 0 for g in got), f"your shifts {np.round(got, 4).tolist()} should be distances (>= 0)")
    expect(np.allclose(projection(got), SHIFT, atol=2e-3),
           f"your shifts on validation cases 0-2 are {np.round(got, 4).tolist()} m, not the hidden ones: plan the "
           "first view (`View.from_world(0.0, case.start, case.goal, case.obstacles)`) with "
           "`load_controller(\"pierflow\", M=1, k=1)` and with `k=10`, roll both chunks out with Eq. 7 and "
           "measure the distance between their end positions")
