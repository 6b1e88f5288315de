"""The detector on hand-made scenes: ids, geometry in the robot frame, and every rejection rule."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from agent.method.vision import DetectorParams, LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from drivers.emulator.camera import EmulatedCamera, RenderEffects

PROFILE = load_robot_profile("sdr4x")
PALETTE = load_palette(robot="sdr4x")
WALL = (196, 200, 204)


def world_of(*landmarks: WorldLandmark) -> World:
    return World("t", "sdr4x", (-5.0, -5.0, 5.0, 5.0), (0.0, 0.0, 0.0), tuple(landmarks))


def facing_robot(lid: str, range_m: float, bearing_deg: float, height_m: float = 0.3,
                 slant_deg: float = 0.0) -> WorldLandmark:
    b = math.radians(bearing_deg)
    facing = b + math.pi + math.radians(slant_deg)
    return WorldLandmark(lid, range_m * math.cos(b), range_m * math.sin(b), facing, height_m)


def see(world: World, pan_deg: float = 0.0, tilt_deg: float = 5.0, palette=PALETTE, effects=None, stamp_us=0):
    pan, tilt = math.radians(pan_deg), math.radians(tilt_deg)
    img = EmulatedCamera(world, PROFILE, palette, effects).render((0.0, 0.0, 0.0), pan, tilt)
    return LandmarkDetector(PROFILE, palette).detect(img, pan, tilt, stamp_us)


def test_one_landmark_id_range_bearing_stamp_and_box():
    (o,) = see(world_of(facing_robot("RGB", 1.5, 10.0)), pan_deg=10.0, stamp_us=123)
    assert o.landmark_id == "RGB" and o.stamp_us == 123
    assert o.range_m == pytest.approx(1.5, rel=0.02)
    assert o.bearing_rad == pytest.approx(math.radians(10.0), abs=math.radians(0.3))
    _, _, w, h = o.box_px
    assert w == pytest.approx(3 * h, rel=0.15)
    assert o.cov_rb.shape == (2, 2) and np.all(np.linalg.eigvalsh(o.cov_rb) > 0)


@pytest.mark.parametrize("pan_deg, tilt_deg", [(0.0, 0.0), (10.0, 8.0), (25.0, 12.0), (40.0, -5.0)])
def test_observation_does_not_depend_on_where_the_head_points(pan_deg, tilt_deg):
    """The pan/tilt chain is undone: the landmark stays put in the robot frame."""
    (o,) = see(world_of(facing_robot("GBY", 2.0, 20.0)), pan_deg=pan_deg, tilt_deg=tilt_deg)
    assert o.range_m == pytest.approx(2.0, rel=0.03)
    assert o.bearing_rad == pytest.approx(math.radians(20.0), abs=math.radians(0.4))


def test_uncertainty_grows_with_distance():
    near = see(world_of(facing_robot("RGB", 0.8, 0.0)), tilt_deg=10.0)[0]
    far = see(world_of(facing_robot("RGB", 3.5, 0.0)), tilt_deg=3.0)[0]
    assert far.cov_rb[0, 0] > 4 * near.cov_rb[0, 0]
    assert far.cov_rb[0, 0] < (0.1 * 3.5) ** 2  # still useful


def test_ground_plane_and_size_agree_and_a_wrong_mount_height_is_gated_out():
    world = world_of(facing_robot("RGB", 2.5, 0.0, height_m=0.3))
    fused = see(world, tilt_deg=4.0)[0]
    size_only = see(world, tilt_deg=4.0, palette=replace(PALETTE, layout=replace(PALETTE.layout,
                                                                                   mount_height_m=None)))[0]
    wrong = see(world, tilt_deg=4.0, palette=replace(PALETTE, layout=replace(PALETTE.layout,
                                                                              mount_height_m=0.05)))[0]
    for o in (fused, size_only, wrong):
        assert o.range_m == pytest.approx(2.5, rel=0.03)
    assert fused.cov_rb[0, 0] < size_only.cov_rb[0, 0]
    assert wrong.cov_rb[0, 0] == pytest.approx(size_only.cov_rb[0, 0])


def test_slanted_landmark_is_still_read_left_to_right():
    (o,) = see(world_of(facing_robot("MCY", 1.2, 0.0, slant_deg=50.0)), tilt_deg=10.0)
    assert o.landmark_id == "MCY"
    assert o.range_m == pytest.approx(1.2, rel=0.04)


def test_several_landmarks_in_one_frame():
    obs = see(world_of(facing_robot("RGB", 2.0, 15.0), facing_robot("YMC", 2.5, -5.0),
                       facing_robot("BRG", 3.0, -20.0)), tilt_deg=4.0)
    assert sorted(o.landmark_id for o in obs) == ["BRG", "RGB", "YMC"]


def test_landmark_cut_by_the_border_is_rejected():
    world = world_of(facing_robot("RGB", 1.5, 0.0))
    hfov_half = math.degrees(math.atan(PROFILE.camera.width_px / 2 / PROFILE.camera.fx_px))
    assert see(world, pan_deg=hfov_half - 1.0, tilt_deg=8.0) == []   # half of it off the left edge
    assert see(world, pan_deg=-hfov_half + 3.0, tilt_deg=8.0) == []  # cut on the right
    assert len(see(world, pan_deg=hfov_half - 10.0, tilt_deg=8.0)) == 1


def test_repeated_colours_and_unknown_codes_are_rejected():
    assert see(world_of(facing_robot("RGR", 1.5, 0.0)), tilt_deg=8.0) == []
    listed = replace(PALETTE, known_ids=("RGB", "GBY"))
    assert see(world_of(facing_robot("MCY", 1.5, 0.0)), tilt_deg=8.0, palette=listed) == []
    assert [o.landmark_id for o in see(world_of(facing_robot("GBY", 1.5, 0.0)), tilt_deg=8.0,
                                       palette=listed)] == ["GBY"]


def painted(sizes_px, letters="RGB", gap_px=0, shape=(240, 320)) -> np.ndarray:
    """Primitives painted straight into an image: (width, height) each, side by side, centred."""
    img = np.empty((*shape, 3), np.uint8)
    img[:] = WALL
    x = (shape[1] - sum(w for w, _ in sizes_px) - gap_px * (len(sizes_px) - 1)) // 2
    for (w, h), letter in zip(sizes_px, letters, strict=True):
        y = shape[0] // 2 - h // 2
        cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), PALETTE.colour(letter).bgr, -1)
        x += w + gap_px
    return img


def test_mixed_primitive_sizes_are_rejected():
    det = LandmarkDetector(PROFILE, PALETTE)
    assert [o.landmark_id for o in det.detect(painted([(20, 20)] * 3))] == ["RGB"]
    assert det.detect(painted([(20, 20), (30, 30), (20, 20)])) == []   # big middle
    assert det.detect(painted([(20, 20), (20, 20), (32, 32)])) == []   # big end
    assert det.detect(painted([(20, 20), (20, 12), (20, 20)])) == []   # short middle


def test_far_apart_or_misaligned_primitives_are_not_a_landmark():
    det = LandmarkDetector(PROFILE, PALETTE)
    assert det.detect(painted([(20, 20)] * 3, gap_px=14)) == []
    img = painted([(20, 20)] * 2, letters="RG")
    cv2.rectangle(img, (200, 70), (219, 89), PALETTE.colour("B").bgr, -1)  # third one raised and apart
    assert det.detect(img) == []


def test_four_in_a_row_is_ambiguous():
    det = LandmarkDetector(PROFILE, PALETTE)
    assert det.detect(painted([(20, 20)] * 4, letters="RGBY")) == []


def test_stacked_layout_reads_top_to_bottom():
    stacked = replace(PALETTE, layout=replace(PALETTE.layout, arrangement="stacked"))
    obs = see(world_of(facing_robot("CRY", 1.5, 0.0)), tilt_deg=5.0, palette=stacked)
    assert [o.landmark_id for o in obs] == ["CRY"]
    assert obs[0].range_m == pytest.approx(1.5, rel=0.03)
    img = EmulatedCamera(world_of(facing_robot("CRY", 1.5, 0.0)), PROFILE, stacked).render(
        (0.0, 0.0, 0.0), 0.0, math.radians(5.0))
    assert LandmarkDetector(PROFILE, PALETTE).detect(img, 0.0, math.radians(5.0)) == []  # not side by side


def test_noise_blur_and_gain_do_not_change_the_answer():
    world = world_of(facing_robot("BYR", 2.0, -10.0))
    for gain in (0.6, 1.4):
        fx = RenderEffects(noise_sigma=6.0, blur_sigma_px=1.0, gain=gain)
        (o,) = see(world, pan_deg=-5.0, tilt_deg=6.0, effects=fx)
        assert o.landmark_id == "BYR" and o.range_m == pytest.approx(2.0, rel=0.05)


def test_frames_of_another_size_use_scaled_intrinsics():
    world = world_of(facing_robot("RGB", 1.5, 5.0))
    img = EmulatedCamera(world, PROFILE, PALETTE).render((0.0, 0.0, 0.0), 0.0, math.radians(8.0))
    big = cv2.resize(img, (640, 480), interpolation=cv2.INTER_LINEAR)
    (o,) = LandmarkDetector(PROFILE, PALETTE).detect(big, 0.0, math.radians(8.0))
    assert o.range_m == pytest.approx(1.5, rel=0.04)
    assert o.bearing_rad == pytest.approx(math.radians(5.0), abs=math.radians(0.4))


def test_designed_gaps_between_primitives_are_expected():
    gapped = replace(PALETTE, layout=replace(PALETTE.layout, gap_m=0.03))
    world = world_of(facing_robot("YGB", 1.2, 0.0))
    img = EmulatedCamera(world, PROFILE, gapped).render((0.0, 0.0, 0.0), 0.0, math.radians(10.0))
    (o,) = LandmarkDetector(PROFILE, gapped).detect(img, 0.0, math.radians(10.0))
    assert o.landmark_id == "YGB" and o.range_m == pytest.approx(1.2, rel=0.04)
    assert LandmarkDetector(PROFILE, PALETTE).detect(img, 0.0, math.radians(10.0)) == []


def two_landmark_frame() -> tuple[np.ndarray, LandmarkDetector, np.ndarray]:
    """A rendered frame of two landmarks, a detector, and the frame's class labels."""
    world = world_of(facing_robot("RGB", 1.5, 10.0), facing_robot("CYM", 1.8, -8.0))
    image = EmulatedCamera(world, PROFILE, PALETTE, RenderEffects(noise_sigma=2.0, blur_sigma_px=0.6)).render(
        (0.0, 0.0, 0.0), 0.0, math.radians(5.0))
    detector = LandmarkDetector(PROFILE, PALETTE)
    return image, detector, detector.classify(image)


def test_the_colour_passes_cover_only_the_box_of_classified_pixels_and_find_the_whole_frames_regions(monkeypatch):
    """Each colour's mask and contour scan ran over the whole frame, mostly background; then over
    the whole box of classified pixels for every colour, where each colour covers only a band."""
    image, detector, label = two_landmark_frame()
    ys, xs = np.nonzero(label)
    wide = image.copy()  # one classified pixel in two corners: the box of classified pixels is the frame
    wide[0, 0] = wide[-1, -1] = image[ys[0], xs[0]]
    scanned = []
    find_contours = cv2.findContours
    monkeypatch.setattr(cv2, "findContours",
                        lambda mask, *args: scanned.append(mask.shape) or find_contours(mask, *args))
    regions, _ = detector.segment(image)
    in_window = set(scanned)
    scanned.clear()
    reference, _ = detector.segment(wide)
    # A scan covers the box's columns and, per colour present, the rows from its first to its last
    # pixel and one blank row.
    bands = sum(int(np.ptp(np.nonzero(label == c)[0])) + 2 for c in np.unique(label[label > 0]))
    assert in_window == {(bands, xs.max() - xs.min() + 1)}
    assert scanned and all(w == image.shape[1] for _, w in scanned)
    assert len(regions) >= 6
    for a, b in ((regions.cls, reference.cls), (regions.box, reference.box), (regions.area, reference.area)):
        assert np.array_equal(a, b)


def test_each_colour_is_compared_over_its_own_band_of_rows_only(monkeypatch):
    """The colours' masks were every colour compared over the whole box of classified pixels, then
    cut to their bands; a comparison now covers one colour's band, its rows from first pixel to last."""
    image, detector, label = two_landmark_frame()
    _, xs = np.nonzero(label)
    compared = []
    equal = np.equal
    monkeypatch.setattr(np, "equal", lambda a, b, out: compared.append(out.size) or equal(a, b, out=out))
    regions, _ = detector.segment(image)
    band_rows = sum(int(np.ptp(np.nonzero(label == c)[0])) + 1 for c in np.unique(label[label > 0]))
    assert sum(compared) == band_rows * (xs.max() - xs.min() + 1)
    assert len(regions) >= 6


@pytest.mark.parametrize("copies", [2, 3, 4])  # 12, 18 and 24 colours: more than a byte's, then 16 bits' worth
def test_the_regions_of_palettes_with_more_colours_than_a_byte_has_bits(monkeypatch, copies):
    """Each colour's rows come from one bit per colour: with more colours than 8 (or 16) the bits are
    wider, and every colour's regions are those of its own mask over the whole frame."""
    palette = replace(PALETTE, classes=PALETTE.classes * copies)
    detector = LandmarkDetector(PROFILE, palette)
    n = len(palette.classes)
    rng = np.random.default_rng(copies)
    label = np.zeros((120, 160), np.uint8)
    for cls in range(1, n + 1):  # two blobs of every colour, the last colours' on top
        for _ in range(2):
            x, y = int(rng.integers(0, 150)), int(rng.integers(0, 110))
            label[y:y + int(rng.integers(3, 10)), x:x + int(rng.integers(3, 10))] = cls
    monkeypatch.setattr(detector, "classify", lambda image: label)
    regions, _ = detector.segment(np.zeros((120, 160, 3), np.uint8))
    expected = []
    for cls in range(1, n + 1):
        mask = (label == cls).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        expected += [(cls, x, y, w, h, cv2.countNonZero(mask[y:y + h, x:x + w]))
                     for x, y, w, h in map(cv2.boundingRect, contours) if w * h >= 6 and w > 1 and h > 1]
    assert regions.rows == detector.filter_regions(expected).rows
    assert len({r[0] for r in regions.rows}) > 8 * min(copies - 1, 2)


def test_the_regions_do_not_depend_on_how_many_colours_share_a_contour_scan(monkeypatch):
    """Stacked into one scan, the colours' contours come out in the scan's order; the regions must be
    those of one scan per colour, class by class and in each colour's own contour order."""
    world = world_of(facing_robot("RGB", 1.5, 10.0), facing_robot("CYM", 1.8, -8.0),
                     facing_robot("BMY", 2.4, 0.0))
    image = EmulatedCamera(world, PROFILE, PALETTE, RenderEffects(noise_sigma=2.0, blur_sigma_px=0.6,
                                                                distractors=3), seed=4).render(
        (0.0, 0.0, 0.0), 0.0, math.radians(5.0))
    scans = []
    find_contours = cv2.findContours
    monkeypatch.setattr(cv2, "findContours", lambda mask, *args: scans.append(mask.shape) or find_contours(mask, *args))
    _, _, width, height = cv2.boundingRect(LandmarkDetector(PROFILE, PALETTE).classify(image))
    results = {}
    for per_scan_px in (1, 2 * (height + 1) * width, 10 ** 9):  # one colour per scan, two, all in one
        scans.clear()
        detector = LandmarkDetector(PROFILE, PALETTE, DetectorParams(mask_scan_px=per_scan_px))
        regions, candidates, observations = detector.analyse(image, 0.0, math.radians(5.0))
        results[per_scan_px] = (regions, candidates, observations, len(scans))
    one_each, few, all_in_one = results.values()
    assert (one_each[3], few[3], all_in_one[3]) == (len(PALETTE.classes), len(PALETTE.classes) // 2, 1)
    assert len(set(one_each[0].cls.tolist())) >= 5 and len(one_each[2]) == 3
    for other in (few, all_in_one):
        for a, b in ((one_each[0].cls, other[0].cls), (one_each[0].box, other[0].box),
                     (one_each[0].area, other[0].area)):
            assert np.array_equal(a, b)
        assert other[1] == one_each[1]
        assert [(o.landmark_id, o.range_m, o.bearing_rad) for o in other[2]] == \
            [(o.landmark_id, o.range_m, o.bearing_rad) for o in one_each[2]]


# -- facing (issue 17) ------------------------------------------------------------------------

@pytest.mark.parametrize("range_m", [1.0, 1.5, 2.5])
@pytest.mark.parametrize("slant_deg", [40.0, -40.0, 25.0])
def test_a_landmark_nearly_level_with_the_camera_gets_no_confidently_wrong_facing(range_m, slant_deg):
    """Clean frames, the landmark's centre 0-3 cm above the camera: its centre line's own facing
    bunches towards edge-on with a tiny linearised variance, and the mask's staircase along the
    nearly level edges errs by up to half a pixel in their rise. Reported facings lie within
    3 σ; where the sign stays open, none is reported."""
    camera_height = PROFILE.head.neck_height_m + PROFILE.head.camera_offset_m[2]
    for rise_m in (0.0, 0.01, 0.03):
        landmark = facing_robot("RGB", range_m, 0.0, height_m=camera_height + rise_m, slant_deg=slant_deg)
        (o,) = see(world_of(landmark), tilt_deg=0.0)
        assert math.isnan(o.facing_rad) == math.isnan(o.facing_var_rad2)
        if not math.isnan(o.facing_rad):
            assert abs(o.facing_rad - math.radians(slant_deg)) <= 3.0 * math.sqrt(o.facing_var_rad2), rise_m


@pytest.mark.parametrize("steps_px", [0.3, 0.6, 1.0, 2.5, 6.0])
def test_the_staircase_rise_variance_is_that_of_a_line_fitted_to_a_rounded_edge(steps_px):
    from agent.method.vision import _staircase_rise_var

    # 240 columns: many per step, the continuous limit the closed form is (with a few columns
    # per step the sampled sawtooth aliases, but the variance there is small beside the noise's).
    rng = np.random.default_rng(17)
    columns = np.arange(240) - 119.5
    slope = steps_px / 240
    rises = []
    for offset in rng.uniform(0.0, 1.0, 4000):
        error = np.round(offset + slope * columns) - (offset + slope * columns)
        rises.append(240 * np.sum(error * columns) / np.sum(columns * columns))
    assert np.mean(np.square(rises)) == pytest.approx(_staircase_rise_var(steps_px), rel=0.1)


@pytest.mark.parametrize("separation_sigma", [1.5, 2.0, 2.5, 3.0, 4.0, 6.0])
@pytest.mark.parametrize("weight", [0.5, 0.3, 0.2, 0.15, 0.05, 0.01, 1e-4])
def test_a_two_gaussian_mixture_is_unimodal_where_its_density_has_one_peak(separation_sigma, weight):
    from agent.method.vision import _is_unimodal

    x = np.linspace(-4.0, separation_sigma + 4.0, 200_001)
    density = weight * np.exp(-0.5 * x ** 2) + (1 - weight) * np.exp(-0.5 * (x - separation_sigma) ** 2)
    peaks = np.count_nonzero((density[1:-1] > density[:-2]) & (density[1:-1] >= density[2:]))
    assert _is_unimodal(weight, 0.0, 1.0, separation_sigma, 1.0) == (peaks == 1)


@pytest.mark.parametrize("seed", range(6))
def test_the_image_points_are_those_of_opencvs_binary_moments_of_the_box_and_its_inner_columns(seed):
    """The box's moments and the inner columns' come from per-column sums of the classified pixels;
    they must be OpenCV's binary moments to the bit (ragged, holed masks of several classes)."""
    from agent.method.vision import Candidate, Regions

    rng = np.random.default_rng(seed)
    detector = LandmarkDetector(PROFILE, PALETTE)
    k = PALETTE.layout.primitives
    h, member_w = int(rng.integers(6, 30)), int(rng.integers(5, 25))
    x, y, w = 7, 5, k * member_w
    label = np.zeros((y + h + 9, x + w + 11), np.uint8)
    label[y:y + h, x:x + w] = rng.integers(0, 4, (h, w)) * (rng.random((h, w)) < 0.9)
    rows = [(1 + m, x + m * member_w, y, member_w, h, member_w * h) for m in range(k)]
    candidate = Candidate("RGB", tuple(range(k)), (x, y, w, h))
    pixels, heights, facing_pixels, _ = detector._image_points([candidate], Regions.from_rows(rows), label)

    def line(m, x0, y0):  # centroid and regression slope of rows on columns, as the detector reads them
        return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"], m["mu11"] / max(m["mu20"], 1e-9)

    box = cv2.moments(label[y:y + h, x:x + w], binaryImage=True)
    u0, v0, slope = line(box, x, y)
    u = sum(r[1] + 0.5 * (r[3] - 1) for r in rows) / k
    height = math.sqrt(max(12.0 * max(box["mu02"] - slope * box["mu11"], 1e-9) / box["m00"], 1e-12))
    assert pixels[:2] == [u, v0 + slope * (u - u0)] and heights == [height]
    u1, u3 = rows[0][1] + 0.5 * (rows[0][3] - 1), rows[-1][1] + 0.5 * (rows[-1][3] - 1)
    i1, i3 = math.ceil(u1), math.floor(u3) + 1
    u0, v0, slope = line(cv2.moments(label[y:y + h, i1:i3], binaryImage=True), i1, y)
    assert facing_pixels[:4] == [u1, v0 + slope * (u1 - u0), u3, v0 + slope * (u3 - u0)]


def test_the_image_points_of_landmarks_measured_together_are_those_of_each_alone():
    """The candidates' boxes share one zero-padded stack: a box smaller than the others, or one
    whose neighbour's pixels lie beyond its edge, must give the numbers it gives alone."""
    from agent.method.vision import Candidate, Regions

    rng = np.random.default_rng(7)
    detector = LandmarkDetector(PROFILE, PALETTE)
    k = PALETTE.layout.primitives
    label = (rng.integers(1, 4, (60, 120)) * (rng.random((60, 120)) < 0.85)).astype(np.uint8)
    rows, candidates = [], []
    for x, y, member_w, h in ((3, 4, 6, 9), (30, 2, 11, 20), (70, 30, 5, 7)):
        members = tuple(range(len(rows), len(rows) + k))
        rows += [(1 + m, x + m * member_w, y, member_w, h, member_w * h) for m in range(k)]
        candidates.append(Candidate("RGB", members, (x, y, k * member_w, h)))
    regions = Regions.from_rows(rows)
    together = detector._image_points(candidates, regions, label)
    alone = [detector._image_points([c], regions, label) for c in candidates]
    for part, per_candidate in zip(together, zip(*alone, strict=True), strict=True):
        assert part == [value for values in per_candidate for value in values]
