"""Colour landmark detection: one frame and the head angles in, landmark observations out.

Pipeline (pure; no clock, no file):
1. Classification: ONE lookup pass, `cv2.calcBackProject` of the BGR frame through a 3-D
   table (32³ cells of 8 grey levels) that holds each cell's colour class, built once from
   the palette's HSV boxes. HSV thresholds at the cost of a table read: no per-pixel colour
   conversion, no per-class thresholding pass.
2. Regions: per colour class present (a histogram of the label image says which), the outer
   contours of its mask; each region keeps its box and its binary-image moments (area,
   centroid, second moments → width and height of the equivalent rectangle, sub-pixel).
   Filters: area, fill of the box, aspect.
3. Grouping: along the palette's reading axis (left to right, or top to bottom when stacked),
   each region's nearest neighbour that is aligned, of consistent size and close enough;
   neighbour links form chains. A chain is a landmark when it has exactly K members, none
   touches the frame border, the inner members' sizes follow their neighbours' (perspective
   changes sizes smoothly; a mixed-size set does not), colours do not repeat and the code
   is a valid id of the palette.
4. Geometry (`agent.camera_model`): the rays through the landmark centre and through the
   top and bottom of its primitives. Range from the known size: the two edge rays must be
   `height_m` apart along the vertical (a 3×2 least-squares solve). Range from the ground
   plane, when the palette knows the mounting height: where the centre ray meets the
   horizontal plane at that height. Both are distances along the centre ray with variances
   from pixel noise (and, for the ground plane, the head angle error); they are fused by
   inverse-variance weighting, unless they disagree by more than `gate_sigma` (then the
   mounting height is not trusted and the size estimate stands alone). Range and bearing
   are those of the fused point in the robot base frame (REP-103).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from agent.camera_model import CameraModel
from agent.errors import FrameError
from agent.palette import Palette
from agent.robot_profile import RobotProfile
from agent.types import CameraFrame, HeadState, Observation


@dataclass(frozen=True)
class DetectorParams:
    """Tuning of the detector (sizes in px unless named otherwise).

    pixel_sigma_px: noise of a measured edge or centre. min_area_px: smallest region.
    min_fill: region area / box area (a tilted patch or a ring fills less). max_aspect: box
    long side / short side of one primitive. max_gap_frac: free space between neighbours, as
    a fraction of their size across the reading axis. max_misalign_frac: offset across the
    reading axis, same unit. max_size_ratio: between neighbours. max_mid_deviation: inner
    member's size vs the mean of its neighbours', relative. gate_sigma: consistency gate of
    the two range estimates. lut_bins: cells per BGR axis of the classification table.
    """

    pixel_sigma_px: float = 0.5
    min_area_px: int = 6
    min_fill: float = 0.6
    max_aspect: float = 5.0
    max_gap_frac: float = 0.4
    max_misalign_frac: float = 0.3
    max_size_ratio: float = 1.35
    max_mid_deviation: float = 0.12
    gate_sigma: float = 3.0
    lut_bins: int = 32


@dataclass(frozen=True, eq=False)
class Regions:
    """n single-colour regions of one frame.

    cls (n,) class index (palette.classes[cls - 1]); box (n, 4) int x, y, w, h px;
    area (n,) px²; centre (n, 2) px; size (n, 2) moment-based width, height px.
    """

    cls: np.ndarray
    box: np.ndarray
    area: np.ndarray
    centre: np.ndarray
    size: np.ndarray

    def __len__(self) -> int:
        return len(self.cls)

    @staticmethod
    def from_rows(rows: list[tuple]) -> Regions:
        """From rows (cls, x, y, w, h, m00, m10, m01, mu20, mu02), binary-image moments."""
        a = np.array(rows, dtype=float).reshape(-1, 10)
        m00 = a[:, 5]
        centre = a[:, 1:3] + a[:, 6:8] / np.maximum(m00, 1.0)[:, None]
        # A uniform rectangle of side s has second central moment s²/12 per unit area.
        size = np.sqrt(12.0 * a[:, 8:10] / np.maximum(m00, 1.0)[:, None])
        return Regions(a[:, 0].astype(np.int64), a[:, 1:5].astype(np.int64), m00, centre, size)

    def subset(self, keep: np.ndarray) -> Regions:
        return Regions(self.cls[keep], self.box[keep], self.area[keep], self.centre[keep], self.size[keep])


@dataclass(frozen=True)
class Candidate:
    """A landmark found in the image: its id and its member regions in reading order."""

    landmark_id: str
    members: tuple[int, ...]
    box_px: tuple[int, int, int, int]


def moments_row(cls: int, mask: np.ndarray, x: int, y: int, w: int, h: int) -> tuple:
    """One `Regions.from_rows` row from the binary mask's box (x, y, w, h)."""
    m = cv2.moments(mask[y:y + h, x:x + w], binaryImage=True)
    return cls, x, y, w, h, m["m00"], m["m10"], m["m01"], m["mu20"], m["mu02"]


class LandmarkDetector:
    """Detects the palette's landmarks in frames of one robot's camera."""

    def __init__(self, profile: RobotProfile, palette: Palette, params: DetectorParams | None = None):
        self.profile = profile
        self.palette = palette
        self.params = params or DetectorParams()
        self._models: dict[tuple[int, int], CameraModel] = {}
        self._table = self._class_table(self.params.lut_bins)
        self._n_classes = len(palette.classes)

    # -- 1. classification ----------------------------------------------------------------

    def _class_table(self, bins: int) -> np.ndarray:
        """(bins, bins, bins) float32 class index of each BGR cell, from the cell centre's HSV."""
        levels = (np.arange(bins) + 0.5) * (256.0 / bins)
        b, g, r = np.meshgrid(levels, levels, levels, indexing="ij")
        bgr = np.stack([b, g, r], axis=-1).reshape(bins * bins, bins, 3).astype(np.float32) / 255.0
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)  # float input: H in degrees, S and V in 0..1
        cls = self.palette.classify_hsv(hsv[..., 0], hsv[..., 1] * 255.0, hsv[..., 2] * 255.0)
        # wrap_channels=False: hand OpenCV a 3-D table, not a 2-D one with `bins` channels.
        return cv2.Mat(cls.reshape(bins, bins, bins).astype(np.float32), wrap_channels=False)

    def classify(self, image: np.ndarray) -> np.ndarray:
        """(H, W) uint8 class index per pixel (0 = no class) of an (H, W, 3) uint8 BGR image."""
        return cv2.calcBackProject([image], [0, 1, 2], self._table, [0, 256, 0, 256, 0, 256], 1.0)

    # -- 2. regions -----------------------------------------------------------------------

    def regions(self, label: np.ndarray) -> Regions:
        """The filtered single-colour regions of a label image."""
        counts = cv2.calcHist([label], [0], None, [self._n_classes + 1], [0, self._n_classes + 1]).ravel()
        min_area = self.params.min_area_px
        rows = []
        for cls in np.flatnonzero(counts[1:] >= min_area) + 1:
            mask = cv2.compare(label, int(cls), cv2.CMP_EQ)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for contour in contours:
                x, y, w, h = cv2.boundingRect(contour)
                if w * h >= min_area and w > 1 and h > 1:
                    rows.append(moments_row(int(cls), mask, x, y, w, h))
        return self.filter_regions(Regions.from_rows(rows))

    def filter_regions(self, regions: Regions) -> Regions:
        """Keep regions of primitive-like area, fill and aspect."""
        p = self.params
        w, h = regions.box[:, 2], regions.box[:, 3]
        keep = ((regions.area >= p.min_area_px) & (regions.area >= p.min_fill * w * h)
                & (np.maximum(w, h) <= p.max_aspect * np.minimum(w, h)))
        return regions.subset(keep)

    # -- 3. grouping ----------------------------------------------------------------------

    def group(self, regions: Regions, shape: tuple[int, int]) -> list[Candidate]:
        """Landmark candidates among the regions of a frame of `shape` (H, W)."""
        k = self.palette.layout.primitives
        if len(regions) < k:
            return []
        p = self.params
        along, across = (1, 0) if self.palette.layout.stacked else (0, 1)
        c_al, c_ac = regions.centre[:, along], regions.centre[:, across]
        s_al, s_ac = regions.size[:, along], regions.size[:, across]
        layout = self.palette.layout
        gap_expected = layout.gap_m / layout.height_m  # in units of the size across (≈ height)
        # Pairwise link i → j: j follows i along the reading axis.
        d = c_al[None, :] - c_al[:, None]
        mean_ac = 0.5 * (s_ac[:, None] + s_ac[None, :])
        gap = d - 0.5 * (s_al[:, None] + s_al[None, :]) - gap_expected * mean_ac
        small = np.maximum(np.minimum(s_ac[:, None], s_ac[None, :]), 1e-9)
        ratio = np.maximum(s_ac[:, None], s_ac[None, :]) / small
        ok = ((d > 0) & (gap >= -0.25 * mean_ac - 1.0) & (gap <= p.max_gap_frac * mean_ac + 1.5)
              & (np.abs(c_ac[None, :] - c_ac[:, None]) <= p.max_misalign_frac * mean_ac)
              & (ratio <= p.max_size_ratio))
        d = np.where(ok, d, np.inf)
        nxt = np.argmin(d, axis=1)
        has_next = np.isfinite(d[np.arange(len(d)), nxt])
        # A region claimed by two predecessors keeps the nearer one (ties are ambiguous: none).
        prev = np.full(len(d), -1)
        for i in np.flatnonzero(has_next):
            j = nxt[i]
            if prev[j] == -1 or d[i, j] < d[prev[j], j]:
                prev[j] = i
        height, width = shape
        candidates = []
        for start in np.flatnonzero(prev == -1):
            chain = [start]
            while has_next[chain[-1]] and prev[nxt[chain[-1]]] == chain[-1] and len(chain) <= k:
                chain.append(nxt[chain[-1]])
            if len(chain) != k:
                continue
            members = np.array(chain)
            box = regions.box[members]
            if (np.any(box[:, 0] <= 0) or np.any(box[:, 1] <= 0) or np.any(box[:, 0] + box[:, 2] >= width)
                    or np.any(box[:, 1] + box[:, 3] >= height)):
                continue  # cut by the frame border: its size and centre are not trustworthy
            sizes = s_ac[members]
            if k >= 3 and np.any(np.abs(sizes[1:-1] - 0.5 * (sizes[:-2] + sizes[2:]))
                                 > p.max_mid_deviation * sizes[1:-1]):
                continue  # mixed primitive sizes
            code = "".join(self.palette.classes[c - 1].letter for c in regions.cls[members])
            if len(set(code)) != k or not self.palette.is_valid_id(code):
                continue  # repeated colours or an unknown code
            x0, y0 = box[:, 0].min(), box[:, 1].min()
            x1, y1 = (box[:, 0] + box[:, 2]).max(), (box[:, 1] + box[:, 3]).max()
            candidates.append(Candidate(code, tuple(int(m) for m in members),
                                        (int(x0), int(y0), int(x1 - x0), int(y1 - y0))))
        return candidates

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

    def measure(self, candidate: Candidate, regions: Regions, model: CameraModel,
                pan_rad: float, tilt_rad: float, stamp_us: int) -> Observation | None:
        """Range, bearing and their covariance of one candidate (None if the geometry fails)."""
        p = self.params
        layout = self.palette.layout
        members = np.array(candidate.members)
        centre_px = regions.centre[members].mean(axis=0)
        height_px = float(regions.size[members, 1].mean())
        half = np.array([0.0, height_px / 2])
        uv = np.array([centre_px, centre_px - half, centre_px + half])
        rays, origin = model.rays(uv, pan_rad, tilt_rad)
        d_c, d_top, d_bot = rays
        # Size: a·d_top − b·d_bot = height_m·ẑ (the primitive's edges stand vertically above each other).
        a_mat = np.stack([d_top, -d_bot], axis=1)
        (a, b), *_ = np.linalg.lstsq(a_mat, np.array([0.0, 0.0, layout.height_m]), rcond=None)
        if not (a > 0 and b > 0):
            return None
        t = float(0.5 * (a * d_top + b * d_bot) @ d_c)
        fy = model.camera.fy_px
        # Relative error of the size estimate is that of the measured height (two edges, K members).
        var_t = (t * p.pixel_sigma_px * math.sqrt(2.0 / len(members)) / height_px) ** 2
        if layout.mount_height_m is not None and abs(d_c[2]) > 1e-3:
            t_g = (layout.mount_height_m - origin[2]) / d_c[2]
            if t_g > 0:
                # t_g = Δh / sin(e): dt/de = Δh·cos(e)/sin²(e) = t_g / tan(e), e = elevation of the ray.
                sin_e = abs(d_c[2])
                cot_e = math.sqrt(max(1.0 - sin_e * sin_e, 0.0)) / sin_e
                var_e = (p.pixel_sigma_px / fy) ** 2 + self.profile.head.angle_sigma_rad ** 2
                var_g = (t_g * cot_e) ** 2 * var_e
                if (t - t_g) ** 2 <= p.gate_sigma ** 2 * (var_t + var_g):
                    w_g = var_t / (var_t + var_g)
                    t, var_t = t + w_g * (t_g - t), var_t * var_g / (var_t + var_g)
        point = origin + t * d_c
        range_m = math.hypot(point[0], point[1])
        if not range_m > 0:
            return None
        bearing = math.atan2(point[1], point[0])
        horizontal = math.hypot(d_c[0], d_c[1])
        var_r = var_t * horizontal ** 2
        var_b = (p.pixel_sigma_px / model.camera.fx_px) ** 2 + self.profile.head.angle_sigma_rad ** 2
        return Observation(candidate.landmark_id, range_m, bearing, np.diag([var_r, var_b]), int(stamp_us),
                           candidate.box_px)

    # -- the whole pipeline ---------------------------------------------------------------

    def detect(self, image: np.ndarray, pan_rad: float = 0.0, tilt_rad: float = 0.0,
               stamp_us: int = 0) -> list[Observation]:
        """Observations of the landmarks in an (H, W, 3) uint8 BGR image; FrameError if it is none."""
        image = check_image(image)
        if not (math.isfinite(pan_rad) and math.isfinite(tilt_rad)):
            raise FrameError(f"head angles must be finite, got pan={pan_rad!r} tilt={tilt_rad!r}")
        regions = self.regions(self.classify(image))
        model = self.model_for(image.shape[1], image.shape[0])
        found = (self.measure(c, regions, model, pan_rad, tilt_rad, stamp_us)
                 for c in self.group(regions, image.shape[:2]))
        return [o for o in found if o is not None]

    def detect_frame(self, frame: CameraFrame, head: HeadState) -> list[Observation]:
        """Observations in a camera frame (decoded first if it arrived encoded)."""
        image = frame.image
        if image is None:
            if frame.encoded is None:
                raise FrameError("camera frame carries neither an image nor encoded bytes")
            cam = self.profile.camera
            image = decode_frame(frame.encoded, cam.width_px, cam.height_px)
        return self.detect(image, head.pan_rad, head.tilt_rad, frame.stamp_us)


def check_image(image: object) -> np.ndarray:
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


def decode_frame(encoded: bytes, max_width: int, max_height: int) -> np.ndarray:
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
    return image
