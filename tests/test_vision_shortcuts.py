"""The detector's shortcuts give what the plain definitions give: the follower sweep that stops
early, the region filter written without max/min, regions read from an empty list, the codes a
landmark may read listed once."""

import itertools

import cv2
import numpy as np
import pytest

from agent.config_files import CONFIG_DIR
from agent.method.vision import DetectorParams, LandmarkDetector, Regions, _AxisBoxes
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


def test_regions_arrays_are_their_rows_columns_in_row_order():
    rows = [(2, 5, 6, 7, 8, 40), (1, 0, 3, 4, 5, 18), (2, 9, 9, 3, 3, 9)]
    regions = Regions.from_rows(rows)
    assert regions.rows == tuple(rows) and len(regions) == 3
    assert regions.cls.tolist() == [2, 1, 2] and regions.area.tolist() == [40, 18, 9]
    assert regions.box.tolist() == [[5, 6, 7, 8], [0, 3, 4, 5], [9, 9, 3, 3]]
    assert regions.cls.dtype == regions.box.dtype == regions.area.dtype == np.int64


@pytest.mark.parametrize("palette", [load_palette(robot="aibo"), load_palette(CONFIG_DIR / "landmarks_beacons.yaml")],
                         ids=["any-code", "listed-ids"])
def test_a_chain_is_a_landmark_exactly_when_its_code_has_distinct_colours_and_is_a_palette_id(palette):
    detector = LandmarkDetector(load_robot_profile("aibo"), palette)
    k = palette.layout.primitives
    inside, sizes = (10, 10, 20 * k, 20), [20.0] * k  # well inside a 176×144 frame, even sizes
    accepted = {"".join(code) for code in itertools.product(palette.letters, repeat=k)
                if detector._is_landmark(inside, sizes, "".join(code), (144, 176))}
    expected = {"".join(code) for code in itertools.product(palette.letters, repeat=k)
                if len(set(code)) == k and palette.is_valid_id("".join(code))}
    assert accepted == expected and accepted


@pytest.mark.parametrize("bins", [8, 16, 32])
def test_the_class_lookup_reads_the_cell_an_opencv_back_projection_reads(bins):
    """classify() reads each pixel's cell from a table addressed by its BGR565 word; the plain reading
    of a 3-D table of cells, OpenCV's back projection, must give every pixel the same class."""
    detector = LandmarkDetector(load_robot_profile("aibo"), load_palette(robot="aibo"), DetectorParams(lut_bins=bins))
    levels = (np.arange(bins) * (256 // bins)).astype(np.int64)  # each cell's first level
    b, g, r = np.meshgrid(levels, levels, levels, indexing="ij")
    cells = detector._table[(b >> 3) + ((g >> 2) << 5) + ((r >> 3) << 11)]  # (b, g, r) cell → class
    cells = np.ascontiguousarray(cells.astype(np.float32))
    assert len(np.unique(cells)) == len(detector.palette.classes) + 1
    # Every level where a cell starts and the one before it (where the previous cell ends), and random colours.
    edges = np.unique(np.clip(np.concatenate([np.arange(0, 256, 256 // bins) + d for d in (-1, 0)]), 0, 255))
    b, g, r = np.meshgrid(edges, edges, edges, indexing="ij")
    pixels = np.stack([b, g, r], axis=-1).reshape(-1, 3).astype(np.uint8)
    grid = np.concatenate([pixels, np.zeros((-len(pixels) % 4096, 3), np.uint8)]).reshape(-1, 4096, 3)
    noise = np.random.default_rng(bins).integers(0, 256, (100, 200, 3), dtype=np.uint8)
    for image in (grid, noise):
        reference = cv2.calcBackProject([image], [0, 1, 2], cv2.Mat(cells, wrap_channels=False),
                                        [0, 256, 0, 256, 0, 256], 1.0)
        assert np.array_equal(detector.classify(image), reference)


@pytest.mark.parametrize("bins", [24, 64])
def test_a_table_resolution_other_than_a_power_of_two_up_to_32_is_refused(bins):
    with pytest.raises(ValueError, match="power of two"):
        LandmarkDetector(load_robot_profile("aibo"), load_palette(robot="aibo"), DetectorParams(lut_bins=bins))


def test_a_long_image_is_classified_pixel_by_pixel_as_its_pieces_are():
    """No side limit of the lookup: a strip longer than 2**15 px reads each pixel as a small image does."""
    detector = LandmarkDetector(load_robot_profile("aibo"), load_palette(robot="aibo"))
    strip = np.random.default_rng(3).integers(0, 256, (1, 40_000, 3), dtype=np.uint8)
    pieces = [detector.classify(strip[:, i:i + 1000]) for i in range(0, 40_000, 1000)]
    labels = detector.classify(strip)
    assert labels.shape == (1, 40_000) and labels.any()
    assert np.array_equal(labels, np.concatenate(pieces, axis=1))
    assert detector.detect(np.zeros((1, 40_000, 3), np.uint8)) == []
