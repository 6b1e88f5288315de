"""Deciding which stored map the current map is (paper §3, §5)."""

import itertools

import numpy as np
import pytest

from agent.config_files import CONFIG_DIR
from agent.errors import ConfigError
from agent.method.identify import IdentifyParams, MapIndex, estimate_as_dict, identify, score_candidates
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime.settings import load_identify_params
from tests.map_generators import transformed

WORLDS = CONFIG_DIR / "worlds"
SDR4X = [load_world(WORLDS / f"sdr4x_{c}.yaml") for c in "abcdefghij"]
AIBO = [load_world(WORLDS / f"aibo_place_{c}.yaml") for c in "abc"]


def index_of(worlds, sigma_m=0.05):
    return MapIndex.from_maps([(i + 1, w.as_map(sigma_m)) for i, w in enumerate(worlds)])


def seen(world, rng, noise_m=0.03, sigma_m=0.05, keep=None):
    """The world's layout as a robot would map it: noisy, in its own frame, maybe partial."""
    m = world.as_map(sigma_m)
    keep = range(len(m)) if keep is None else keep
    ids = [m.ids[i] for i in keep]
    means = m.means_m[list(keep)] + rng.normal(scale=noise_m, size=(len(ids), 2))
    local = LandmarkMap.isotropic(ids, means, sigma_m)
    return transformed(local, rng.uniform(-np.pi, np.pi), rng.uniform(-3, 3, 2))


@pytest.mark.parametrize("method", ["closed-form", "mahalanobis"])
def test_every_sdr4x_map_is_identified_with_a_clear_gap(method):
    rng = np.random.default_rng(11)
    index = index_of(SDR4X)
    params = IdentifyParams(method=method)
    for j, world in enumerate(SDR4X):
        est = identify(seen(world, rng), index, params)
        assert est.state == "identified", (world.name, est)
        assert est.env_id == j + 1 and est.env_name == world.name
        assert est.second_score >= 3 * est.score
        assert 0.9 < est.confidence <= 1.0
        assert est.n_matched == 6 and est.n_landmarks == 6


def test_aibo_places_undefined_then_ambiguous_then_right():
    """Paper Fig. 4: undefined below two landmarks, unsure with two, right from the third on."""
    rng = np.random.default_rng(5)
    index = index_of(AIBO)
    params = IdentifyParams()
    for j, world in enumerate(AIBO):
        one = identify(seen(world, rng, keep=[0]), index, params)
        assert one.state == "undefined" and one.confidence == 0.0 and one.ranking == ()
        two = identify(seen(world, rng, keep=[0, 1]), index, params)
        assert two.state == "undefined" and two.reason == "too-few-landmarks"
        assert len(two.ranking) == 3  # scores are reported for the plot, no decision yet
        for keep in ([0, 1, 2], [0, 1, 2, 3]):
            est = identify(seen(world, rng, keep=keep), index, params)
            assert est.state == "identified" and est.env_id == j + 1, (world.name, keep, est)


def test_unknown_world_is_rejected_and_ambiguity_is_unknown():
    rng = np.random.default_rng(2)
    index = index_of(SDR4X[1:])  # map a held out: b differs from it by two exchanged landmarks
    est = identify(seen(SDR4X[0], rng), index, IdentifyParams())
    # The nearest stored room fits but for a landmark: that room changed, or a twin of it.
    assert est.state == "unknown" and est.reason == "changed" and est.env_id is None
    assert est.ranking[0].env_name != "sdr4x-a" and len(est.ranking[0].outliers) >= 1
    assert est.confidence == est.p_new and 0.0 < est.p_new < 0.5
    # Two identical stored layouts: the best is not clearly better than the second.
    twins = MapIndex.from_maps([(1, SDR4X[0].as_map(0.05, "one")), (2, SDR4X[0].as_map(0.05, "two"))])
    est = identify(seen(SDR4X[0], rng), twins, IdentifyParams())
    assert est.state == "unknown" and est.reason == "ambiguous"
    assert est.confidence < 0.5


def test_empty_database_and_no_shared_ids_are_undefined():
    m = LandmarkMap.isotropic(["A", "B", "C"], [[0, 0], [1, 0], [0, 1]], 0.05)
    est = identify(m, MapIndex.from_maps([]), IdentifyParams())
    assert (est.state, est.reason, est.score) == ("undefined", "empty-database", float("inf"))
    other = MapIndex.from_maps([(1, LandmarkMap.isotropic(["X", "Y", "Z"], [[0, 0], [1, 0], [0, 1]], 0.05))])
    est = identify(m, other, IdentifyParams())
    assert est.state == "undefined" and est.ranking == ()


def test_confidence_decreases_monotonically_with_the_error():
    ids = ["A", "B", "C", "D"]
    pos = np.array([[0, 0], [2, 0], [2, 2], [0, 3]], float)
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, pos, 0.05)),
                                (2, LandmarkMap.isotropic(ids, pos[[1, 0, 2, 3]], 0.05))])
    confidences, scores = [], []
    for shift in np.linspace(0.0, 0.12, 13):
        moved = pos.copy()
        moved[3, 0] += shift
        est = identify(LandmarkMap.isotropic(ids, moved, 0.05), index, IdentifyParams())
        assert est.ranking[0].env_id == 1
        confidences.append(est.confidence if est.state == "identified" else None)
        scores.append(est.score)
    assert all(b > a for a, b in itertools.pairwise(scores))
    shown = [c for c in confidences if c is not None]
    assert len(shown) >= 5
    assert all(b < a for a, b in itertools.pairwise(shown))
    assert all(0.0 <= c <= 1.0 for c in shown)


def test_large_database_screen_agrees_with_exhaustive_refinement():
    rng = np.random.default_rng(8)
    ids = [f"L{i}" for i in range(8)]
    covs = np.broadcast_to(np.diag([0.01, 0.04]), (8, 2, 2))
    maps = [(j, LandmarkMap(ids, rng.uniform(-3, 3, (8, 2)), covs)) for j in range(300)]
    index = MapIndex.from_maps(maps)
    current = transformed(maps[123][1], 0.7, np.array([1.0, -2.0]))
    current = LandmarkMap(ids, current.means_m + rng.normal(scale=0.05, size=(8, 2)), current.covs_m2)
    # The bound is of the plain W; outlier trimming (on by default) only rescores refined maps.
    screened = score_candidates(current, index, IdentifyParams(exact_below=0, outlier_chi2=0))
    full = score_candidates(current, index, IdentifyParams(exact_below=10_000, outlier_chi2=0))
    assert full.exact.all() and screened.exact.sum() < 20
    best_two = np.argsort(full.W)[:2]
    np.testing.assert_allclose(screened.W[best_two], full.W[best_two], rtol=1e-9)
    assert np.all(screened.W <= full.W + 1e-9)  # unrefined ones report a lower bound
    est = identify(current, index, IdentifyParams(exact_below=0))
    assert est.state == "identified" and est.env_id == 123
    assert len(est.ranking) == 16


def test_params_from_config_and_overrides(tmp_path):
    default = load_identify_params()
    assert default == IdentifyParams()
    assert load_identify_params(method="closed-form", max_score=None).method == "closed-form"
    bad = tmp_path / "agent.yaml"
    bad.write_text("identify:\n  min_ratio: 0.5\n")
    with pytest.raises(ConfigError, match=r"agent.yaml: identify.min_ratio: expected a number >= 1"):
        load_identify_params(bad)
    bad.write_text("identify:\n  methd: closed-form\n")
    with pytest.raises(ConfigError, match=r"identify\.methd: unknown key"):
        load_identify_params(bad)
    bad.write_text("identify: [1, 2\n")
    with pytest.raises(ConfigError, match="malformed YAML at line"):
        load_identify_params(bad)


def test_a_stored_map_with_a_wrong_landmark_is_still_found_and_the_landmark_named():
    """A surveyed layout with two landmarks swapped (as in one of the real datasets)."""
    rng = np.random.default_rng(12)
    ids = [f"L{i:02d}" for i in range(15)]
    truth = rng.uniform(-4, 4, (15, 2))
    wrong = truth.copy()
    wrong[[3, 9]] = wrong[[9, 3]]
    other = rng.uniform(-4, 4, (15, 2))
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, wrong, 0.05, "survey")),
                                (2, LandmarkMap.isotropic(ids, other, 0.05, "elsewhere"))])
    seen = transformed(LandmarkMap.isotropic(ids, truth + rng.normal(scale=0.03, size=(15, 2)), 0.05), 1.0,
                       np.array([2.0, 1.0]))
    # In a database whose rooms are not alike (calibrated: few twins) the changed room is found.
    est = identify(seen, index, IdentifyParams(twin_prior=0.01))
    assert est.state == "identified" and est.env_name == "survey"
    assert set(est.ranking[0].outliers) == {"L03", "L09"}
    # At the uncalibrated prior (one new place in ten is a twin of a stored room) it is only named.
    est = identify(seen, index, IdentifyParams())
    assert est.state == "unknown" and est.reason == "changed" and est.ranking[0].env_name == "survey"
    assert set(est.ranking[0].outliers) == {"L03", "L09"}
    # Without trimming the swapped pairs drag the alignment and W, but not the robust evidence.
    plain = identify(seen, index, IdentifyParams(outlier_chi2=0, twin_prior=0.01))
    assert plain.score > 6.0 and plain.state == "identified" and plain.env_name == "survey"


def test_a_moved_landmark_still_tells_near_duplicates_apart():
    """Trimming must not make a map that differs by one moved landmark fit as well as the right one."""
    rng = np.random.default_rng(13)
    ids = [f"L{i}" for i in range(6)]
    a = rng.uniform(-2, 2, (6, 2))
    b = a.copy()
    b[2] += [0.8, 0.0]
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, a, 0.05, "a")),
                                (2, LandmarkMap.isotropic(ids, b, 0.05, "b"))])
    for truth, name in ((a, "a"), (b, "b")):
        seen = LandmarkMap.isotropic(ids, truth + rng.normal(scale=0.02, size=(6, 2)), 0.05)
        est = identify(seen, index, IdentifyParams())
        assert est.state == "identified" and est.env_name == name


def test_a_room_that_differs_by_a_moved_landmark_is_not_taken_for_it():
    """Held out: only the near-duplicate is stored. It fits but for the moved landmark: the
    answer is unknown (that room changed, or a twin of it), and the landmark is named."""
    rng = np.random.default_rng(14)
    ids = [f"L{i}" for i in range(8)]
    room = rng.uniform(-2.5, 2.5, (8, 2))
    near = room.copy()
    near[5] += [0.0, 0.7]
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, near, 0.05, "near-duplicate"))])
    seen = LandmarkMap.isotropic(ids, room + rng.normal(scale=0.02, size=(8, 2)), 0.05)
    est = identify(seen, index, IdentifyParams())
    assert est.state == "unknown" and est.reason == "changed" and est.ranking[0].outliers == ("L5",)


def test_a_changed_room_is_identified_and_the_moved_landmark_named():
    """One landmark of a 16-landmark room moved by 1 m since it was stored: the room is still
    identified, and the estimate says that it changed and where. (The default trimming leaves
    pairs out only of maps that keep `outlier_min_inliers` = 12 agreeing pairs, so a changed
    12-landmark room stays `unknown` with nothing named.)"""
    rng = np.random.default_rng(15)
    ids = [f"L{i:02d}" for i in range(16)]
    stored = rng.uniform(-4, 4, (16, 2))
    now = stored.copy()
    now[7] += [0.6, -0.8]  # 1 m
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, stored, 0.05, "lab")),
                                (2, LandmarkMap.isotropic(ids, rng.uniform(-4, 4, (16, 2)), 0.05, "hall"))])
    seen = transformed(LandmarkMap.isotropic(ids, now + rng.normal(scale=0.02, size=(16, 2)), 0.05), 0.5,
                       np.array([1.0, -2.0]))
    est = identify(seen, index, IdentifyParams())
    assert est.state == "identified" and est.env_name == "lab"
    assert est.changed and est.changed_landmarks == ("L07",)
    data = estimate_as_dict(est)
    assert (data["changed"], data["n_changed"], data["changed_landmarks"]) == (True, 1, ["L07"])

    unchanged = identify(transformed(LandmarkMap.isotropic(ids, stored, 0.05), 0.5, np.array([1.0, -2.0])),
                         index, IdentifyParams())
    assert unchanged.state == "identified" and not unchanged.changed
    assert estimate_as_dict(unchanged)["n_changed"] == 0


def test_only_an_identified_answer_is_named_changed():
    """A poor fit or an ambiguous answer names no environment, so none of its landmarks changed."""
    rng = np.random.default_rng(16)
    ids = [f"L{i:02d}" for i in range(16)]
    room = rng.uniform(-4, 4, (16, 2))
    twin = room.copy()
    twin[3] += [1.0, 0.0]  # the same room with L03 moved: as good as the original once trimmed
    index = MapIndex.from_maps([(1, LandmarkMap.isotropic(ids, room, 0.05, "a")),
                                (2, LandmarkMap.isotropic(ids, twin, 0.05, "b"))])
    between = room.copy()
    between[3] += [0.5, 0.0]
    est = identify(LandmarkMap.isotropic(ids, between, 0.05), index, IdentifyParams())
    assert est.state == "unknown" and est.ranking[0].outliers and not est.changed


def test_a_map_screened_out_for_its_w_is_judged_when_its_evidence_could_win():
    """W averages the pairs: maps that share three landmarks fit them with W ≈ 0, the room itself
    explains all twelve with W ≈ 1. With more candidates than exact_below, the W screen alone
    would never refine the room; the bound on the evidence does, and the room is identified."""
    rng = np.random.default_rng(4)
    ids = [f"L{i:02d}" for i in range(12)]
    room_xy = rng.uniform(-3.0, 3.0, (12, 2))
    sigma = 0.05
    current = LandmarkMap.isotropic(ids, room_xy + rng.normal(0.0, sigma, room_xy.shape), sigma, "visit")
    entries = [(1, LandmarkMap.isotropic(ids, room_xy, sigma, "room"))]
    for k in range(12):
        part = [ids[(k + j) % 12] for j in range(3)]
        xy = np.array([current.means_m[current.ids.index(i)] for i in part])
        others = rng.uniform(-3.0, 3.0, (5, 2)) + 10.0
        entries.append((k + 2, LandmarkMap.isotropic(part + [f"X{k}{j}" for j in range(5)],
                                                     np.vstack([xy, others]), sigma, f"corner-{k}")))
    params = IdentifyParams(exact_below=2)
    estimate = identify(current, MapIndex.from_maps(entries), params)
    room = next(r for r in estimate.ranking if r.env_name == "room")
    assert room.exact and np.isfinite(room.log_lr)
    assert estimate.env_name == "room" and estimate.state == "identified"
