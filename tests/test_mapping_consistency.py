"""Statistical consistency of the stochastic map on seeded simulated runs."""

from __future__ import annotations

import math

import numpy as np

from agent.method.consistency import chi2_quantile
from agent.method.stochastic_map import StochasticMap
from tests import mapping_sim as sim

RUNS = 100
STEPS = 120


def simulate():
    """Robot-pose NEES per run and step (RUNS, STEPS); landmark errors at first sight and at the end."""
    nees = np.zeros((RUNS, STEPS))
    first_err, final_err = [], []
    for run in range(RUNS):
        rng = np.random.default_rng(1000 + run)
        lm = sim.landmarks(rng)
        m = StochasticMap(sim.NOISE)
        first: dict[str, float] = {}
        for k, step in enumerate(sim.run(rng, lm, steps=STEPS)):
            m.predict(step.delta)
            m.update(step.observations)
            for lid in m.landmark_ids:
                if lid not in first:
                    j = 3 + 2 * m.landmark_ids.index(lid)
                    first[lid] = float(np.hypot(*(m.x[j:j + 2] - lm[int(lid[1:])])))
            e = step.true_pose - m.x[:3]
            e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
            nees[run, k] = e @ np.linalg.solve(m.P[:3, :3], e)
        out = m.landmark_map()
        for lid, mean in zip(out.ids, out.means_m, strict=True):
            first_err.append(first[lid])
            final_err.append(float(np.hypot(*(mean - lm[int(lid[1:])]))))
    return nees, np.array(first_err), np.array(final_err)


def test_robot_pose_nees_inside_the_95_percent_band_and_landmarks_converge() -> None:
    nees, first_err, final_err = simulate()
    lo = chi2_quantile(3 * RUNS, -1.959964) / RUNS
    hi = chi2_quantile(3 * RUNS, 1.959964) / RUNS
    mean_nees = nees.mean(axis=0)  # average over runs, per step (Bar-Shalom's ANEES)
    inside = (lo <= mean_nees) & (mean_nees <= hi)
    # A consistent filter keeps ~95 % of the steps inside the 95 % band; the steps are correlated in
    # time, so allow some slack below, and ask the end of the run (after closing the circle) too.
    assert inside.mean() >= 0.85, (lo, hi, inside.mean(), mean_nees[::10].round(2).tolist())
    assert lo <= mean_nees[-10:].mean() <= hi, mean_nees[-10:].round(2).tolist()
    # Landmarks re-observed all along the circle end up far better placed than at first sight.
    assert np.median(final_err) < 0.6 * np.median(first_err), (np.median(final_err), np.median(first_err))
    assert np.median(final_err) > 0.0


def test_landmark_marginal_variances_never_grow() -> None:
    rng = np.random.default_rng(5)
    lm = sim.landmarks(rng)
    m = StochasticMap(sim.NOISE)
    prev: dict[str, float] = {}
    for step in sim.run(rng, lm, steps=STEPS):
        m.predict(step.delta)
        m.update(step.observations)
        out = m.landmark_map()
        for lid, cov in zip(out.ids, out.covs_m2, strict=True):
            tr = float(np.trace(cov))
            assert tr <= prev.get(lid, math.inf) * (1 + 1e-12)
            prev[lid] = tr
        assert np.linalg.eigvalsh(m.P).min() > -1e-9
