"""Identification without unique ids: the triangle-pattern index finds correspondence and
alignment together, unique ids stay the special case, and a room not stored is not accepted."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.bench.identify_classes import alike_room, seen_by_class
from agent.method.identify import IdentifyParams, MapIndex, identify, refine, score_candidates
from agent.method.matching import complex_covs, cov_triples
from agent.method.patterns import Landmarks, TriangleIndex, assignment_log_count, side_tolerance_sigmas
from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import EnvDatabase

SIGMA_M = 0.05


def room(rng: np.random.Generator, n: int, n_classes: int, name: str) -> LandmarkMap:
    return alike_room(rng, n, n_classes, name, SIGMA_M)


def visit(rng: np.random.Generator, stored: LandmarkMap, n_seen: int, theta_rad: float, shift_m: np.ndarray
          ) -> tuple[LandmarkMap, np.ndarray]:
    """n_seen landmarks of `stored` named by class only, moved by (theta, shift), σ noise; with
    the stored index of each (agent/bench/identify_classes.py)."""
    return seen_by_class(rng, stored, n_seen, theta_rad, shift_m, SIGMA_M)


def database(rng: np.random.Generator, n_maps: int, n_classes: int, n: int = 10) -> list[tuple[int, LandmarkMap]]:
    return [(j, room(rng, n, n_classes, f"room-{j}")) for j in range(n_maps)]


@pytest.mark.parametrize("n_classes", [1, 2, 3])
def test_the_correspondence_and_the_alignment_are_recovered_when_all_look_alike(n_classes):
    rng = np.random.default_rng(n_classes)
    maps = database(rng, 40, n_classes)
    index = MapIndex.from_maps(maps)
    for trial in range(5):
        j = int(rng.integers(len(maps)))
        theta, shift = rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3, 2)
        current, truth = visit(rng, maps[j][1], 7, theta, shift)
        scores = score_candidates(current, index, IdentifyParams())
        b = int(np.flatnonzero(scores.candidates.rows == j)[0])
        partner = scores.candidates.slots[:, b] - index.starts[j]
        assert partner.tolist() == truth.tolist(), f"trial {trial}"
        refine(scores, np.array([b]), IdentifyParams())  # (the screen refines by W, the evidence decides)
        # The refined alignment maps the current frame back onto the stored one: the inverse motion.
        assert math.remainder(scores.theta[b] + theta, 2 * math.pi) == pytest.approx(0.0, abs=0.03)
        estimate = identify(current, index)
        assert (estimate.state, estimate.env_id, estimate.n_matched) == ("identified", j, 7)


@pytest.mark.parametrize("n_classes", [1, 3])
def test_a_room_not_stored_is_not_accepted(n_classes):
    rng = np.random.default_rng(10 + n_classes)
    maps = database(rng, 60, n_classes)
    index = MapIndex.from_maps(maps[:30])
    for j in range(30, 60):
        current, _ = visit(rng, maps[j][1], 7, rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3, 2))
        assert identify(current, index).state != "identified", maps[j][1].name


def relabelled(m: LandmarkMap) -> LandmarkMap:
    """m with every landmark's class a name of its own (unique, but not its id)."""
    return LandmarkMap(m.ids, m.means_m, m.covs_m2, m.name, classes=tuple(f"class-{lid}" for lid in m.ids))


def test_unique_classes_give_the_id_based_result():
    """Unique ids are the special case: one instance per class pairs exactly as the ids do."""
    rng = np.random.default_rng(3)
    pool = [f"L{i:02d}" for i in range(14)]
    maps = []
    for j in range(25):
        ids = tuple(pool[i] for i in rng.choice(len(pool), 10, replace=False))
        maps.append((j, LandmarkMap.isotropic(ids, rng.uniform(-4, 4, (10, 2)), SIGMA_M, f"room-{j}")))
    by_id = MapIndex.from_maps(maps)
    by_class = MapIndex.from_maps([(j, relabelled(m)) for j, m in maps])
    assert by_class.repeated.all() and not by_id.repeated.any()
    for j in (0, 7, 19):
        current, keep = visit(rng, maps[j][1], 8, 0.4, np.array([1.0, -0.5]))
        by_ids = LandmarkMap(tuple(maps[j][1].ids[i] for i in keep), current.means_m, current.covs_m2)
        a, b = identify(by_ids, by_id), identify(relabelled(by_ids), by_class)
        assert (a.state, a.env_id, a.n_matched) == (b.state, b.env_id, b.n_matched) == ("identified", j, 8)
        assert b.score == pytest.approx(a.score, rel=1e-9)


def test_a_unique_current_map_pairs_by_id_with_unique_maps_and_by_class_with_the_others():
    rng = np.random.default_rng(4)
    alike = database(rng, 10, 1)
    unique = [(10 + j, LandmarkMap.isotropic(tuple(f"U{i}" for i in range(8)), rng.uniform(-4, 4, (8, 2)),
                                             SIGMA_M, f"unique-{j}")) for j in range(5)]
    index = MapIndex.from_maps(alike + unique)
    stored = unique[2][1]
    current = LandmarkMap.isotropic(stored.ids, stored.means_m + rng.normal(scale=0.02, size=(8, 2)), SIGMA_M)
    estimate = identify(current, index)
    assert (estimate.state, estimate.env_id, estimate.n_matched) == ("identified", 12, 8)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from("ABC"), min_size=1, max_size=9), st.integers(0, 2**31 - 1))
def test_the_assignment_count_is_the_falling_factorial_of_each_class(paired_classes, seed):
    """Σ_c log(n_c! / (n_c − p_c)!) for the pairs of one candidate; zero for unique classes."""
    rng = np.random.default_rng(seed)
    counts = {c: paired_classes.count(c) + int(rng.integers(0, 3)) for c in "ABC"}
    stored_classes = [c for c in "ABC" for _ in range(counts[c])]
    rows = {c: [r for r, sc in enumerate(stored_classes) if sc == c] for c in "ABC"}
    slots = np.array([rows[c].pop() for c in paired_classes] + [-1], dtype=np.int64)[:, None]
    codes = np.array(["ABC".index(c) for c in stored_classes], dtype=np.int64)
    multiplicity = np.array([counts[c] for c in stored_classes], dtype=np.int64)
    expected = sum(math.log(math.perm(counts[c], paired_classes.count(c))) for c in "ABC")
    assert assignment_log_count(slots, codes, multiplicity)[0] == pytest.approx(expected, abs=1e-9)
    unique = np.arange(len(stored_classes), dtype=np.int64)
    assert assignment_log_count(slots, unique, np.ones_like(unique))[0] == 0.0


def test_every_triangle_of_a_seen_subset_is_found():
    """Completeness of the lookup: noise-free, every triangle of the landmarks seen meets its
    stored triangle, whatever the order its sides sort in."""
    rng = np.random.default_rng(5)
    maps = database(rng, 30, 1)
    index = MapIndex.from_maps(maps)
    stored = index.x_m[:-1] + 1j * index.y_m[:-1]
    marks = Landmarks(stored, index.var_m2[:-1], index.aniso_m2[:-1], index.class_codes[:-1])
    z = side_tolerance_sigmas(13.8, 6)
    patterns = TriangleIndex(marks, index.starts, np.arange(len(maps)), z)
    j = 11
    keep = np.array([0, 2, 3, 5, 8, 9])
    rows = index.starts[j] + keep
    current = Landmarks(stored[rows] * np.exp(0.3j) + (1 - 2j), marks.var_m2[rows], marks.aniso_m2[rows],
                        marks.classes[rows])
    found_rows, found = patterns.lookup(current, z)
    in_map = patterns.owner[found] == j
    truth = {tuple(sorted(t)) for t in rows[np.array(list(itertools.combinations(range(6), 3)))]}
    hits = {tuple(sorted(patterns.rows[t])) for t, ok in zip(found, in_map, strict=True) if ok}
    assert truth <= hits
    # And each hit's current rows name the same landmarks as its stored triangle's, vertex by vertex.
    agree = [tuple(rows[r]) == tuple(patterns.rows[t]) for r, t, ok in zip(found_rows, found, in_map, strict=True)
             if ok and set(rows[r]) == set(patterns.rows[t])]
    assert agree and all(agree)


def test_the_side_tolerance_misses_a_map_sharing_all_but_one_landmark_with_the_tail_of_the_gate():
    """A stored map sharing m = 3 or 4 landmarks with the current map (which holds one more) has
    every one of its triangles missed by the side test with the probability that a χ²(2) distance
    exceeds the gate (0.1 % at the default), no more and not far less; sharing 5, never here."""
    gate = -2.0 * math.log(1e-3)
    rng = np.random.default_rng(7)
    trials, sigma_stored_m, sigma_current_m = 200_000, 0.05, 0.03
    sd = math.sqrt(2.0 * sigma_stored_m**2 + 2.0 * sigma_current_m**2)  # of a difference of two sides
    for shared, (low, high) in ((3, (0.8, 1.2)), (4, (0.5, 1.2)), (5, (0.0, 0.05))):
        z = side_tolerance_sigmas(gate, shared + 1)
        truth = rng.uniform(-4.0, 4.0, (trials, shared, 2))
        current = truth + rng.normal(scale=sigma_current_m, size=truth.shape)
        stored = truth + rng.normal(scale=sigma_stored_m, size=truth.shape)
        side_ok = {(a, b): np.abs(np.linalg.norm(current[:, a] - current[:, b], axis=1)
                                  - np.linalg.norm(stored[:, a] - stored[:, b], axis=1)) <= z * sd
                   for a, b in itertools.combinations(range(shared), 2)}
        missed = np.ones(trials, dtype=bool)
        for a, b, c in itertools.combinations(range(shared), 3):
            missed &= ~(side_ok[a, b] & side_ok[a, c] & side_ok[b, c])
        assert low * 1e-3 <= missed.mean() <= high * 1e-3, (shared, missed.mean())
    # 3.59 σ for 3 or 4 landmarks, 2.36 σ from 5 on (module docstring of agent/method/patterns.py).
    assert [round(side_tolerance_sigmas(gate, k), 2) for k in (3, 4, 5, 10)] == [3.59, 3.59, 2.36, 2.36]


def test_classes_survive_the_database_and_identify_from_it(tmp_path):
    rng = np.random.default_rng(6)
    maps = database(rng, 12, 2)
    with EnvDatabase(tmp_path / "envs.db") as db:
        ids = db.store_many([m for _, m in maps])
        packed = db.packed()
    index = MapIndex(packed)
    assert index.repeated.all()
    current, _ = visit(rng, maps[4][1], 7, -1.0, np.array([0.5, 0.5]))
    estimate = identify(current, index)
    assert (estimate.state, estimate.env_id) == ("identified", ids[4])


def test_covariances_weigh_the_pairing():
    """A stored landmark's elongated covariance lets a pair along its long axis in, not across."""
    marks = Landmarks(np.array([0.0 + 0.0j]), *complex_covs(cov_triples(np.array([[[1.0, 0.0], [0.0, 1e-4]]]))),
                      np.array([0]))
    patterns = TriangleIndex(marks, np.array([0, 1]), np.array([0]), 3.0)
    tiny = complex_covs(cov_triples(np.array([[[1e-4, 0.0], [0.0, 1e-4]]])))
    along = Landmarks(np.array([2.0 + 0.0j]), *tiny, np.array([0]))
    across = Landmarks(np.array([0.0 + 0.2j]), *tiny, np.array([0]))
    one = (np.array([0]), np.array([1.0 + 0.0j]), np.array([0.0 + 0.0j]), 13.8)
    assert patterns._pair(along, *one)[0][0, 0] == 0
    assert patterns._pair(across, *one)[0][0, 0] == -1


def test_a_large_room_of_look_alike_landmarks_is_indexed_by_local_patterns_and_found():
    """Beyond ten landmarks a map indexes each landmark's triangles with its nearest neighbours
    only (the index grows with n, not n³), and a large partial view is still identified."""
    rng = np.random.default_rng(7)
    big = LandmarkMap(tuple(f"C0#{i + 1}" for i in range(120)), rng.uniform(-10, 10, (120, 2)),
                      np.broadcast_to(np.eye(2) * SIGMA_M**2, (120, 2, 2)), "hall", classes=("C0",) * 120)
    maps = [(0, big), *database(rng, 20, 1)[1:]]
    index = MapIndex.from_maps(maps)
    patterns = index.patterns(True, IdentifyParams().outlier_chi2)
    in_big = patterns.owner == 0
    assert patterns.local[0] and not patterns.local[1:].any()
    assert 120 <= in_big.sum() <= 120 * math.comb(9, 2) < math.comb(120, 3)
    # Every landmark's triangle with its two nearest neighbours is among them.
    xy = big.means_m[:, 0] + 1j * big.means_m[:, 1]
    nearest = np.argsort(np.abs(xy[:, None] - xy[None, :]), axis=1)[:, 1:3]
    wanted = {tuple(sorted((i, int(a), int(b)))) for i, (a, b) in enumerate(nearest)}
    assert wanted <= {tuple(sorted(t)) for t in patterns.rows[in_big].tolist()}
    # A view of 16 neighbouring landmarks (more than ten: the query uses local patterns too).
    near = np.argsort(np.linalg.norm(big.means_m - big.means_m[0], axis=1))[:16]
    part = LandmarkMap(tuple(big.ids[i] for i in near), big.means_m[near], big.covs_m2[near], "part",
                       classes=("C0",) * 16)
    current, _ = visit(rng, part, 16, 1.1, np.array([2.0, -1.0]))
    estimate = identify(current, index)
    assert (estimate.state, estimate.env_id) == ("identified", 0) and estimate.n_matched >= 14


@pytest.mark.parametrize("n_classes", [1, 2])
def test_verifying_only_the_maps_that_could_come_close_changes_no_answer(n_classes, monkeypatch):
    """The search verifies first the maps whose hits allow the most pairs, then those within
    _SLACK_PAIRS of the best: the answers are those of verifying every map with a hit."""
    import agent.method.patterns as patterns

    rng = np.random.default_rng(20 + n_classes)
    maps = database(rng, 60, n_classes)
    index = MapIndex.from_maps(maps[:40])
    queries = [visit(rng, maps[j][1], n_seen, rng.uniform(-math.pi, math.pi), rng.uniform(-2, 2, 2))[0]
               for j, n_seen in ((3, 7), (17, 5), (45, 7), (52, 9), (28, 4))]
    pruned = [identify(q, index) for q in queries]
    monkeypatch.setattr(patterns, "_SLACK_PAIRS", 100)
    everything = [identify(q, MapIndex.from_maps(maps[:40])) for q in queries]
    for a, b in zip(pruned, everything, strict=True):
        assert (a.state, a.env_id, a.reason, a.n_matched) == (b.state, b.env_id, b.reason, b.n_matched)
        assert a.confidence == pytest.approx(b.confidence, abs=1e-6) and a.p_new == pytest.approx(b.p_new, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3)), max_size=60), st.integers(0, 2**32 - 1))
def test_the_least_of_each_run_is_the_least_of_its_group_first_among_equals(entries, seed):
    """`_least_per_run` against a sort: per run of equal keys, the entry of least d² (ties: the
    first), as the lexicographic sort it replaced picked it."""
    from agent.method.patterns import _least_per_run

    keys = np.array(sorted(k for k, _ in entries), dtype=np.int64)
    d2 = np.random.default_rng(seed).choice([0.5, 1.0, 2.0], size=len(keys))  # ties are common
    expected = []
    for key in np.unique(keys).tolist():
        members = np.flatnonzero(keys == key)
        expected.append(int(members[np.argmin(d2[members])]))  # argmin: the first of equals
    assert _least_per_run(keys, d2).tolist() == expected


def test_the_pairing_is_the_same_far_from_the_origin():
    """The Euclidean pre-test is written in the expanded form |m|² + |s|² − 2 m·s, whose rounding
    grows with the coordinates: a database and a visit moved 10 km away pair as they do at home."""
    rng = np.random.default_rng(5)
    maps = database(rng, 30, 2)
    far = np.array([7_000.0, -7_000.0])
    moved = [(j, LandmarkMap(m.ids, m.means_m + far, m.covs_m2, m.name, classes=m.classes)) for j, m in maps]
    for j in (3, 11, 29):
        current, _ = visit(rng, maps[j][1], 8, rng.uniform(-math.pi, math.pi), rng.uniform(-2, 2, 2))
        current_far = LandmarkMap(current.ids, current.means_m + far, current.covs_m2, current.name,
                                  classes=current.classes)
        home = score_candidates(current, MapIndex.from_maps(maps), IdentifyParams()).candidates
        away = score_candidates(current_far, MapIndex.from_maps(moved), IdentifyParams()).candidates
        assert np.array_equal(home.rows, away.rows) and np.array_equal(home.slots, away.slots)


def test_a_stored_landmark_claimed_by_two_current_ones_pairs_with_the_nearer_only():
    """One current landmark per stored one: where two come within the gate of the same stored
    landmark, the nearer keeps it and the other stays unpaired (it is not passed to another)."""
    stored = LandmarkMap(("C#1", "C#2", "C#3"), np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]),
                         np.broadcast_to(np.eye(2) * SIGMA_M**2, (3, 2, 2)), "room", classes=("C",) * 3)
    index = MapIndex.from_maps([(0, stored)])
    gate_d2 = IdentifyParams().outlier_chi2  # the gate identification pairs with
    triangles = index.patterns(True, gate_d2)
    xy = np.array([0.05 + 0.0j, 0.02j, 3.01 + 0.0j, 9.0 + 9.0j])  # two near C#1, one at C#2, one far
    var, aniso = complex_covs(cov_triples(np.broadcast_to(np.eye(2) * SIGMA_M**2, (4, 2, 2))))
    current = Landmarks(xy, var, aniso, np.full(4, triangles.marks.classes[0]))
    slots, d2 = triangles._pair(current, np.array([0]), np.array([1.0 + 0.0j]), np.array([0.0j]),
                                gate_d2)
    assert slots[0].tolist() == [-1, 0, 1, -1]
    assert np.isfinite(d2[0]).tolist() == [False, True, True, False]
