"""Matching with the landmarks' facing (W of eq. 1 with the facing term; its evidence; its storage)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.method.identify import IdentifyParams, MapIndex, estimate_as_dict, identify
from agent.method.matching import PairColumns, _Profile, batch_from_maps, match_maps
from agent.models.landmark_map import LandmarkMap
from agent.models.packed_maps import PackedMaps
from agent.runtime.envdb import EnvDatabase
from tests.map_generators import random_covs, rotation, transformed

SIGMA_M = 0.05
FACING_SD_RAD = np.radians(5.0)
IDS = tuple("ABCDEF")


def wall_room(name: str, reversed_spacing: bool) -> LandmarkMap:
    """Six landmarks along one wall (y ≈ 0) with spacings 1, 2, 3, 1, 2 m, facing out of the wall (+y).
    reversed_spacing: the twin, whose wall reads the same spacings from the other end (the room's
    positions turned by 180° about its middle), its landmarks facing out of its own wall (+y again):
    by positions alone it is the room seen after a half turn; only the facings tell them apart."""
    x = np.cumsum([0.0, 1.0, 2.0, 3.0, 1.0, 2.0])
    y = np.array([0.0, 0.04, -0.03, 0.02, -0.01, 0.03])  # near-collinear: the wall is not ruler-straight
    means = np.column_stack([x, y])
    if reversed_spacing:
        means = x.max() - means  # p → −p + c: a 180° turn, the same spacings in reverse order
    covs = np.repeat((SIGMA_M**2 * np.eye(2))[None], len(IDS), axis=0)
    facing = np.full(len(IDS), np.pi / 2)
    return LandmarkMap(IDS, means, covs, name, {}, (), facing, np.full(len(IDS), FACING_SD_RAD**2))


def without_facing(m: LandmarkMap) -> LandmarkMap:
    return LandmarkMap(m.ids, m.means_m, m.covs_m2, m.name)


def visit(room: LandmarkMap, rng: np.random.Generator, theta_rad: float = 0.7) -> LandmarkMap:
    """The room mapped again in another frame, every estimate drawn from its covariance."""
    moved = transformed(room, theta_rad, np.array([1.5, -2.0]), "visit")
    noise = rng.normal(size=moved.means_m.shape) * SIGMA_M
    facing = room.facing_rad + theta_rad + rng.normal(size=len(room)) * FACING_SD_RAD
    return LandmarkMap(moved.ids, moved.means_m + noise, moved.covs_m2, "visit", {}, (), facing,
                       room.facing_var_rad2)


def test_the_reversed_twin_is_matched_by_a_half_turn_without_facings_and_not_with_them():
    room, twin = wall_room("room", False), wall_room("twin", True)
    current = visit(room, np.random.default_rng(1))
    blind = match_maps(without_facing(current), without_facing(twin))
    assert blind is not None
    assert abs(abs(np.angle(np.exp(1j * (blind.theta_rad + 0.7)))) - np.pi) < 0.05  # a half turn more
    assert blind.score < 3.0
    seeing = match_maps(current, twin)
    own = match_maps(current, room)
    assert seeing is not None and own is not None
    # Each facing is π off at the half turn: (π / (√2 · 5°))² ≈ 650 per pair.
    assert seeing.score > 100.0
    assert own.score < 3.0 and abs(np.angle(np.exp(1j * (own.theta_rad + 0.7)))) < 0.05


@pytest.mark.parametrize("facings", [False, True])
def test_a_held_out_room_is_taken_for_its_reversed_twin_only_without_facings(facings):
    rng = np.random.default_rng(2)
    room, twin = wall_room("room", False), wall_room("twin", True)
    current = visit(room, rng)
    strip = (lambda m: m) if facings else without_facing
    index = MapIndex.from_maps([(1, strip(twin))])
    estimate = identify(strip(current), index, IdentifyParams())
    if facings:
        assert estimate.state == "unknown" and estimate.reason == "poor-fit"
    else:
        assert estimate.state == "identified" and estimate.env_name == "twin"
    # With both stored, the facings name the room; without them the two cannot be told apart.
    both = identify(strip(current), MapIndex.from_maps([(1, strip(twin)), (2, strip(room))]), IdentifyParams())
    if facings:
        assert both.state == "identified" and both.env_name == "room"
    else:
        assert both.state == "unknown" and both.reason == "ambiguous"


def test_a_facing_known_to_one_map_only_leaves_every_answer_exactly_as_without():
    """Maps without facings take the old path: the same numbers to the last bit, whichever side lacks them."""
    rng = np.random.default_rng(3)
    rooms = []
    for j in range(12):
        n = 5 + j % 4
        means = rng.uniform(0.0, 4.0, size=(n, 2))
        rooms.append(LandmarkMap(tuple(f"L{j % 5}{i}" for i in range(n)), means, random_covs(rng, n, 0.05),
                                 f"r{j}"))
    with_facing = [LandmarkMap(m.ids, m.means_m, m.covs_m2, m.name, {}, (), rng.uniform(-3, 3, len(m)), 0.01)
                   for m in rooms]
    current = rooms[4]
    R = rotation(0.3)
    current = LandmarkMap(current.ids, current.means_m @ R.T + 0.01 * rng.normal(size=current.means_m.shape),
                          R @ current.covs_m2 @ R.T, "cur")
    current_facing = LandmarkMap(current.ids, current.means_m, current.covs_m2, "cur", {}, (),
                                 rng.uniform(-3, 3, len(current)), 0.01)
    for method in ("mahalanobis", "closed-form"):
        params = IdentifyParams(method=method, exact_below=4)
        plain = estimate_as_dict(identify(current, MapIndex.from_maps(list(enumerate(rooms))), params))
        stored_only = estimate_as_dict(identify(current, MapIndex.from_maps(list(enumerate(with_facing))), params))
        current_only = estimate_as_dict(identify(current_facing, MapIndex.from_maps(list(enumerate(rooms))), params))
        assert plain == stored_only == current_only
        assert plain["state"] == "identified" and plain["env"] == "r4"


def test_newton_terms_of_the_facing_term_agree_with_finite_differences():
    rng = np.random.default_rng(4)
    n = 7
    a = LandmarkMap(tuple("abcdefg"), rng.uniform(-2, 2, (n, 2)), random_covs(rng, n, 0.1), "a", {}, (),
                    np.where(np.arange(n) % 3 == 0, np.nan, rng.uniform(-3, 3, n)),
                    np.where(np.arange(n) % 3 == 0, np.nan, rng.uniform(0.01, 0.1, n)))
    b = LandmarkMap(a.ids, rng.uniform(-2, 2, (n, 2)), random_covs(rng, n, 0.1), "b", {}, (),
                    rng.uniform(-3, 3, n), rng.uniform(0.01, 0.1, n))
    batch, _ = batch_from_maps(a, b)
    problems = _Profile.of_columns(PairColumns.of(batch))
    assert problems.facing_weight is not None and np.count_nonzero(problems.facing_weight) == 4
    h = 1e-5
    for theta in (-2.0, -0.4, 0.3, 1.9):
        e = np.angle(np.exp(1j * (theta + a.facing_rad - b.facing_rad)))
        assert np.all(np.isnan(e) | (np.abs(e) < np.pi - 0.01))  # away from the wrap, where W* is smooth
        _, _, grad, curv = problems.newton_terms(np.exp(1j * np.array([theta])))
        w = [problems.error(np.array([theta + d]))[0][0] for d in (-h, 0.0, h)]
        assert grad[0] == pytest.approx((w[2] - w[0]) / (2 * h), rel=1e-6, abs=1e-6)
        assert curv[0] == pytest.approx((w[2] - 2 * w[1] + w[0]) / h**2, rel=1e-4, abs=1e-3)


def test_the_facing_term_adds_to_w_as_e_squared_over_the_summed_variance():
    room = wall_room("room", False)
    turned = LandmarkMap(room.ids, room.means_m, room.covs_m2, "t", {}, (), room.facing_rad + 0.1,
                         room.facing_var_rad2)
    fit = match_maps(turned, room)
    positions_only = match_maps(without_facing(turned), without_facing(room))
    assert fit is not None and positions_only is not None
    assert positions_only.score == pytest.approx(0.0, abs=1e-12)
    # Every position exact: the optimum trades a turn of the positions against the facings' 0.1 rad,
    # so W is above 0 and below the facings' own error at θ = 0.
    assert 0.0 < fit.score < 0.1**2 / (2 * FACING_SD_RAD**2)
    assert -0.1 < fit.theta_rad < 0.0  # the current facings are 0.1 rad ahead: turned back a little


def test_the_database_and_the_packed_maps_carry_the_facings(tmp_path):
    room, plain = wall_room("room", False), without_facing(wall_room("other", True))
    with EnvDatabase(tmp_path / "env.db") as db:
        db.store(room)
        db.store(plain)
        packed = db.packed()
    assert packed.facings is not None
    assert np.array_equal(packed.facings[:6, 0], room.facing_rad)
    assert np.array_equal(packed.facings[:6, 1], room.facing_var_rad2)
    assert np.all(np.isnan(packed.facings[6:]))
    assert PackedMaps.from_maps([(1, room), (2, plain)]).landmark_map(0) == room
    assert PackedMaps.from_maps([(2, plain)]).facings is None
    index = MapIndex(packed)
    assert index.facing_rad is not None and np.isnan(index.facing_rad[-1])  # the sentinel knows none
