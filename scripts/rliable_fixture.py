#!/usr/bin/env python3
"""Writes trainer/tests/data/rliable_fixture.json: fixed scores and what the `rliable` package
computes from them (IQM, median, probability of improvement, 95 % stratified-bootstrap
intervals, and the probability of improvement's interval under rliable's independent
bootstrap of the two algorithms), for the cross-check test of trainer/src/stats.rs (tests/rliable_crosscheck.rs).

    pip install rliable && python3 scripts/rliable_fixture.py
"""
import json
from pathlib import Path

import numpy as np
from rliable import library, metrics

rng = np.random.default_rng(2021)
# [runs, tasks] as rliable wants them: 7 runs of 3 tasks, and a second algorithm.
x = np.round(rng.beta(2.0, 2.0, size=(7, 3)), 4)
y = np.round(rng.beta(1.5, 2.5, size=(7, 3)), 4)
iqm = lambda s: np.array([metrics.aggregate_iqm(s)])
med = lambda s: np.array([metrics.aggregate_median(s)])
_, ci_iqm = library.get_interval_estimates({"x": x}, iqm, reps=50000)
_, ci_med = library.get_interval_estimates({"x": x}, med, reps=50000)
# A pair of score matrices: rliable resamples each on its own (StratifiedIndependentBootstrap).
_, ci_poi = library.get_interval_estimates(
    {"x,y": (x, y)}, metrics.probability_of_improvement, reps=50000
)
out = {
    "x_runs_by_task": x.T.tolist(),
    "y_runs_by_task": y.T.tolist(),
    "iqm_x": float(metrics.aggregate_iqm(x)),
    "median_of_task_means_x": float(metrics.aggregate_median(x)),
    "probability_of_improvement_x_over_y": float(metrics.probability_of_improvement(x, y)),
    "iqm_x_ci95": [float(v) for v in ci_iqm["x"][:, 0]],
    "median_x_ci95": [float(v) for v in ci_med["x"][:, 0]],
    "probability_of_improvement_x_over_y_ci95": [float(v) for v in np.ravel(ci_poi["x,y"])],
    "reps": 50000,
}
path = Path(__file__).resolve().parent.parent / "trainer/tests/data/rliable_fixture.json"
path.write_text(json.dumps(out, indent=1) + "\n")
print(json.dumps(out))
