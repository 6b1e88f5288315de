"""The screen refines exactly the maps that can be among the best two, however it schedules them.

Its rule: the two eligible maps of lowest lower bound are refined, then every eligible map whose
bound does not exceed the second of their exact W; the others report their bound. Checked
against a reference that refines every map, on databases small enough to be refined in one
round and large enough to need two, of near-duplicate and of random maps.
"""

from __future__ import annotations

import numpy as np
import pytest

import agent.method.identify as identify_module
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


@pytest.mark.parametrize("size", [40, 200])
def test_a_near_duplicate_database_is_refined_in_one_round(monkeypatch, size):
    # The first round's estimate of the cutoff (the first two's robust score at the screen's
    # rotation) takes in every map that turns out needed, so no second round is run; the old
    # ceiling was always infinite, and such a database took two.
    rng = np.random.default_rng(size)
    maps = database(rng, size, "near_duplicate")
    index = MapIndex.from_maps(maps)
    current = seen_copy(rng, maps[size // 2][1])
    rounds = []
    real_refine = identify_module.refine
    monkeypatch.setattr(identify_module, "refine",
                        lambda s, todo, p: (rounds.append(todo.size), real_refine(s, todo, p)))
    screened = score_candidates(current, index, IdentifyParams())
    assert len(rounds) == 1 and rounds[0] >= screened.exact.sum() > 2


@pytest.mark.parametrize("kind", ["near_duplicate", "random"])
def test_candidate_slots_pair_each_current_landmark_with_its_namesake(kind):
    rng = np.random.default_rng(7)
    maps = database(rng, 30, kind)
    index = MapIndex.from_maps(maps)
    current = seen_copy(rng, maps[15][1])
    for n_min in (2, 10):  # random maps: every map a candidate at 2, only some at 10
        rows, slots = index.candidate_slots(current, n_min)
        expected_rows = [b for b, (_, m) in enumerate(maps) if len(set(m.ids) & set(current.ids)) >= n_min]
        assert rows.tolist() == expected_rows and slots.flags.c_contiguous
        for column, b in enumerate(rows):
            stored = maps[b][1]
            for j, lid in enumerate(current.ids):
                if lid in stored.ids:
                    partner = slots[j, column]
                    assert [index.x_m[partner], index.y_m[partner]] == stored.means_m[stored.ids.index(lid)].tolist()
                else:
                    assert slots[j, column] == -1
