"""The screen refines exactly the maps that can be among the best two, however it schedules them.

Its rule: the two eligible maps of lowest lower bound are refined, then every eligible map whose
bound does not exceed the second of their exact W; the others report their bound. Checked
against a reference that refines every map, on databases small enough to be refined in one
round and large enough to need two, of near-duplicate and of random maps.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.bench.identify import database, seen_copy
from agent.method.identify import IdentifyParams, MapIndex, score_candidates
from agent.method.matching import error_lower_bound


@pytest.mark.parametrize("kind", ["near_duplicate", "random"])
@pytest.mark.parametrize("size", [12, 40, 200])
def test_the_refined_maps_are_the_lowest_two_and_those_whose_bound_is_below_the_second(kind, size):
    rng = np.random.default_rng(size)
    maps = database(rng, size, kind)
    index = MapIndex.from_maps(maps)
    current = seen_copy(rng, maps[size // 2][1])
    params = IdentifyParams()
    screened = score_candidates(current, index, params)
    every = score_candidates(current, index, IdentifyParams(exact_below=10**9))
    np.testing.assert_array_equal(screened.candidates.rows, every.candidates.rows)
    bound = error_lower_bound(every.candidates.pair_batch(np.arange(every.W.size)))
    eligible = every.n >= params.min_landmarks
    first = np.flatnonzero(eligible)[np.argsort(bound[eligible])[:2]]
    cutoff = np.sort(every.W[first])[1]
    expected = eligible & (bound <= cutoff)
    expected[first] = True
    np.testing.assert_array_equal(screened.exact, expected)
    np.testing.assert_allclose(screened.W[expected], every.W[expected], rtol=1e-12)
    np.testing.assert_allclose(screened.W[~expected], bound[~expected], rtol=1e-9)
    assert np.all(np.isnan(screened.theta[~expected])) and not screened.outliers[~expected].any()
    np.testing.assert_array_equal(screened.outliers[expected], every.outliers[expected])
