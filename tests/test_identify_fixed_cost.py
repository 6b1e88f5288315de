"""The shortcuts of identification's fixed cost keep every value: the outlier rounds skipped where
no pair exceeds the threshold, the first round's ceiling computed straight from the slots, the
refinement's problems kept packed, the stored positions gathered in complex form, the evidence
parameters made once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent.bench.identify import database, seen_copy
from agent.method.evidence import EvidenceParams
from agent.method.identify import IdentifyParams, MapIndex, score_candidates
from agent.method.matching import robust_refine


def _query(size: int = 30):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(size)
    maps = database(rng, size, "near_duplicate")
    return seen_copy(rng, maps[size // 2][1]), MapIndex.from_maps(maps)


def _candidates(size: int = 30):  # type: ignore[no-untyped-def]
    return score_candidates(*_query(size), IdentifyParams()).candidates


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


def test_the_screen_ceiling_at_the_optimum_is_the_score_with_each_pair_capped():
    scores = score_candidates(*_query(), dataclasses.replace(IdentifyParams(), exact_below=10**6))
    cand = scores.candidates
    d2 = scores.d2  # (k, B) at each map's optimum, no pair dropped (near-duplicates)
    assert not scores.outliers.any()
    for b in range(cand.rows.size):
        one = np.array([b])
        uncapped = cand.screen_ceiling(one, scores.theta[one], float(d2.max()) * 2.0)
        assert uncapped == pytest.approx(scores.W[b], rel=1e-9)  # the optimal translation, the same d²
        cap = float(np.median(d2[:, b][cand.slots[:, b] >= 0]))
        capped = np.minimum(d2[:, b], cap)[cand.slots[:, b] >= 0].mean()
        assert cand.screen_ceiling(one, scores.theta[one], cap) == pytest.approx(capped, rel=1e-9)
    # Of several maps, the largest; a rotation off the optimum only raises the uncapped one.
    every = np.arange(cand.rows.size)
    assert cand.screen_ceiling(every, scores.theta, 1e9) == pytest.approx(scores.W.max(), rel=1e-9)
    assert cand.screen_ceiling(every[:1], scores.theta[:1] + 0.05, 1e9) > scores.W[0]
