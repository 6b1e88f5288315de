"""`envid calibrate`: the operating point fitted to a database's own maps, stored, and used."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.bench.identify_classes import alike_room
from agent.method.identify import MapIndex, identify
from agent.method.stochastic_map import MappingParams
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import load_robot_profile
from agent.offline import calibration
from agent.offline.calibration import TEMPERATURES, calibrate, same_places
from agent.runtime.envdb import EnvDatabase
from agent.runtime.map_yaml import save_map_yaml
from agent.runtime.operating_point import OperatingPoint, with_operating_point
from agent.runtime.settings import load_agent_config
from agent.types import MatchScore
from tests.schemas import check
from tests.test_cli_db import fails, ok

IDS = [f"L{i:02d}" for i in range(8)]


def site(rng: np.random.Generator) -> list[tuple[int, LandmarkMap]]:
    """Five rooms of the same eight beacons: 1–3 unlike, 4 a twin of 3 (two landmarks exchanged),
    5 a second map of room 1 (a learned map beside the survey)."""
    rooms = [rng.uniform(-2.5, 2.5, (8, 2)) for _ in range(3)]
    twin = rooms[2].copy()
    twin[[1, 5]] = twin[[5, 1]]
    maps = [LandmarkMap.isotropic(IDS, r, 0.05, f"room-{i + 1}") for i, r in enumerate(rooms)]
    maps += [LandmarkMap.isotropic(IDS, twin, 0.05, "room-4"),
             LandmarkMap.isotropic(IDS, rooms[0] + rng.normal(scale=0.01, size=(8, 2)), 0.05, "room-1-learned")]
    return list(enumerate(maps, start=1))


@pytest.fixture(scope="module")
def fitted():
    entries = site(np.random.default_rng(8))
    config = load_agent_config()
    point = calibrate(entries, load_robot_profile("sdr4x"), config.mapping, config.identify, visits=8,
                      target_fa=0.05, seed=1, revision=5)
    return entries, point


def test_maps_of_one_place_are_left_out_together(fitted):
    entries, _ = fitted
    places = same_places(entries, load_agent_config().identify)
    assert places[1] == places[5] == frozenset({1, 5})
    assert places[3] == frozenset({3}) and places[4] == frozenset({4})


def test_the_twins_of_the_site_get_the_twin_prior(fitted):
    _, point = fitted
    rho = {int(k): v for k, v in point.twin_priors.items()}
    assert min(rho[3], rho[4]) > 10 * max(rho[1], rho[2], rho[5])
    assert point.twin_difference == pytest.approx(2 / 8, abs=0.13)  # two of eight exchanged
    for twin in ("3", "4"):  # the twin visits of each are the other's: one kind of twin
        forms = point.twin_forms[twin]
        assert sum(w for _, w in forms) == pytest.approx(1.0)
        assert sum(d * w for d, w in forms) == pytest.approx(2 / 8, abs=0.13)
    assert point.false_accept <= point.target_fa and point.visits_new == point.visits_own == 40
    assert 0.5 <= point.accept_posterior <= 1.0 and 0.0 < point.temperature <= max(TEMPERATURES)
    assert point.revision == 5 and point.robot == "sdr4x"


def test_the_same_seed_gives_the_same_point():
    entries = site(np.random.default_rng(8))[:3]
    config = load_agent_config()
    args = (load_robot_profile("aibo"), config.mapping, config.identify, 4, 0.1, 3, 0)
    assert calibrate(entries, *args) == calibrate(entries, *args)
    with pytest.raises(ValueError, match="at least two"):
        calibrate(entries[:1], *args)


def test_stored_then_used_unless_the_config_sets_a_key(tmp_path, fitted):
    entries, point = fitted
    with EnvDatabase(tmp_path / "envs.db") as db:
        assert db.operating_point() is None
        for _, m in entries:
            db.store(m)
        db.store_operating_point(replace(point, revision=db.revision))
        assert db.operating_point() == replace(point, revision=db.revision)
        revision = db.revision
    stored = replace(point, revision=revision)
    fresh = with_operating_point(load_agent_config().identify, (), stored, revision)[1]
    assert not fresh.stale and fresh.kept == () and fresh.as_dict()["calibrated"]
    params, calibration = with_operating_point(load_agent_config().identify, ("accept_posterior",), stored,
                                               revision + 1)  # a map stored after the fit
    assert params.accept_posterior == load_agent_config().identify.accept_posterior  # the config's own
    assert params.temperature == point.temperature and dict(params.twin_priors)[3] == point.twin_priors["3"]
    assert calibration.kept == ("accept_posterior",) and calibration.stale
    assert "the config sets accept_posterior itself" in calibration.summary()
    with pytest.raises(ValueError, match="lacks"):
        OperatingPoint.from_dict({"twin_prior": 1.0})
    with pytest.raises(ValueError, match="ranges"):
        OperatingPoint.from_dict({**point.as_dict(), "accept_posterior": 0.2})


def test_the_command_stores_the_point_and_identify_reports_it(tmp_path):
    db = tmp_path / "envs.db"
    for _, m in site(np.random.default_rng(9))[:3]:
        save_map_yaml(m, tmp_path / f"{m.name}.yaml")
        ok("db", "import", tmp_path / f"{m.name}.yaml", "--db", db)
    report = json.loads(ok("calibrate", "--db", db, "--visits", "4", "--target-fa", "0.1", "--robot", "aibo",
                           "--json"))
    check("calibrate", report)
    assert report["stored"] and report["visits_new"] == 12 and report["false_accept"] <= 0.1
    again = json.loads(ok("calibrate", "--db", db, "--visits", "4", "--target-fa", "0.1", "--robot", "aibo",
                          "--json", "--jobs", "2", "--dry-run"))
    assert {k: v for k, v in again.items() if k != "stored"} == {k: v for k, v in report.items() if k != "stored"}
    answer = check("identify", json.loads(ok("identify", tmp_path / "room-2.yaml", "--db", db, "--json")))
    assert answer["calibration"]["calibrated"] and not answer["calibration"]["stale"]
    assert answer["state"] == "identified" and answer["env"] == "room-2"
    fails("calibrate", "--db", db, "--target-fa", "1.5", match="--target-fa must be between 0 and 1")
    fails("calibrate", "--db", tmp_path / "none.db", match="no such environment database")


def test_a_simulated_visit_tours_every_landmark_and_maps_it_where_it_stands():
    """The tour reaches a viewpoint in front of each stored landmark, so every one is mapped, and
    the map, aligned to the stored one, puts them where they are."""
    from agent.offline.calibration import VisitModel, simulate_visit

    stored = site(np.random.default_rng(8))[0][1]
    config = load_agent_config()
    built, views = simulate_visit(stored, load_robot_profile("sdr4x"), config.mapping, VisitModel(),
                                  np.random.default_rng(3))
    assert sorted(built.ids) == sorted(stored.ids)
    a = built.means_m[[built.ids.index(i) for i in stored.ids]]
    b = stored.means_m
    # Rigid alignment (Kabsch) of the built map onto the stored one.
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    rot = (u @ vt).T
    residual_m = np.hypot(*((a - ca) @ rot.T + cb - b).T)
    assert residual_m.max() < 0.3
    assert 0.5 < views.view_range_m(1.5) <= VisitModel().max_range_m + 0.1


def test_the_camera_of_a_robot_without_a_pan_head_covers_its_field_of_view_only():
    from agent.offline.calibration import _SweptCamera

    fixed = _SweptCamera.of(load_robot_profile("mrclam"))
    cam = load_robot_profile("mrclam").camera
    assert fixed.share == 1.0 and fixed.middle_rad == 0.0
    assert np.isclose(fixed.half_arc_rad, np.arctan2(cam.width_px / 2, cam.fx_px))
    panning = _SweptCamera.of(load_robot_profile("sdr4x"))
    assert panning.half_arc_rad > fixed.half_arc_rad and panning.share < 1.0


def test_a_simulated_visit_of_look_alike_landmarks_sees_classes_only_and_is_matched_by_them():
    """Calibration visits a map whose classes repeat as the robot would: by class, not by id, so
    its map is associated by the stochastic map and identified by the pattern index."""
    rng = np.random.default_rng(2)
    rooms = [(j, alike_room(rng, 8, 2, f"room-{j}", 0.05)) for j in range(6)]
    profile = load_robot_profile("sdr4x")
    visit_map, _ = calibration.simulate_visit(rooms[3][1], profile, MappingParams(), calibration.VisitModel(),
                                              np.random.default_rng(5))
    assert visit_map.classes != visit_map.ids and set(visit_map.classes) <= {"C0", "C1"}
    assert all("#" in lid for lid in visit_map.ids)
    estimate = identify(visit_map, MapIndex.from_maps(rooms))
    assert (estimate.state, estimate.env_id) == ("identified", 3)


def test_a_simulated_visit_sees_the_facings_the_stored_map_knows_and_none_it_does_not():
    """Calibration's visits measure what the robot would: a stored map with facings gives a visit
    map whose facings are the stored ones (in the map's frame), so twins that only the facings
    tell apart are not calibrated as one place; a map without facings gives a visit without any,
    built from the very same random draws as before."""
    from agent.offline.calibration import VisitModel, simulate_visit

    plain = site(np.random.default_rng(8))[0][1]
    facing = np.arctan2(-plain.means_m[:, 1], -plain.means_m[:, 0])  # every face turned to the middle
    faced = LandmarkMap(plain.ids, plain.means_m, plain.covs_m2, plain.name, {}, (), facing,
                        np.full(len(plain), np.radians(5.0) ** 2))
    profile, mapping = load_robot_profile("sdr4x"), load_agent_config().mapping
    seen, _ = simulate_visit(faced, profile, mapping, VisitModel(), np.random.default_rng(3))
    blind, _ = simulate_visit(plain, profile, mapping, VisitModel(), np.random.default_rng(3))
    order = [seen.ids.index(i) for i in plain.ids]
    assert np.isfinite(seen.facing_rad).all()
    # The visit's frame is the robot's start: its facings are the stored ones turned as its positions are.
    a, b = seen.means_m[order] - seen.means_m[order].mean(axis=0), plain.means_m - plain.means_m.mean(axis=0)
    turn_rad = np.arctan2(np.sum(a[:, 1] * b[:, 0] - a[:, 0] * b[:, 1]), np.sum(a * b))
    assert np.abs(np.angle(np.exp(1j * (seen.facing_rad[order] - facing - turn_rad)))).max() < np.radians(10.0)
    assert np.isnan(blind.facing_rad).all()
    again, _ = simulate_visit(plain, profile, mapping, VisitModel(), np.random.default_rng(3))
    assert np.array_equal(again.means_m, blind.means_m)


@given(st.lists(st.sampled_from([0.1, 0.125, 0.2, 0.25, 0.5, 0.6, 0.625, 0.7, 0.75, 0.9]), min_size=1, max_size=40))
def test_twin_forms_are_the_shares_seen_with_their_frequencies(shares):
    forms = calibration.twin_forms_of(shares)
    deltas, weights = zip(*forms, strict=True)
    assert 1 <= len(forms) <= calibration.MAX_TWIN_FORMS and list(deltas) == sorted(deltas)
    assert sum(weights) == pytest.approx(1.0) and min(shares) <= min(deltas) <= max(deltas) <= max(shares)
    assert sum(d * w for d, w in forms) == pytest.approx(np.mean(shares), abs=0.2)
    if len(set(shares)) <= calibration.MAX_TWIN_FORMS:  # each share its own form, weighed by its count
        assert dict(forms) == pytest.approx({s: shares.count(s) / len(shares) for s in set(shares)})


def _site_and_visits() -> tuple[MapIndex, LandmarkMap, LandmarkMap]:
    """A site of three rooms of eight beacons and 60 rooms of other beacons (as many maps as a
    site of that many rooms gives each its prior); the map of a visit of room 1 that saw all its
    landmarks, and of a visit of a near-copy of room 1 that is not stored: its first landmark
    moved 0.9 m."""
    rng = np.random.default_rng(8)
    entries = site(rng)[:3] + [(4 + k, LandmarkMap.isotropic([f"X{k}-{i}" for i in range(8)],
                                                            rng.uniform(-2.5, 2.5, (8, 2)), 0.05, f"other-{k}"))
                               for k in range(60)]
    room = entries[0][1]
    seen = room.means_m + np.random.default_rng(4).normal(scale=0.02, size=(8, 2))
    moved = seen.copy()
    moved[0] += (0.9, 0.0)
    return (MapIndex.from_maps(entries), LandmarkMap.isotropic(room.ids, seen, 0.05, "room-1 visit"),
            LandmarkMap.isotropic(room.ids, moved, 0.05, "near-copy visit"))


def _room_1(visit: LandmarkMap, index: MapIndex, forms) -> tuple[MatchScore, str]:
    """Room 1's score and the answer for `visit` where room 1's twins have `forms` (ρ 0.05, τ 2.8:
    what calibration gave a room with a near-copy in the random suite)."""
    params = replace(load_agent_config().identify, twin_priors=((1, 0.05),), temperature=2.8,
                     twin_forms=((1, forms),))
    estimate = identify(visit, index, params)
    return next(r for r in estimate.ranking if r.env_id == 1), estimate.state


NEAR, FAR = (0.125, 1.0), (0.625, 1.0)
MIXED = ((0.125, 0.4), (0.625, 0.6))


def test_a_twin_is_the_mixture_of_its_forms():
    index, _, visit = _site_and_visits()
    (near, _), (far, _), (both, _) = (_room_1(visit, index, forms) for forms in ((NEAR,), (FAR,), MIXED))
    assert near.log_lr == far.log_lr == both.log_lr  # the room itself is as before
    assert both.log_lr_twin == pytest.approx(np.logaddexp(np.log(0.4) + near.log_lr_twin,
                                                          np.log(0.6) + far.log_lr_twin), rel=1e-12)


def test_a_near_copy_is_not_taken_for_its_room_where_some_twin_visits_were_near_copies():
    """The random suite's confident wrong answer: a held-out near-copy of a room whose twin visits
    were partly near-copies (δ 1/8), partly rooms sharing a third of its layout (δ 5/8). Their
    median, 5/8, leaves the twin nothing and takes the near-copy for the room; the mixture does not."""
    index, _, visit = _site_and_visits()
    (far, far_state), (mixed, mixed_state) = _room_1(visit, index, (FAR,)), _room_1(visit, index, MIXED)
    assert far.outliers and far_state == "identified" and far.posterior > 0.99
    assert mixed_state != "identified" and mixed.posterior < 0.5


def test_a_twin_differs_somewhere_so_a_visit_that_saw_every_landmark_is_the_room():
    """A twin differs in at least one of the room's landmarks: a visit that saw all eight where
    room 1 has them leaves its near-copy twin (δ 1/8) nothing, where the per-landmark model alone
    kept (7/8)⁸ of it and the room at a posterior below 0.9 (the random suite's known near-copy
    rooms answered unknown)."""
    from agent.method import evidence

    index, visit, _ = _site_and_visits()
    score, state = _room_1(visit, index, (NEAR,))
    assert state == "identified" and score.posterior > 0.99
    # The correction itself: log P(some landmark differs | all agree) − log P(some landmark differs).
    eight = np.full((1, 8), -1.0)  # a log density where each fits well: N·A = e^(−1 + log A)
    none_differ = evidence.differs_somewhere(eight, np.ones((1, 8), bool), np.array([np.log(30.0)]), np.zeros(1),
                                             np.zeros(1), np.array([8]), np.array([0.125]), 0.1)
    q = 0.875 * 30 * np.exp(-1.0) / (0.875 * 30 * np.exp(-1.0) + 0.125)
    assert none_differ == pytest.approx(np.log1p(-q ** 8) - np.log1p(-0.875 ** 8), rel=1e-12)
    nowhere = evidence.differs_somewhere(np.array([[-np.inf, -1.0]]), np.ones((1, 2), bool), np.array([0.0]),
                                         np.zeros(1), np.zeros(1), np.array([2]), np.array([0.125]), 0.1)
    assert nowhere == pytest.approx(-np.log1p(-0.875 ** 2))  # one pair fits nowhere: it differs, surely


def test_a_landmark_the_room_lacks_is_a_difference_seen():
    """A near-copy of room 1 whose moved landmark shows only as one room 1 lacks (where landmarks
    look alike it pairs with no stored instance), its old place never in view: the twin is surely
    different, so the visit is not taken for room 1 (before: posterior 0.93)."""
    from agent.method import evidence

    index, visit, _ = _site_and_visits()
    moved = LandmarkMap.isotropic([*visit.ids[1:], "NEW"], np.vstack([visit.means_m[1:], [[3.5, 3.5]]]), 0.05,
                                  "near-copy visit")
    score, state = _room_1(moved, index, (NEAR,))
    assert state != "identified" and score.posterior < 0.5
    fits = np.full((1, 7), -1.0)
    seen = evidence.differs_somewhere(fits, np.ones((1, 7), bool), np.array([np.log(30.0)]), np.ones(1), np.zeros(1),
                                      np.array([8]), np.array([0.125]), 0.1)
    assert seen == pytest.approx(-np.log1p(-0.875 ** 8), rel=1e-12)  # the whole gain: it differs, surely
    unseen = evidence.differs_somewhere(fits, np.ones((1, 7), bool), np.array([np.log(30.0)]), np.zeros(1),
                                        np.zeros(1), np.array([8]), np.array([0.125]), 0.1)
    assert unseen < seen - 1.0


def test_an_operating_point_stored_before_twin_forms_reads_its_differences_as_one_form_each(fitted):
    _, point = fitted
    assert all(point.twin_differences[k] == calibration.median_form(tuple(map(tuple, forms)))
               for k, forms in point.twin_forms.items())
    old = {k: v for k, v in point.as_dict().items() if k != "twin_forms"} | {"twin_differences": {"3": 0.25, "4": 0.3}}
    assert OperatingPoint.from_dict(old).twin_forms == {"3": [[0.25, 1.0]], "4": [[0.3, 1.0]]}
    params = OperatingPoint.from_dict(old).apply(load_agent_config().identify)[0]
    assert params.twin_forms == ((3, ((0.25, 1.0),)), (4, ((0.3, 1.0),)))
    for bad in ([[0.2, 0.5]], [[1.2, 1.0]], [], [[0.2, 1.0, 3]], [[0.2, -0.5], [0.4, 1.5]], "0.2"):
        with pytest.raises(ValueError, match="twin forms"):
            OperatingPoint.from_dict({**point.as_dict(), "twin_forms": {"3": bad}})
    with pytest.raises(ValueError, match="twin_differences"):
        OperatingPoint.from_dict({**point.as_dict(), "twin_differences": {"3": 1.5}})
