"""Where the camera looked: the evidence of stored landmarks that should have been seen."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.method.views import CameraViews
from agent.models.landmark_map import LandmarkMap

HALF_FOV = math.radians(30.0)


def test_a_landmark_counts_in_view_only_within_range_and_the_field_of_view():
    views = CameraViews()
    views.look(0.0, 0.0, 0.0, HALF_FOV)  # looking along +x
    ahead, behind, aside, far = [1.0, 0.1], [-1.0, 0.0], [0.0, 1.0], [5.0, 0.0]
    assert views.in_view(np.array([ahead, behind, aside, far]), 2.0).tolist() == [True, False, False, False]


def test_a_head_scan_covers_what_a_fixed_camera_misses():
    views = CameraViews()
    for pan_deg in range(-90, 91, 10):
        views.look(0.0, 0.0, math.radians(pan_deg), HALF_FOV)
    assert views.in_view(np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0]]), 2.0).tolist() == [True, True, False]


def test_the_view_range_is_a_high_quantile_of_the_sightings_and_the_fallback_before_enough():
    views = CameraViews(min_sightings=10)
    for r in range(5):
        views.saw("a", float(r))
    assert views.view_range_m(1.5) == 1.5
    rng = np.random.default_rng(0)
    for r in rng.uniform(0.0, 3.0, 1000):
        views.saw("a", float(r))
    assert 2.6 <= views.view_range_m(1.5) <= 2.8  # the 0.9 quantile of U(0, 3) is 2.7
    views.saw("a", float("nan"))
    views.saw("a", -1.0)
    assert 2.6 <= views.view_range_m(1.5) <= 2.8


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=2, max_value=60), st.integers(min_value=0, max_value=2**31))
def test_bounded_memory_keeps_every_direction_it_covered_near_where_it_was(capacity, seed):
    """Halving the path merges a dropped point's directions into a kept neighbour: every look
    stays covered at a kept point within twice the (doubled) step of where it was made, when the
    robot moves less than a step between looks (a look per prediction)."""
    rng = np.random.default_rng(seed)
    views = CameraViews(step_m=0.1, bins=36, capacity=capacity)
    looks = [(float(x), float(d)) for x, d in zip(np.cumsum(rng.uniform(0.0, 0.05, 400)),
                                                   rng.uniform(-math.pi, math.pi, 400), strict=True)]
    for x, direction in looks:
        views.look(x, 0.0, direction, 0.0)
    assert len(views.points_m) <= capacity
    for x, direction in looks:
        near = np.abs(views.points_m[:, 0] - x) <= 2.0 * views.step_m + 1e-9
        b = math.floor(direction / (2 * math.pi / 36)) % 36
        assert views.covered[near, b].any()


def _room(ids, xy, name):
    xy = np.asarray(xy, dtype=float)
    return LandmarkMap(list(ids), xy, np.tile(np.eye(2) * 0.03**2, (len(ids), 1, 1)), name)


def test_a_large_room_that_the_camera_looked_into_is_penalised_for_its_missing_half():
    """A small room whose layout is the left half of a large one: both stored maps explain the
    visit; where the camera looked decides whether the large room's right half counts."""
    left = [[-2.0, 1.0], [-1.5, -1.0], [-0.8, 1.0], [-2.4, 0.0]]
    right = [[0.8, 1.0], [1.4, -1.0], [2.0, 0.5]]
    small = _room("abcd", left, "small")
    large = _room("abcdefg", left + right, "large")
    index = MapIndex.from_maps([(1, small), (2, large)])
    current = _room("abcd", left, "visit")
    toward_right, toward_left = CameraViews(), CameraViews()
    for y in (-0.5, 0.0, 0.5):
        toward_right.look(-0.5, y, 0.0, HALF_FOV)
        toward_left.look(-0.5, y, math.pi, HALF_FOV)
    for views in (toward_right, toward_left):
        for _ in range(20):
            views.saw("a", 2.5)
    params = IdentifyParams()
    looked_right = {r.env_name: r.log_lr for r in identify(current, index, params, toward_right).ranking}
    looked_left = {r.env_name: r.log_lr for r in identify(current, index, params, toward_left).ranking}
    # Nothing of the right half was in view: the two explain the visit alike.
    assert math.isclose(looked_left["large"], looked_left["small"], abs_tol=0.05)
    assert looked_right["large"] < looked_right["small"] - 3.0  # three landmarks it should have seen
    assert identify(current, index, params, toward_right).env_id == 1


def test_a_landmark_sighted_but_not_yet_mapped_is_not_missing():
    """Admission keeps a new landmark tentative for a few sightings: seen, so no evidence against
    the stored map that holds it."""
    stored = _room("abcd", [[1.0, 0.5], [1.2, -0.5], [2.0, 0.0], [1.3, 0.1]], "room")
    index = MapIndex.from_maps([(1, stored)])
    current = _room("abc", [[1.0, 0.5], [1.2, -0.5], [2.0, 0.0]], "visit")
    views = CameraViews()
    views.look(0.0, 0.0, 0.0, math.radians(60.0))
    params = IdentifyParams()
    before = identify(current, index, params, views).ranking[0].log_lr
    views.saw("d", 1.8)
    after = identify(current, index, params, views).ranking[0].log_lr
    assert after > before + 1.0
    assert math.isclose(after, identify(current, index, params, None).ranking[0].log_lr)


def test_a_snapshot_answers_like_the_original_and_does_not_follow_it():
    views = CameraViews()
    for k in range(30):
        views.look(0.1 * k, 0.0, math.radians(10 * k), HALF_FOV)
        views.saw("a", 1.0 + 0.05 * k)
    copy = views.snapshot()
    held = len(views.points_m)
    probe = np.random.default_rng(1).uniform(-3.0, 6.0, (200, 2))
    assert (copy.in_view(probe, 2.0) == views.in_view(probe, 2.0)).all()
    assert copy.view_range_m(1.5) == views.view_range_m(1.5) and copy.sighted == {"a"}
    views.look(-2.0, -2.0, math.pi, HALF_FOV)
    views.explored = True
    assert not copy.explored and len(copy.points_m) == held < len(views.points_m)
