"""The refinement's pairs as the index gathers them (PairColumns, pairs first, complex form) are the
pairs of the candidates' PairBatch, laid out in C order, and refining either gives the same fit."""

from __future__ import annotations

import numpy as np
import pytest

from agent.bench.identify import database, seen_copy
from agent.method.identify import IdentifyParams, MapIndex, score_candidates
from agent.method.matching import PairColumns, _Profile, robust_refine


def _candidates(kind: str, size: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(size)
    maps = database(rng, size, kind)
    current = seen_copy(rng, maps[size // 2][1])
    return score_candidates(current, MapIndex.from_maps(maps), IdentifyParams()).candidates


@pytest.mark.parametrize("kind", ["near_duplicate", "random"])
def test_the_gathered_columns_are_the_batch_of_the_same_candidates_in_c_order(kind):
    cand = _candidates(kind, 60)
    sub = np.random.default_rng(1).permutation(cand.rows.size)[:25]
    gathered = cand.pair_columns(sub)
    reference = PairColumns.of(cand.pair_batch(sub))
    for name in ("cur_m", "sto_m", "var_m2", "aniso_l", "aniso_lp"):
        np.testing.assert_allclose(getattr(gathered, name), getattr(reference, name), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(gathered.mask, reference.mask)
    # C order: every op of the profile runs over contiguous rows (a[:, sub] gathers in F order).
    assert all(getattr(gathered, name).flags.c_contiguous for name in ("cur_m", "sto_m", "var_m2", "mask"))
    rows = np.array([3, 0, 7])
    assert all(a.flags.c_contiguous for a in (gathered.take(rows).cur_m, _Profile.of_columns(gathered).take(rows).p))


@pytest.mark.parametrize("outlier_d2", [13.8, 0.0])
def test_refining_the_columns_or_the_batch_gives_the_same_fit(outlier_d2):
    cand = _candidates("near_duplicate", 40)
    sub = np.arange(cand.rows.size)
    from_columns = robust_refine(cand.pair_columns(sub), outlier_d2, 0.25, 3)
    from_batch = robust_refine(cand.pair_batch(sub), outlier_d2, 0.25, 3)
    np.testing.assert_allclose(from_columns.W, from_batch.W, rtol=1e-9)
    np.testing.assert_allclose(from_columns.theta, from_batch.theta, atol=1e-7)
    np.testing.assert_array_equal(from_columns.dropped, from_batch.dropped)
    np.testing.assert_allclose(from_columns.log_det, from_batch.log_det, rtol=1e-9, atol=1e-12)
