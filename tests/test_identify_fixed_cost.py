"""The shortcuts of identification's fixed cost keep every value: the outlier rounds and the
truncation skipped where no pair exceeds the threshold, the refinement's problems kept packed,
the stored positions gathered in complex form, the evidence parameters made once."""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.bench.identify import database, seen_copy
from agent.method.evidence import EvidenceParams
from agent.method.identify import IdentifyParams, MapIndex, score_candidates
from agent.method.matching import robust_refine, truncated_error


def _candidates(size: int = 30):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(size)
    maps = database(rng, size, "near_duplicate")
    current = seen_copy(rng, maps[size // 2][1])
    return score_candidates(current, MapIndex.from_maps(maps), IdentifyParams()).candidates


def test_the_evidence_parameters_are_made_once_and_follow_a_replaced_field():
    params = IdentifyParams(change_probability=0.02)
    assert params.evidence is params.evidence
    assert params.evidence == EvidenceParams(0.02, params.miss_probability, params.new_place_prior,
                                             params.temperature)
    assert dataclasses.replace(params, temperature=2.0).evidence.temperature == 2.0
    assert params == IdentifyParams(change_probability=0.02)  # the cached value is no field


def test_the_complex_positions_are_the_stored_coordinates():
    index = MapIndex.from_maps(database(np.random.default_rng(5), 12, "random"))
    np.testing.assert_array_equal(index.pos_m.real, index.x_m)
    np.testing.assert_array_equal(index.pos_m.imag, index.y_m)


def test_each_problem_refines_alike_alone_and_beside_problems_that_drop_outliers():
    cand = _candidates()
    columns = cand.pair_columns(np.arange(cand.rows.size))
    # Move one landmark of a few stored maps far: those drop it, the others have nothing to drop.
    moved = np.array([2, 9, 17])
    sto_m = columns.sto_m.copy()
    sto_m[0, moved] += 2.0
    columns = dataclasses.replace(columns, sto_m=sto_m)
    together = robust_refine(columns, 13.8, 0.25, 3)
    assert together.dropped[moved, 0].all() and together.dropped.sum() == moved.size
    for b in (0, 2, 5, 9):
        alone = robust_refine(columns.take(np.array([b])), 13.8, 0.25, 3)
        np.testing.assert_array_equal(alone.dropped[0], together.dropped[b])
        for name in ("theta", "T", "W", "d2", "log_det", "residual_m"):  # a batch rounds a few alike (SIMD)
            np.testing.assert_allclose(getattr(alone, name)[0], getattr(together, name)[b], rtol=1e-12,
                                       atol=1e-15, err_msg=name)


def test_the_truncated_error_without_a_pair_above_the_threshold_is_the_mean_d2():
    cand = _candidates()
    columns = cand.pair_columns(np.arange(cand.rows.size))
    fit = robust_refine(columns, 0.0, 0.25, 3)
    threshold = float(fit.d2.max()) * 2.0  # above every pair's d²: nothing is truncated
    np.testing.assert_allclose(truncated_error(columns, fit.theta, threshold, 0.25, 3), fit.W, rtol=1e-9)
    # A threshold some pairs exceed lowers the estimate by their excess.
    assert np.all(truncated_error(columns, fit.theta, threshold / 50, 0.25, 3) <= fit.W * (1 + 1e-12))
