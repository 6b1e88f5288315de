"""The detector's shortcuts give what the plain definitions give: the follower sweep that stops
early, the region filter written without max/min, regions read from an empty list."""

import numpy as np
import pytest

from agent.method.vision import LandmarkDetector, Regions, _AxisBoxes
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile

DETECTOR = LandmarkDetector(load_robot_profile("aibo"), load_palette(robot="aibo"))


def exhaustive_followers(axes: _AxisBoxes) -> list[int]:
    """Each region's follower by the definition: of all regions ahead that pass the neighbour tests,
    the nearest (ties to the one first in reading order, then by index)."""
    p, layout = DETECTOR.params, DETECTOR.palette.layout
    c_al, c_ac, s_al, sizes = axes
    gap_expected = layout.gap_m / layout.height_m
    out = []
    for i in range(len(c_al)):
        best = None
        for j in range(len(c_al)):
            d = c_al[j] - c_al[i]
            mean_ac = 0.5 * (sizes[i] + sizes[j])
            gap = d - 0.5 * (s_al[i] + s_al[j]) - gap_expected * mean_ac
            if (d > 0 and -0.25 * mean_ac - 1.0 <= gap <= p.max_gap_frac * mean_ac + 1.0
                    and abs(c_ac[j] - c_ac[i]) <= p.max_misalign_frac * mean_ac
                    and abs(sizes[i] - sizes[j]) <= (p.max_size_ratio - 1.0) * min(sizes[i], sizes[j]) + p.size_tol_px
                    and (best is None or d < c_al[best] - c_al[i])):
                best = j
        out.append(-1 if best is None else best)
    return out


@pytest.mark.parametrize("seed", range(40))
def test_the_follower_sweep_finds_the_nearest_follower_of_the_definition(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 25))
    # Rows of touching boxes of similar size (landmark-like), plus boxes anywhere.
    size = rng.integers(4, 16, n)
    in_row = np.cumsum(size + rng.integers(-1, 3, n)) * (rng.random(n) < 0.8)
    x = in_row + rng.integers(0, 60, n) * (rng.random(n) < 0.3)
    y = 40 + rng.integers(-2, 3, n) + rng.integers(0, 40, n) * (rng.random(n) < 0.2)
    boxes = [[int(a), int(b), int(s), int(s + rng.integers(-1, 2))] for a, b, s in zip(x, y, size, strict=True)]
    axes = _AxisBoxes.of(boxes, stacked=False)
    follower, _ = DETECTOR._nearest_followers(axes)
    assert follower == exhaustive_followers(axes)


def test_the_aspect_limit_is_inclusive_both_ways_round():
    limit = DETECTOR.params.max_aspect  # 5
    rows = [(1, 1, 1, 20, 4, 80), (1, 1, 1, 21, 4, 84), (2, 1, 1, 4, 20, 80), (2, 1, 1, 4, 21, 84)]
    assert limit == 5.0
    kept = DETECTOR.filter_regions(rows)
    assert kept.box.tolist() == [[1, 1, 20, 4], [1, 1, 4, 20]] and kept.cls.tolist() == [1, 2]


def test_no_rows_give_empty_regions_of_the_documented_shapes():
    regions = Regions.from_rows([])
    assert len(regions) == 0 and regions.box.shape == (0, 4) and regions.area.shape == (0,)
    assert regions.box.dtype == np.int64
