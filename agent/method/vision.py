"""Colour landmark detection: one frame and the head angles in, landmark observations out.

Pipeline (pure; no clock, no file):
1. Classification: ONE lookup pass, each pixel's BGR cell (32³ cells of 8 grey levels) read
   from a table that holds each cell's colour class, built once from the palette's HSV boxes.
   HSV thresholds at the cost of a table read: no per-pixel HSV conversion, no per-class
   thresholding pass.
2. Regions: per colour class present in the frame, the outer contours of its mask, each
   kept as its box and pixel count. Filters: area, fill of the box, aspect.
3. Grouping: along the palette's reading axis (left to right, or top to bottom when stacked),
   each region's nearest neighbour that is aligned, of consistent size and close enough;
   neighbour links form chains. A chain is a landmark when it has exactly K members, none
   touches the frame border, the inner members' sizes follow their neighbours' (perspective
   changes sizes smoothly; a mixed-size set does not), colours do not repeat and the code
   is a valid id of the palette.
4. Geometry (`agent.models.camera_model`): the binary moments of each landmark's box give
   its centre and primitive height to a fraction of a pixel; then the rays through the
   centre and through the
   top and bottom of its primitives. Range from the known size: the two edge rays must be
   `height_m` apart along the vertical (a 3×2 least-squares solve). Range from the ground
   plane, when the palette knows the mounting height: where the centre ray meets the
   horizontal plane at that height. Both are distances along the centre ray with variances
   from pixel noise (and, for the ground plane, the head angle error); they are fused by
   inverse-variance weighting, unless they disagree by more than `gate_sigma` (then the
   mounting height is not trusted and the size estimate stands alone). Range and bearing
   are those of the fused point in the robot base frame (REP-103).
5. Facing (side by side layouts): the face's turn from the line of sight, from the perspective
   of its centre line (sign and size, where the landmark is not level with the camera) and the
   foreshortening of its primitives' spacing at the measured range (size only); none (NaN)
   where the sign stays open between two distinct facings; see `_facing`.
"""

from __future__ import annotations

import bisect
import itertools
import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass, replace
from functools import cached_property
from typing import NamedTuple, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from agent.errors import FrameError
from agent.models.camera_model import CameraModel
from agent.models.palette import Palette
from agent.models.robot_profile import RobotProfile
from agent.types import CameraFrame, HeadState, Observation


@dataclass(frozen=True)
class DetectorParams:
    """Tuning of the detector (sizes in px unless named otherwise).

    pixel_sigma_px: noise of a measured edge or centre. edge_sigma_px: uncertainty of where a
    colour's mask edge sits against the background (its blend level); it does not average
    out over the primitives. min_area_px: smallest region. min_fill: region area / box area
    (a tilted patch or a ring fills less). max_aspect: box long side / short side of one
    primitive. max_gap_frac: free space between neighbours, as a fraction of their size
    across the reading axis (plus 1 px). max_misalign_frac: offset across the reading axis,
    same unit. max_size_ratio: between neighbours. max_mid_deviation: an inner member's size
    vs the mean of its neighbours', relative. size_tol_px: added to both size tests (each
    colour's mask edge sits at its own blend level, so small regions differ by up to a pixel
    whatever their true size). gate_sigma: consistency gate of the two range estimates, and the
    improbability (a Gaussian's mass beyond it) at which a facing's sign hypothesis is dropped.
    lut_bins: cells per BGR axis of the classification table, a power of two up to 32.
    mask_scan_px: most colour-mask pixels one contour scan covers (speed only, the regions do not
    depend on it): colours share a scan while their masks fit, so small frames pay a call's fixed
    cost once and large ones keep each scan within a core's cache (256 KiB).
    """

    pixel_sigma_px: float = 0.5
    edge_sigma_px: float = 0.5
    min_area_px: int = 6
    min_fill: float = 0.6
    max_aspect: float = 5.0
    max_gap_frac: float = 0.2
    max_misalign_frac: float = 0.3
    max_size_ratio: float = 1.35
    max_mid_deviation: float = 0.12
    size_tol_px: float = 1.5
    gate_sigma: float = 3.0
    lut_bins: int = 32
    mask_scan_px: int = 262_144


Row = tuple[int, int, int, int, int, int]  # one region: cls, x, y, w, h, area
Box = tuple[int, int, int, int]  # x, y, w, h px


@dataclass(frozen=True, eq=False)
class Regions:
    """n single-colour regions of one frame, as rows (cls, x, y, w, h, area).

    cls: class index (palette.classes[cls - 1]); x, y, w, h: box, px (the pixels x … x+w−1,
    y … y+h−1); area: pixel count. The detector reads the rows: a frame has a few dozen, where
    numpy's per-call cost would exceed the work on them. The arrays are built on first use.
    """

    rows: tuple[Row, ...]

    def __len__(self) -> int:
        return len(self.rows)

    @staticmethod
    def from_rows(rows: Iterable[Row]) -> Regions:
        """From rows (cls, x, y, w, h, area)."""
        return Regions(tuple(rows))

    @cached_property
    def _array(self) -> NDArray[np.int64]:
        """(n, 6) int64, the rows."""
        # fromiter over the flattened rows: a third cheaper than np.array on a list of tuples.
        return np.fromiter(itertools.chain.from_iterable(self.rows), dtype=np.int64,
                           count=6 * len(self.rows)).reshape(-1, 6)

    @property
    def cls(self) -> NDArray[np.int64]:
        """(n,) class index."""
        return self._array[:, 0]

    @property
    def box(self) -> NDArray[np.int64]:
        """(n, 4) x, y, w, h px."""
        return self._array[:, 1:5]

    @property
    def area(self) -> NDArray[np.int64]:
        """(n,) pixel count."""
        return self._array[:, 5]


class Candidate(NamedTuple):
    """A landmark found in the image: its id, its member regions in reading order, its box."""

    landmark_id: str
    members: tuple[int, ...]
    box_px: tuple[int, int, int, int]


class LandmarkDetector:
    """Detects the palette's landmarks in frames of one robot's camera."""

    def __init__(self, profile: RobotProfile, palette: Palette, params: DetectorParams | None = None):
        self.profile = profile
        self.palette = palette
        self.params = params or DetectorParams()
        self._models: dict[tuple[int, int], CameraModel] = {}
        self._powers: dict[tuple[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        # A facing's sign hypothesis less probable than a Gaussian's mass beyond gate_sigma is dropped.
        self._sign_rejected = math.erfc(self.params.gate_sigma / math.sqrt(2.0))
        layout = palette.layout  # the distance from a landmark's centre to its first and last primitives' centres
        self._half_span_m = 0.5 * (layout.primitives - 1) * (layout.width_m + layout.gap_m)
        self._table = self._class_table(self.params.lut_bins)
        n_classes = len(palette.classes)
        # Class index c's bit is 1 << c (bit 0: no class), in the narrowest unsigned type that
        # holds them all (26 letters at most); (classes, 1) each class's bit, to test a row's bits.
        bit_type = next(t for t in (np.uint8, np.uint16, np.uint32) if n_classes < 8 * np.dtype(t).itemsize)
        self._unit_bit = bit_type(1)
        self._class_bit_rows = np.left_shift(self._unit_bit, np.arange(1, n_classes + 1, dtype=bit_type))[:, None]
        self.blends = self._blend_table()
        # (leader class, follower class) pairs where the follower may be a blend strip.
        self._strip_pairs = frozenset((a, c) for (a, _), c in self.blends.items())
        # The codes a landmark may read: K distinct colours that make one of the palette's ids.
        self._landmark_codes = frozenset(
            code for code in map("".join, itertools.permutations(set(palette.letters), palette.layout.primitives))
            if palette.is_valid_id(code))

    # -- 1. classification ----------------------------------------------------------------

    def _class_table(self, bins: int) -> NDArray[np.uint8]:
        """The class index of each 16-bit BGR565 word w = b5 + 32·g6 + 2048·r5 (b5 = b >> 3,
        g6 = g >> 2, r5 = r >> 3), (65536,) uint8: the class of the cell (b, g, r) its levels fall
        in, from the cell centre's HSV.

        A channel's cell is its level >> (8 − log2 bins), so the word's 5 (green 6) bits hold it
        for bins up to 32: the table reads each pixel's cell exactly, and at 64 KiB it stays in a
        core's cache.
        """
        if not (1 <= bins <= 32 and bins & (bins - 1) == 0):
            raise ValueError(f"lut_bins must be a power of two from 1 to 32, got {bins}")
        levels = (np.arange(bins) + 0.5) * (256.0 / bins)
        b, g, r = np.meshgrid(levels, levels, levels, indexing="ij")
        bgr = np.stack([b, g, r], axis=-1).reshape(bins * bins, bins, 3).astype(np.float32) / 255.0
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)  # float input: H in degrees, S and V in 0..1
        cells = self.palette.classify_hsv(hsv[..., 0], hsv[..., 1] * 255.0, hsv[..., 2] * 255.0)
        cells = cells.astype(np.uint8).reshape(bins, bins, bins)  # [b, g, r] cell → class
        word = np.arange(1 << 16)
        drop = 6 - bins.bit_length()  # the word's low bits of a channel below its cell
        b5, g6, r5 = word & 31, (word >> 5) & 63, word >> 11
        table: NDArray[np.uint8] = cells[b5 >> drop, g6 >> (drop + 1), r5 >> drop]
        return table

    def _blend_table(self) -> dict[tuple[int, int], int]:
        """(class a, class b) → the third class that the mean of their colours is classified as:
        where a meets b, blur and JPEG's chroma subsampling leave a strip of pixels of that class."""
        colours = [c.bgr for c in self.palette.classes]
        blends = {}
        for a, b in itertools.permutations(range(len(colours)), 2):
            mean = np.array([[[(x + y) // 2 for x, y in zip(colours[a], colours[b], strict=True)]]], np.uint8)
            c = int(self.classify(mean)[0, 0])
            if c not in (0, a + 1, b + 1):
                blends[(a + 1, b + 1)] = c
        return blends

    def classify(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """(H, W) uint8 class index per pixel (0 = no class) of an (H, W, 3) uint8 BGR image."""
        # One vectorised colour conversion packs each pixel into its BGR565 word, the table's
        # index (`_class_table`); one gather reads the classes.
        words = cv2.cvtColor(image, cv2.COLOR_BGR2BGR565).view(np.uint16)[..., 0]
        return self._table.take(words)

    # -- 2. regions -----------------------------------------------------------------------

    def segment(self, image: NDArray[np.uint8]) -> tuple[Regions, NDArray[np.uint8]]:
        """The filtered single-colour regions of an image, and its label image (0 = no class)."""
        label = self.classify(image)
        min_area = self.params.min_area_px
        rows: list[Row] = []
        # The masks need no more than the box of all classified pixels: a frame is mostly
        # background, so each colour's passes cover a fraction of it (one pass to find the box).
        x0, y0, w0, h0 = cv2.boundingRect(label)
        # Copied once: numpy compares a contiguous array in half the time of a strided view, per band.
        window = np.ascontiguousarray(label[y0:y0 + h0, x0:x0 + w0])
        if not window.size:
            return self.filter_regions(rows), label  # nothing classified: no masks
        # Each colour's mask is cut to its band of the window, the rows from its first pixel to its
        # last (a colour covers a band, and a scan's time goes with its pixels), and the bands are
        # stacked into one image per contour scan, each followed by a row of zeros that keeps its
        # regions from touching the next band's: at small frames a call's fixed cost outweighs its
        # pixels, so as many colours share a scan as their whole-window masks would fit in
        # `mask_scan_px`, which keeps a scan's masks within a core's cache.
        per_scan = max(1, self.params.mask_scan_px // ((h0 + 1) * w0))
        # The rows each colour occupies, for all colours at once: each pixel's class bit
        # (`_class_bit_rows`) OR-ed along its row gives the colours in that row, at a third of the time
        # of a pass over each colour's mask.
        row_bits = np.bitwise_or.reduce(np.left_shift(self._unit_bit, window), axis=1)  # (h0,)
        occupied = (row_bits & self._class_bit_rows) != 0  # (classes, h0)
        tops = occupied.argmax(axis=1).tolist()
        ends = (h0 - occupied[:, ::-1].argmax(axis=1)).tolist()  # one past each colour's last row
        present = cast("list[bool]", occupied.any(axis=1).tolist())
        count, bounding_rect = cv2.countNonZero, cv2.boundingRect
        n_classes = len(present)
        for first in range(1, n_classes + 1, per_scan):  # the first class index of each scan
            bands = [(cls, tops[cls - 1], ends[cls - 1]) for cls in range(first, min(first + per_scan, n_classes + 1))
                     if present[cls - 1]]
            if not bands:
                continue  # these colours are absent: no contour scan
            starts = list(itertools.accumulate([end - top + 1 for _, top, end in bands], initial=0))
            stack = np.zeros((starts[-1], w0), np.bool_)  # the blank rows stay zero
            for (cls, top, end), start in zip(bands, starts, strict=False):
                np.equal(window[top:end], cls, out=stack[start:start + end - top])
            masks = stack.view(np.uint8)
            contours, _ = cv2.findContours(masks, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for x, y, w, h in map(bounding_rect, contours):  # boxes in the stack of bands
                if w * h >= min_area and w > 1 and h > 1:
                    band = bisect.bisect_right(starts, y) - 1
                    cls, top, _ = bands[band]
                    rows.append((cls, x0 + x, y0 + top + y - starts[band], w, h,
                                 count(masks[y:y + h, x:x + w])))
        # By class, each class's regions in the order of its own contour scan (a stable sort).
        rows.sort(key=_first)
        return self.filter_regions(rows), label

    def filter_regions(self, rows: list[Row]) -> Regions:
        """The regions of primitive-like area, fill and aspect among rows (cls, x, y, w, h, area).

        On the rows, before any array: a frame has a few dozen, where numpy's per-call cost would
        exceed the tests themselves."""
        min_area, min_fill, max_aspect = self.params.min_area_px, self.params.min_fill, self.params.max_aspect
        # Aspect as two products (long side <= max_aspect × short side either way round): no max/min calls.
        return Regions.from_rows([r for r in rows if r[5] >= min_area and r[5] >= min_fill * r[3] * r[4]
                                  and r[3] <= max_aspect * r[4] and r[4] <= max_aspect * r[3]])

    # -- 3. grouping ----------------------------------------------------------------------

    def group(self, regions: Regions, shape: tuple[int, int]) -> list[Candidate]:
        """Landmark candidates among the regions of a frame of `shape` (H, W)."""
        k = self.palette.layout.primitives
        if len(regions) < k:
            return []
        boxes = [r[1:5] for r in regions.rows]
        cls = [r[0] for r in regions.rows]
        stacked = self.palette.layout.stacked
        axes = _AxisBoxes.of(boxes, stacked)
        follower, distance = self._nearest_followers(axes)
        kept: list[int] | range = range(len(boxes))
        strips = self._blend_strips(boxes, cls, axes, follower)
        if strips:  # grouped again without them: the primitive beyond a strip follows its leader
            kept = [m for m in kept if m not in strips]
            boxes, cls = [boxes[m] for m in kept], [cls[m] for m in kept]
            axes = _AxisBoxes.of(boxes, stacked)
            follower, distance = self._nearest_followers(axes)
        letters, sizes = self.palette.letters, axes.size_across
        candidates = []
        for chain in _chains(follower, distance, k):
            code = "".join([letters[cls[m] - 1] for m in chain])
            box = _union_box([boxes[m] for m in chain])
            if self._is_landmark(box, [sizes[m] for m in chain], code, shape):
                candidates.append(Candidate(code, tuple([kept[m] for m in chain]), box))
        return candidates

    def _blend_strips(self, boxes: list[Box], cls: list[int], axes: _AxisBoxes,
                      follower: list[int]) -> set[int]:
        """The followers that are not primitives but the strip where two colours blend.

        A strip of class c that follows a region of class a and touches, at its other end, a region
        of class b in line with them is their boundary when c is the blend of a and b
        (`_blend_table`) and it cannot be a primitive beside either: its length along the reading
        axis breaks the neighbour size law of the primitives (`max_size_ratio`, `size_tol_px`;
        the primitives of a landmark are alike) with both. Left in, it takes b's place as a's
        follower and the landmark is read with c's letter (YBG as YBC). Where the law cannot tell
        (a few pixels each), the strip stays. Only a follower whose class blends from its leader's
        is examined, so a frame without one costs a set lookup per region.
        """
        along = 1 if self.palette.layout.stacked else 0
        _, c_ac, s_al, s_ac = axes
        growth, tol = self.params.max_size_ratio - 1.0, self.params.size_tol_px
        max_misalign, blends = self.params.max_misalign_frac, self.blends

        def touching(i: int, m: int) -> bool:
            """m starts where i ends along the reading axis (gap of -1..1 px), in line, unlike in length."""
            gap = boxes[m][along] - (boxes[i][along] + boxes[i][2 + along])
            return (-1 <= gap <= 1 and abs(c_ac[i] - c_ac[m]) <= max_misalign * 0.5 * (s_ac[i] + s_ac[m])
                    and abs(s_al[i] - s_al[m]) > growth * min(s_al[i], s_al[m]) + tol)

        strips = set()
        for i, j in enumerate(follower):
            if j < 0 or (cls[i], cls[j]) not in self._strip_pairs or not touching(i, j):
                continue
            if any(blends.get((cls[i], cls[k])) == cls[j] and touching(j, k) for k in range(len(cls))):
                strips.add(j)
        return strips

    def _nearest_followers(self, axes: _AxisBoxes) -> tuple[list[int], list[float]]:
        """Each region's nearest follower along the reading axis and how far ahead it is, px (-1 and inf if none).

        A follower is aligned, of like size and close enough to be the next member of a landmark.
        A sweep in reading order: a few regions per frame, most pairs ended by the distance bound.
        """
        p, layout = self.params, self.palette.layout
        c_al, c_ac, s_al, sizes = axes
        # The designed gap in units of the size across the reading axis (height, or width when stacked).
        gap_expected = layout.gap_m / (layout.width_m if layout.stacked else layout.height_m)
        max_gap, max_misalign, size_growth, size_tol = (p.max_gap_frac, p.max_misalign_frac,
                                                        p.max_size_ratio - 1.0, p.size_tol_px)
        n = len(c_al)
        order = sorted(range(n), key=c_al.__getitem__)
        reach = 0.5 * max(s_al) + (max_gap + gap_expected) * max(sizes) + 1.0
        follower, distance = [-1] * n, [math.inf] * n
        for rank, i in enumerate(order):
            al_i, ac_i, s_i, size_i = c_al[i], c_ac[i], s_al[i], sizes[i]
            limit = al_i + 0.5 * s_i + reach
            nearest = math.inf
            for j in itertools.islice(order, rank + 1, None):
                al_j = c_al[j]
                if al_j > limit:
                    break
                d = al_j - al_i
                if d >= nearest:
                    break  # the rest, in reading order, are no nearer than the follower found
                if d <= 0:
                    continue  # level with i
                size_j = sizes[j]
                mean_ac = 0.5 * (size_i + size_j)
                gap = d - 0.5 * (s_i + s_al[j]) - gap_expected * mean_ac
                if not -0.25 * mean_ac - 1.0 <= gap <= max_gap * mean_ac + 1.0:
                    continue  # overlapping, or further apart than the designed gap
                if abs(c_ac[j] - ac_i) > max_misalign * mean_ac:
                    continue  # not in line across the reading axis
                if abs(size_i - size_j) > size_growth * min(size_i, size_j) + size_tol:
                    continue  # too different in size for neighbours on one landmark
                follower[i], nearest = j, d
            distance[i] = nearest
        return follower, distance

    def _is_landmark(self, box: tuple[int, int, int, int], sizes: list[float], code: str,
                     shape: tuple[int, int]) -> bool:
        """Whether a chain of K regions is a landmark in a frame of `shape` (H, W).

        box: the (x, y, w, h) px that holds the members; sizes: their sizes across the reading
        axis, px, in reading order; code: the colour letters they read.
        """
        p = self.params
        height, width = shape
        if code not in self._landmark_codes:
            return False  # a colour repeats, or the code is none of the palette's
        x, y, w, h = box
        if not (x > 0 and y > 0 and x + w < width and y + h < height):
            return False  # a member cut by the frame border has an untrustworthy size and centre
        # Perspective changes the primitives' sizes smoothly along a landmark; a mixed-size set does not.
        max_mid_deviation, size_tol = p.max_mid_deviation, p.size_tol_px
        for i in range(1, len(sizes) - 1):  # the K − 2 inner members
            mid = sizes[i]
            if abs(mid - 0.5 * (sizes[i - 1] + sizes[i + 1])) > max_mid_deviation * mid + size_tol:
                return False
        return True

    # -- 4. geometry ----------------------------------------------------------------------

    def model_for(self, width_px: int, height_px: int) -> CameraModel:
        """The camera model for frames of this size (intrinsics scaled if it is not the profile's)."""
        key = (width_px, height_px)
        if key not in self._models:
            cam = self.profile.camera
            sx, sy = width_px / cam.width_px, height_px / cam.height_px
            scaled = replace(cam, width_px=width_px, height_px=height_px, fx_px=cam.fx_px * sx,
                             fy_px=cam.fy_px * sy, cx_px=cam.cx_px * sx, cy_px=cam.cy_px * sy)
            self._models[key] = CameraModel(scaled, self.profile.head)
        return self._models[key]

    def measure(self, candidates: list[Candidate], regions: Regions, label: NDArray[np.uint8],
                model: CameraModel, pan_rad: float, tilt_rad: float, stamp_us: int) -> list[Observation]:
        """Range, bearing and covariance of each candidate (dropped where the geometry fails)."""
        if not candidates:
            return []
        p, layout = self.params, self.palette.layout
        pixels, heights, facing_pixels, var_rises = self._image_points(candidates, regions, label)
        rays, origin = model.rays(np.array(pixels + facing_pixels).reshape(-1, 2), pan_rad, tilt_rad)
        rays_l: list[list[float]] = rays.tolist()
        facing_rays = rays_l[len(pixels) // 2:]
        var_tan = 0.5 * (p.pixel_sigma_px / model.camera.fx_px) ** 2  # a member centre: two edges
        ox, oy, oz = origin.tolist()
        # Height noise: two edges, averaged over the K members, plus where the mask edges sit
        # (each colour's blend level against the background), which does not average out.
        height_sigma_px = math.sqrt(2.0 * p.pixel_sigma_px ** 2 / layout.primitives + p.edge_sigma_px ** 2)
        var_b = (p.pixel_sigma_px / model.camera.fx_px) ** 2 + self.profile.head.angle_sigma_rad ** 2
        var_e = (p.pixel_sigma_px / model.camera.fy_px) ** 2 + self.profile.head.angle_sigma_rad ** 2
        height_m, mount_height_m, stamp_us = layout.height_m, layout.mount_height_m, int(stamp_us)
        codes_are_classes = not self.palette.unique_ids  # many landmarks show one code: report it as a class
        out = []
        for i, c in enumerate(candidates):
            d_c, d_t, d_b = rays_l[3 * i:3 * i + 3]
            t = _size_distance(d_c, d_t, d_b, height_m)
            if t is None:
                continue
            var_t = (t * height_sigma_px / heights[i]) ** 2
            if mount_height_m is not None:
                t, var_t = self._fuse_ground_plane(t, var_t, d_c[2], mount_height_m - oz, var_e)
            px, py = ox + t * d_c[0], oy + t * d_c[1]
            range_m = math.hypot(px, py)
            if not (range_m > 0 and math.isfinite(range_m)):
                continue
            var_r = var_t * (d_c[0] ** 2 + d_c[1] ** 2)
            bearing = math.atan2(py, px)
            facing, var_facing = math.nan, math.nan
            if var_rises:
                r1, r3, r3_down = facing_rays[3 * i:3 * i + 3]
                facing, var_facing = self._facing(r1, r3, r3_down, var_rises[i], d_c, t, var_t, bearing, var_tan)
            out.append(Observation(c.landmark_id, range_m, bearing, np.array([[var_r, 0.0], [0.0, var_b]]),
                                   stamp_us, c.box_px, c.landmark_id if codes_are_classes else "",
                                   facing_rad=facing, facing_var_rad2=var_facing))
        return out

    def _facing(self, r1: list[float], r3: list[float], r3_down: list[float], var_rise_px2: float,
                d_c: list[float], t: float, var_t: float, bearing_rad: float, var_tan: float
                ) -> tuple[float, float]:
        """(facing_rad, facing_var_rad2) of one landmark from the unit rays r1, r3, r3_down through
        its facing points (`_image_points`: C₁, C₃ on its centre line at the first and last
        primitives' centres, C₃ 1 px lower); (NaN, NaN) where neither cue measures it.

        Two cues. Foreshortening: the angle between C₁ and C₃ at range t (var_t; var_tan: each
        centre's tangent variance) gives |φ| (`_foreshortened_facing`), precise where the face is
        turned, blind to the sign. Perspective: the face's centre line is horizontal and the plane
        through the camera and its image holds its 3-D direction (`_CentreLine`); it is measured
        by the rise of C₃ over C₁ (variance var_rise_px2), weak for a small landmark and blind
        where the landmark is level with the camera. Each sign hypothesis ±|φ| is updated with
        the rise it predicts, linearised in pixels (where the rise is Gaussian; the facing the
        line alone gives is not, it bunches up towards edge-on as the line levels out), and
        weighed by the likelihood of the measured rise. The facing reported is the two
        hypotheses' mixture, its mean and its variance: where the sign is unknown, near 0 with
        a variance that covers ±|φ|. Relative to the line of sight from the robot origin (the
        observation's bearing).
        """
        lx, ly = d_c[0], d_c[1]
        norm = math.hypot(lx, ly)
        if norm <= 1e-9:
            return math.nan, math.nan
        lx, ly = lx / norm, ly / norm
        # The rays' components along the line of sight and to its right (the vertical as it is):
        # the centre line's plane (`_CentreLine`: the normal r1 × r3 dotted with the two directions,
        # and the change of those per px that C₃ moves down, from r3_down) and the centres'
        # tangents about the sight.
        along_1, right_1 = lx * r1[0] + ly * r1[1], ly * r1[0] - lx * r1[1]
        along_3, right_3 = lx * r3[0] + ly * r3[1], ly * r3[0] - lx * r3[1]
        along_d, right_d = lx * r3_down[0] + ly * r3_down[1], ly * r3_down[0] - lx * r3_down[1]
        z_1, z_3, z_d = r1[2], r3[2], r3_down[2]
        a, b = z_1 * right_3 - z_3 * right_1, z_3 * along_1 - z_1 * along_3
        line = (a, b, z_1 * right_d - z_d * right_1 - a, z_d * along_1 - z_1 * along_d - b)
        phi_f, var_f = _foreshortened_facing(right_3 / along_3 - right_1 / along_1, t * norm,
                                             var_t * norm * norm, self._half_span_m, var_tan)
        if var_f < math.inf:
            phi, var = _sign_mixture(line, phi_f, var_f, var_rise_px2, self._sign_rejected)
        else:  # no foreshortening: the perspective alone
            phi, var = _line_facing(line, var_rise_px2)
        if not var < math.inf:  # NaN (two modes) or inf (neither cue)
            return math.nan, math.nan
        return math.remainder(phi + math.atan2(ly, lx) - bearing_rad, 2 * math.pi), var

    def _image_points(self, candidates: list[Candidate], regions: Regions, label: NDArray[np.uint8]
                      ) -> tuple[list[float], list[float], list[float], list[float]]:
        """Per candidate, to a fraction of a pixel: the centre, top and bottom (u, v) of its
        primitives (u, v, u, v, … flat: three points per candidate, px) and its primitive height,
        px; and, side by side, its three facing points (flat, px) with the variance of
        C₃'s row against C₁'s along the fitted line, px², for `_facing`.

        The binary moments of each candidate's box (all classified pixels, seams included) give
        its centre line and its primitive height. The facing points lie on the centre line
        at the columns u₁, u₃ of the first and last members' centres (C₁, C₃, and C₃ 1 px lower).

        That variance is the pixel noise of the line's slope over the span u₃ − u₁: each of the
        Σdᵢ² = mu20/h columns of the fit has its centre from two edges (pixel_sigma_px each); the
        blend level of a colour's mask edge (edge_sigma_px) moves its top and bottom edges apart
        or together, which a centre does not see.
        """
        p, layout = self.params, self.palette.layout
        k = layout.primitives
        # Variance of the rows of K bands of height h at pitch ρ·h: h²(1 + ρ²(K²−1))/12 (stacked).
        pitch = 1.0 + layout.gap_m / layout.height_m
        stacked = layout.stacked
        spread = 1.0 + pitch ** 2 * (k * k - 1) if stacked else 1.0
        sigma2 = p.pixel_sigma_px ** 2
        rows = regions.rows
        # The windows whose moments are measured: each candidate's box and, side by side, its inner
        # columns, those between its first and last members' centres u1, u3 (off the eye level and
        # off the image centre the landmark's sides slant, and the partial columns they leave at
        # its ends have centres off the line, by up to half the height, which would tilt a fit over
        # the whole box); none where they are fewer than two.
        windows: list[Box] = [c.box_px for c in candidates]
        ends: list[tuple[float, float, int, int]] = []
        inner: list[int | None] = []  # per candidate, the index of its inner columns' window
        for c in candidates:
            first, last = rows[c.members[0]], rows[c.members[-1]]
            u1, u3 = first[1] + 0.5 * (first[3] - 1), last[1] + 0.5 * (last[3] - 1)
            ends.append((u1, u3, first[4], last[4]))
            i1, i3 = math.ceil(u1), math.floor(u3) + 1
            if stacked or i3 - i1 < 2:
                inner.append(None)
            else:
                inner.append(len(windows))
                windows.append((i1, c.box_px[1], i3 - i1, c.box_px[3]))
        moments = self._window_moments(label, windows)
        pixels: list[float] = []  # flat: numpy reads a flat list of floats faster than one of pairs
        facing_pixels: list[float] = []
        var_rises: list[float] = []
        heights = []
        for c, (u1, u3, h1, h3), inner_index, box in zip(candidates, ends, inner, moments[:len(candidates)],
                                                           strict=True):
            x, y, _, _ = c.box_px
            (m00, m10, m20), (m01, m11, _), (m02, _, _) = box
            # Column: the mean of the members' box centres (the area centroid would lean towards
            # the nearer, larger end of a slanted landmark); row: the pixels' regression line there.
            u = 0.0
            for j in c.members:
                u += rows[j][1] + 0.5 * (rows[j][3] - 1)
            u /= k
            mu20, mu11, mu02 = _central_moments(m00, m10, m01, m20, m11, m02)
            mu20 = max(mu20, 1e-9)
            u0, v0 = x + m10 / m00, y + m01 / m00
            slope = mu11 / mu20
            v = v0 + slope * (u - u0)
            # Row variance about that line: a slanted landmark off the eye level shears its
            # columns, and the shear is not height.
            row_var = max(mu02 - slope * mu11, 1e-9)
            height_px = math.sqrt(max(12.0 * row_var / m00 / spread, 1e-12))
            half_px = height_px / 2
            pixels += (u, v, u, v - half_px, u, v + half_px)
            heights.append(height_px)
            if stacked:
                continue
            # The centre line from the inner columns only; the box's line where they are fewer
            # than two or empty.
            n20 = mu20
            if inner_index is not None:  # its own moments, columns from its left edge i1
                (n00, n10, n20_raw), (n01, n11, _), _ = moments[inner_index]
                if n00 > 0:
                    n20, n11, _ = _central_moments(n00, n10, n01, n20_raw, n11, 0.0)
                    n20 = max(n20, 1e-9)
                    u0, v0, slope = windows[inner_index][0] + n10 / n00, y + n01 / n00, n11 / n20
            v3 = v0 + slope * (u3 - u0)
            facing_pixels += (u1, v0 + slope * (u1 - u0), u3, v3, u3, v3 + 1.0)
            span_px = u3 - u1
            # The top and bottom edges rise by the centre's rise ∓ half the growth of the height
            # from the first member to the last (perspective: the nearer end is taller).
            rise_px, growth_px = slope * span_px, h3 - h1
            var_rises.append(max(0.5 * sigma2 * height_px / n20 * span_px * span_px,
                                 0.25 * (_staircase_rise_var(abs(rise_px - 0.5 * growth_px))
                                         + _staircase_rise_var(abs(rise_px + 0.5 * growth_px)))))
        return pixels, heights, facing_pixels, var_rises

    def _window_moments(self, label: NDArray[np.uint8], windows: list[Box]) -> list[list[list[float]]]:
        """Per (x, y, w, h) window of `label`, the binary moments of its classified pixels (label
        != 0), rows and columns from its top left: [[m00, m10, m20], [m01, m11, m21], [m02, m12,
        m22]] (row a, column b: Σ rowᵃ·columnᵇ). Exact integer sums: OpenCV's binary moments.

        The windows are copied into one zero-padded stack (zeros beyond a window add nothing): two
        matrix products a frame instead of two per window.
        """
        rows_pow, cols_pow = self._pixel_powers(label.shape)
        height, width = max(h for _, _, _, h in windows), max(w for _, _, w, _ in windows)
        stack = np.zeros((len(windows), height, width), np.uint8)
        for i, (x, y, w, h) in enumerate(windows):
            stack[i, :h, :w] = label[y:y + h, x:x + w]
        moments: list[list[list[float]]] = (rows_pow[:, :height] @ (stack != 0) @ cols_pow[:width]).tolist()
        return moments

    def _pixel_powers(self, shape: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """For frames of `shape` (H, W): (3, H) rows 1, i, i² of the row indices i, and (W, 3)
        columns 1, j, j² of the column indices j: a window's moments as two matrix products."""
        if shape not in self._powers:
            rows, cols = (np.arange(n, dtype=np.float64) for n in shape)
            self._powers[shape] = (np.stack([np.ones_like(rows), rows, rows * rows]),
                                   np.stack([np.ones_like(cols), cols, cols * cols], axis=1))
        return self._powers[shape]

    def _fuse_ground_plane(self, t: float, var_t: float, dz: float, rise_m: float, var_e: float
                           ) -> tuple[float, float]:
        """Fuse the size distance t with where the centre ray (z component dz) meets the plane
        `rise_m` above the camera.

        t_g = rise / dz = Δh / sin(e), e the ray's elevation, so dt_g/de = t_g / tan(e); the
        elevation variance var_e is pixel noise plus the head angle error. Inverse-variance
        weighting where the two agree within gate_sigma; otherwise the mounting height does not
        hold for this landmark and the size estimate stands alone.
        """
        sin_e = abs(dz)
        if sin_e <= 1e-3:
            return t, var_t
        t_g = rise_m / dz
        if t_g <= 0:
            return t, var_t
        var_g = (t_g * math.sqrt(max(1.0 - sin_e * sin_e, 0.0)) / sin_e) ** 2 * var_e
        if (t - t_g) ** 2 > self.params.gate_sigma ** 2 * (var_t + var_g):
            return t, var_t
        return (t * var_g + t_g * var_t) / (var_t + var_g), var_t * var_g / (var_t + var_g)

    # -- the whole pipeline ---------------------------------------------------------------

    def analyse(self, image: NDArray[np.uint8], pan_rad: float = 0.0, tilt_rad: float = 0.0, stamp_us: int = 0
                ) -> tuple[Regions, list[Candidate], list[Observation]]:
        """Every stage's result for one image: regions, landmark candidates, observations."""
        image = check_image(image)
        if not (math.isfinite(pan_rad) and math.isfinite(tilt_rad)):
            raise FrameError(f"head angles must be finite, got pan={pan_rad!r} tilt={tilt_rad!r}")
        regions, label = self.segment(image)
        candidates = self.group(regions, image.shape[:2])
        model = self.model_for(image.shape[1], image.shape[0])
        observations = self.measure(candidates, regions, label, model, pan_rad, tilt_rad, stamp_us)
        return regions, candidates, observations

    def detect(self, image: NDArray[np.uint8], pan_rad: float = 0.0, tilt_rad: float = 0.0,
               stamp_us: int = 0) -> list[Observation]:
        """Observations of the landmarks in an (H, W, 3) uint8 BGR image; FrameError if it is none."""
        return self.analyse(image, pan_rad, tilt_rad, stamp_us)[2]

    def detect_frame(self, frame: CameraFrame, head: HeadState) -> list[Observation]:
        """Observations in a camera frame (decoded first if it arrived encoded)."""
        image = frame.image
        if image is None:
            if frame.encoded is None:
                raise FrameError("camera frame carries neither an image nor encoded bytes")
            cam = self.profile.camera
            image = decode_frame(frame.encoded, cam.width_px, cam.height_px)
        return self.detect(image, head.pan_rad, head.tilt_rad, frame.stamp_us)


def check_image(image: object) -> NDArray[np.uint8]:
    """The image as a C-contiguous (H, W, 3) uint8 array, or FrameError saying what it is instead."""
    if not isinstance(image, np.ndarray):
        raise FrameError(f"expected an image array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise FrameError(f"expected an (H, W, 3) BGR image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise FrameError(f"expected a uint8 image, got {image.dtype}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise FrameError(f"empty image of shape {image.shape}")
    return np.ascontiguousarray(image)


# -- grouping and geometry helpers -----------------------------------------------------------

_first = operator.itemgetter(0)

class _AxisBoxes(NamedTuple):
    """The regions' boxes along and across the palette's reading axis, px, one entry per region."""

    centre_along: list[float]
    centre_across: list[float]
    size_along: list[float]
    size_across: list[float]

    @staticmethod
    def of(boxes: list[Box], stacked: bool) -> _AxisBoxes:
        """From (x, y, w, h) boxes; the reading axis is x, or y when the layout is stacked."""
        centre_along: list[float] = []
        centre_across: list[float] = []
        size_along: list[float] = []
        size_across: list[float] = []
        # One loop appending to four lists: half the time of four list comprehensions at a frame's
        # dozen regions.
        for x, y, w, h in boxes:
            if stacked:
                x, y, w, h = y, x, h, w
            centre_along.append(x + 0.5 * (w - 1))
            centre_across.append(y + 0.5 * (h - 1))
            size_along.append(float(w))
            size_across.append(float(h))
        return _AxisBoxes(centre_along, centre_across, size_along, size_across)


def _chains(follower: list[int], distance: list[float], k: int) -> list[list[int]]:
    """The runs of exactly k regions that follow one another, each in reading order.

    follower, distance: each region's nearest follower (-1 if none) and how far ahead it is.
    A region claimed by two predecessors keeps the nearer one.
    """
    leader = [-1] * len(follower)
    for i, j in enumerate(follower):
        if j >= 0 and (leader[j] == -1 or distance[i] < distance[leader[j]]):
            leader[j] = i
    chains = []
    for start, before in enumerate(leader):
        if before != -1:
            continue  # not the first of a run
        chain, last = [start], start
        while len(chain) <= k:
            j = follower[last]
            if j < 0 or leader[j] != last:
                break
            chain.append(j)
            last = j
        if len(chain) == k:  # not a lone region, a pair, or more in a row than a landmark has
            chains.append(chain)
    return chains


def _union_box(boxes: list[Box]) -> tuple[int, int, int, int]:
    """(x, y, w, h) px of the smallest box that holds all (x, y, w, h) `boxes`."""
    # Comparisons in a loop: a fifth of the time of zip, min and max over a landmark's few boxes.
    x0, y0, w, h = boxes[0]
    x1, y1 = x0 + w, y0 + h
    for x, y, w, h in boxes[1:]:
        if x < x0:
            x0 = x
        if y < y0:
            y0 = y
        if x + w > x1:
            x1 = x + w
        if y + h > y1:
            y1 = y + h
    return (x0, y0, x1 - x0, y1 - y0)


def _size_distance(d_c: list[float], d_t: list[float], d_b: list[float], size_m: float) -> float | None:
    """Distance along the unit centre ray d_c at which the unit rays d_t and d_b through the top and
    bottom of a landmark's primitives are `size_m` apart along the vertical, m; None where they
    do not meet the landmark in front of the camera.
    """
    # a·d_t − b·d_b = size_m·ẑ, least squares with unit rays (2×2 normal equations).
    cos_tb = d_t[0] * d_b[0] + d_t[1] * d_b[1] + d_t[2] * d_b[2]
    det = max(1.0 - cos_tb * cos_tb, 1e-12)
    a = size_m * (d_t[2] - cos_tb * d_b[2]) / det
    b = size_m * (cos_tb * d_t[2] - d_b[2]) / det
    if not (a > 0 and b > 0):
        return None
    return 0.5 * ((a * d_t[0] + b * d_b[0]) * d_c[0] + (a * d_t[1] + b * d_b[1]) * d_c[1]
                  + (a * d_t[2] + b * d_b[2]) * d_c[2])


def _central_moments(m00: float, m10: float, m01: float, m20: float, m11: float, m02: float
                     ) -> tuple[float, float, float]:
    """(mu20, mu11, mu02) of a window from its raw moments (m00 > 0), in the order of operations
    of OpenCV's `moments`, so that both give the same bits."""
    inv_m00 = 1.0 / m00
    cx, cy = m10 * inv_m00, m01 * inv_m00
    return m20 - m10 * cx, m11 - m10 * cy, m02 - m01 * cy


def _staircase_rise_var(steps_px: float) -> float:
    """Variance, px², of the rise that a least-squares line fitted to a straight edge's binary
    mask gets wrong where the edge climbs steps_px rows over the fit (its sub-pixel offset
    uniform): the mask rounds the edge to a staircase whose error, round(y) − y, is a sawtooth
    along it, correlated from column to column, so it averages out only over many steps.

    The error's Fourier series projected on the fit's ramp sums (Bernoulli polynomials of the
    fractional part x of the steps n) to (1/105 − 2B₆(x)/5)/n⁴ + 12B₅(x)/(5n³) + (1/10 − 3B₄(x))/n²,
    which is 6n/5 − n² for n <= 1 (0 for a level edge, at most 0.36 near n = 0.6) and falls as
    about 1/(5n²) beyond: 0.2 at one step, 0.05 at two.
    """
    n = steps_px
    if n <= 1.0:
        return n * (1.2 - n)
    x = n - math.floor(n)
    x2 = x * x
    b4 = x2 * (x2 - 2.0 * x + 1.0) - 1.0 / 30.0
    b5 = x * (x2 * (x2 - 2.5 * x + 5.0 / 3.0) - 1.0 / 6.0)
    b6 = x2 * (x2 * (x2 - 3.0 * x + 2.5) - 0.5) + 1.0 / 42.0
    return ((1.0 / 105.0 - 0.4 * b6) / n + 2.4 * b5) / (n * n * n) + (0.1 - 3.0 * b4) / (n * n)


# (a, b, a_px, b_px): the plane through the camera and a landmark's imaged centre line, seen along
# the unit horizontal line of sight. The line's horizontal direction at facing φ, (sin φ, cos φ) in
# (along the sight, to its right), lies in the plane where a·sin φ + b·cos φ = 0; (a_px, b_px): how
# a and b change per px that the far end of the line moves down.
_CentreLine = tuple[float, float, float, float]


def _line_facing(line: _CentreLine, var_rise_px2: float) -> tuple[float, float]:
    """(φ, var) from the centre line alone, its rise of variance var_rise_px2 linearised at the φ
    it gives; (0, inf) where the line is level with the camera. The rise's derivative in φ is
    that of the px the far end must move down for the line to have facing φ, −(a·s + b·c)/(a_px·s
    + b_px·c) (s = sin φ, c = cos φ)."""
    a, b, a_px, b_px = line
    if a == 0:
        return 0.0, math.inf
    phi = math.atan(-b / a)
    per_px = a_px * math.sin(phi) + b_px * math.cos(phi)
    slope = -(a * b_px - b * a_px) / (per_px * per_px) if per_px != 0 else 0.0
    return phi, var_rise_px2 / (slope * slope) if slope else math.inf


def _sign_mixture(line: _CentreLine, phi_f: float, var_f: float, var_rise_px2: float,
                  rejected: float) -> tuple[float, float]:
    """(φ, var): the mixture of the foreshortening's two sign hypotheses ±phi_f (variance var_f)
    each updated with the centre line's rise (variance var_rise_px2) and weighed by its
    likelihood there; either sign alike where the line cannot tell them apart.

    One Gaussian or none: a hypothesis less probable than `rejected` (a Gaussian's own mass
    beyond ±gate_sigma, where the detector's other gates reject a measurement) is dropped and
    the other stands alone; where both remain and their mixture has two modes, the facing is
    one of two values, not one Gaussian: (NaN, NaN).
    """
    a, b, a_px, b_px = line
    sin_f, cos_f = math.sin(phi_f), math.cos(phi_f)
    cross = a * b_px - b * a_px
    # a·sin h + b·cos h and a_px·sin h + b_px·cos h at h = ±phi_f: the sine terms change sign.
    odd, odd_px, even, even_px = a * sin_f, a_px * sin_f, b * cos_f, b_px * cos_f
    posteriors = []  # per hypothesis h: (φ, var, the rise residual's variance s px², residual²/s)
    for h, sign in ((phi_f, 1.0), (-phi_f, -1.0)):
        per_px = even_px + sign * odd_px
        if per_px == 0:  # no move of the far end gives this facing
            posteriors.append((h, var_f, 1.0, math.inf))
            continue
        residual, slope = -(even + sign * odd) / per_px, -cross / (per_px * per_px)
        s = slope * slope * var_f + var_rise_px2
        posteriors.append((h - var_f * slope * residual / s, var_f * var_rise_px2 / s, s, residual * residual / s))
    (plus, var_plus, s_plus, chi2_plus), (minus, var_minus, s_minus, chi2_minus) = posteriors
    if chi2_plus == chi2_minus == math.inf:
        p_plus = 0.5  # the line tells neither
    else:  # log-likelihood ratio, minus against plus
        p_plus = 1.0 / (1.0 + math.exp(min(0.5 * (chi2_plus - chi2_minus + math.log(s_plus / s_minus)), 700.0)))
    if p_plus < rejected:
        return minus, var_minus
    if 1.0 - p_plus < rejected:
        return plus, var_plus
    if not _is_unimodal(p_plus, plus, var_plus, minus, var_minus):
        return math.nan, math.nan
    phi = p_plus * plus + (1.0 - p_plus) * minus
    var = p_plus * var_plus + (1.0 - p_plus) * var_minus + p_plus * (1.0 - p_plus) * (plus - minus) ** 2
    return phi, var


def _is_unimodal(p: float, m1: float, v1: float, m2: float, v2: float) -> bool:
    """Whether p·N(m1, v1) + (1 − p)·N(m2, v2) has one mode, its two variances taken at their
    mean v (the sign hypotheses' posteriors share the foreshortening's variance and the line's
    and differ only in the line's slope at ±|φ|).

    With d = |m1 − m2|/√v the separation in σ: one mode for d <= 2 whatever the weights; beyond,
    two where the weights' log-ratio is below d·r − 2·arccosh(d/2), r = √(d²/4 − 1) (the
    stationary points of the density sit where t(d − t) = 1, t the distance from m1 in σ).
    """
    if not 0.0 < p < 1.0:
        return True
    d = abs(m1 - m2) / math.sqrt(0.5 * (v1 + v2))
    if d <= 2.0:
        return True
    r = math.sqrt(0.25 * d * d - 1.0)
    return abs(math.log(p / (1.0 - p))) >= d * r - 2.0 * math.acosh(0.5 * d)


def _foreshortened_facing(d: float, rho_m: float, var_rho_m2: float, half_span_m: float, var_tan: float
                          ) -> tuple[float, float]:
    """(|φ|, var) from d = tan θ₁ − tan θ₃, the tangents about the line of sight of the first and
    last primitives' centres (each of variance var_tan), the horizontal range rho_m to the
    landmark's centre (variance var_rho_m2) and the distance half_span_m from the centre to either.

    Points at ±a along a face turned by φ, seen from ρ, have tan θ₁ − tan θ₃ = D = 2kc/(1 − k²s²)
    about the line of sight (k = a/ρ, c = cos φ, s = sin φ): c solves D k² c² − 2kc + D(1 − k²) = 0.
    Var of c from the centres' noise and the range; var of φ = var_c/sin²φ, bounded near φ = 0
    where c ≈ 1 − φ²/2 (an error σ_c in c moves φ by about √(2σ_c) there). (0, inf) where the
    first primitive is not left of the last.
    """
    if not (d > 0 and rho_m > half_span_m):
        return 0.0, math.inf
    k = half_span_m / rho_m
    c = min((1.0 - math.sqrt(max(1.0 - d * d * (1.0 - k * k), 0.0))) / (d * k), 1.0)
    var_c = c * c * (2.0 * var_tan / (d * d) + var_rho_m2 / (rho_m * rho_m))
    phi = math.acos(c)
    return phi, var_c / max(1.0 - c * c, 0.5 * math.sqrt(var_c))


# -- encoded frames --------------------------------------------------------------------------

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); not DHT/JPG/DAC.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def encoded_size(data: bytes) -> tuple[int, int]:
    """(width, height) declared by a JPEG or PNG header, read without decoding; FrameError if none."""
    if data.startswith(_PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise FrameError("PNG without an IHDR header")
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data.startswith(b"\xff\xd8"):
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                raise FrameError(f"corrupt JPEG: no marker at byte {i}")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
                i += 2
                continue
            length = int.from_bytes(data[i + 2:i + 4], "big")
            if length < 2:
                raise FrameError(f"corrupt JPEG: segment length {length} at byte {i}")
            if marker in _JPEG_SOF:
                if i + 9 > len(data):
                    break
                return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
            if marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
                break
            i += 2 + length
        raise FrameError("JPEG without a frame (SOF) header")
    raise FrameError("not a JPEG or PNG image")


def decode_frame(encoded: bytes, max_width: int, max_height: int) -> NDArray[np.uint8]:
    """Decode a JPEG or PNG into (H, W, 3) uint8 BGR.

    The declared size is checked against (max_width, max_height) BEFORE decoding, so a forged
    header cannot make the decoder allocate more than one camera frame; truncated or corrupt
    data is a FrameError.
    """
    if not isinstance(encoded, (bytes, bytearray, memoryview)):
        raise FrameError(f"expected encoded bytes, got {type(encoded).__name__}")
    data = bytes(encoded)
    width, height = encoded_size(data)
    if width < 1 or height < 1:
        raise FrameError(f"encoded frame declares an empty size {width}x{height}")
    if width > max_width or height > max_height:
        raise FrameError(f"encoded frame declares {width}x{height} px, more than the camera's "
                         f"{max_width}x{max_height}; refused before decoding")
    if data.startswith(_PNG_SIGNATURE):
        complete = data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82")
    else:
        complete = data.rstrip(b"\x00").endswith(b"\xff\xd9")
    if not complete:
        raise FrameError("truncated encoded frame (no end marker)")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.shape[:2] != (height, width):
        raise FrameError("corrupt encoded frame: the decoder rejected it")
    return cast("NDArray[np.uint8]", image)  # IMREAD_COLOR decodes to 8 bits whatever the file's depth
