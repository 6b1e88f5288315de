"""The evidence and residuals of the refined maps come from the refinement's own pass: they are
what a per-map fit at the same alignment gives, and the alignment is the per-map minimum.

Reference: each problem on its own, as a batch of one (for a database: the two maps associated by
id, batch_from_maps) — `pair_fit` (covariances rotated, the residual of eq. 2 in Cartesian form) at
the refined alignment, and the grid-and-golden-section minimum of W*(θ) of
tests/test_matching_exact.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.bench.identify import database, seen_copy
from agent.method.evidence import differs_somewhere, log_likelihood_ratio, pair_log_density
from agent.method.identify import IdentifyParams, MapIndex, _evidence, score_candidates
from agent.method.matching import PairBatch, batch_from_maps, pair_fit, robust_refine, rotate_points
from tests.test_matching_exact import problem, reference_minimum, stack

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)


def _with_outlier(rng: np.random.Generator, one: PairBatch) -> PairBatch:
    """The problem with one stored landmark moved far (a changed room)."""
    lp_m = one.lp_m.copy()
    lp_m[0, int(rng.integers(one.mask.shape[1]))] += rng.normal(scale=3.0, size=2)
    return PairBatch(one.l_m, lp_m, one.cov_l, one.cov_lp, one.mask)


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_the_refinement_reports_the_per_map_fit_at_its_alignment(seed):
    rng = np.random.default_rng(seed)
    problems = [problem(rng, adversarial=False) for _ in range(5)]
    problems = [_with_outlier(rng, p) if rng.random() < 0.5 else p for p in problems]
    batch = stack(problems)  # padded to the largest: the fit must ignore the padding
    fit = robust_refine(batch, 13.8, 0.25, 3)
    for b, one in enumerate(problems):
        k = one.mask.shape[1]
        d2, log_det = pair_fit(one, fit.theta[b:b + 1], fit.T[b:b + 1])
        np.testing.assert_allclose(fit.d2[b, :k], d2[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fit.log_det[b, :k], log_det[0], rtol=1e-9, atol=1e-12)
        assert np.all(fit.d2[b, k:] == 0) and np.all(fit.log_det[b, k:] == 0)
        x = rotate_points(one.l_m, fit.theta[b:b + 1]) + fit.T[b] - one.lp_m
        kept = ~fit.dropped[b, :k]
        assert fit.residual_m[b] == pytest.approx(np.hypot(x[0, kept, 0], x[0, kept, 1]).mean(), rel=1e-9)
        # The truncated score is the per-pair fit with each dropped pair at the cap.
        expected_w = (d2[0][kept].sum() + 13.8 * (~kept).sum()) / k
        assert fit.W[b] == pytest.approx(expected_w, rel=1e-9, abs=1e-12)


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_with_nothing_dropped_the_refined_score_is_the_per_map_minimum(seed):
    rng = np.random.default_rng(seed)
    problems = [problem(rng, adversarial=False) for _ in range(4)]
    fit = robust_refine(stack(problems), 0.0, 0.25, 3)
    for b, one in enumerate(problems):
        _, w_ref = reference_minimum(one)
        assert fit.W[b] == pytest.approx(w_ref, rel=1e-9, abs=1e-12)
        assert not fit.dropped[b].any()


@pytest.mark.parametrize("kind", ["near_duplicate", "random"])
@pytest.mark.parametrize("size", [10, 100])
def test_the_evidence_of_each_refined_map_is_that_of_its_own_fit(kind, size):
    rng = np.random.default_rng(size + 1)
    maps = database(rng, size, kind)
    index = MapIndex.from_maps(maps)
    current = seen_copy(rng, maps[size // 2][1])
    params = IdentifyParams()
    s = score_candidates(current, index, params)
    judged = np.flatnonzero(s.exact & (s.n >= params.min_landmarks))
    llr, llr_twin, changed = _evidence(s, judged, params, None)
    for j, b in enumerate(judged):
        # The pairs of this map alone, associated by id, with the unmodelled error on Σ_l.
        one, _ = batch_from_maps(current, maps[int(s.candidates.rows[b])][1])
        one = PairBatch(one.l_m, one.lp_m, one.cov_l + params.model_sigma_m**2 * np.array([1.0, 0.0, 1.0]),
                        one.cov_lp, one.mask)
        log_density = pair_log_density(*pair_fit(one, s.theta[b:b + 1], s.T[b:b + 1]))
        log_area = np.log(index.extent_m[s.candidates.rows[b:b + 1]] + 2.0 * params.area_margin_m).sum(axis=1)
        log_area_new = float(np.log(np.ptp(current.means_m, axis=0) + 2.0 * params.area_margin_m).sum())
        n_added = np.array([len(current) - s.n[b]])
        ev = params.evidence
        ref = log_likelihood_ratio(log_density, one.mask, log_area, log_area_new, n_added, np.zeros(1),
                                   ev.change_probability, ev.miss_probability)
        stored = maps[int(s.candidates.rows[b])][1]
        twin = np.array([params.twin_difference])
        ref_twin = (log_likelihood_ratio(log_density, one.mask, log_area, log_area_new, n_added, np.zeros(1),
                                         twin, ev.miss_probability)
                    + differs_somewhere(log_density, one.mask, log_area, n_added, np.zeros(1), np.array([len(stored)]),
                                        twin, ev.miss_probability))
        assert llr[j] == pytest.approx(ref[0], rel=1e-9, abs=1e-9)
        assert llr_twin[j] == pytest.approx(ref_twin[0], rel=1e-9, abs=1e-9)
        agree = np.log1p(-ev.change_probability) + log_density[0] + log_area[0]
        in_current = np.isin(current.ids, stored.ids)
        np.testing.assert_array_equal(changed[j][in_current], agree < np.log(ev.change_probability))
        assert not changed[j][~in_current].any()
