"""The emulator's camera: renders the world's colour landmarks as the robot's camera sees them.

`EmulatedCamera.render(pose, pan_rad, tilt_rad)` is a pure, seeded function of the world, the
robot pose, the head angles and the camera model: each landmark primitive is a planar quad in
3-D whose corners are projected through `agent.models.camera_model` (the same model the detector
inverts), clipped at a near plane and filled with sub-pixel, anti-aliased edges, so a landmark
seen at a slant is foreshortened. The room is a floor rectangle (the world's `bounds_m`) with
walls standing on its edges. `RenderEffects` adds sensor noise, blur, a lighting gain, partial
occlusion of landmarks and distractor objects in the palette's colours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from agent.models.camera_model import CameraModel, robot_from_world
from agent.models.palette import Palette
from agent.models.robot_profile import RobotProfile
from agent.models.world import World, WorldLandmark

WALL_HEIGHT_M = 0.8
NEAR_M = 0.02          # near clipping plane, metres along the optical axis
_SHIFT = 4             # sub-pixel bits for cv2.fillConvexPoly (1/16 px)
SUPERSAMPLE = 4        # landmarks are drawn at 4× and averaged down (see _draw_exact)
_SKY_BGR = (170, 168, 165)
_WALL_BGR = ((196, 200, 204), (186, 192, 198), (200, 198, 192), (180, 186, 190))
_FLOOR_BGR = (118, 128, 140)
_OCCLUDER_BGR = (90, 95, 100)
_WALL_STANDOFF_M = 0.005  # landmarks stand this far in front of a wall, so they are drawn over it


@dataclass(frozen=True)
class RenderEffects:
    """Image degradations, all off by default.

    noise_sigma: Gaussian sensor noise per channel, grey levels. blur_sigma_px: Gaussian blur.
    gain: lighting gain on every channel (1 = as printed). occlusion_prob: chance that each
    visible landmark has a grey bar over `occlusion_frac` (min, max) of its width from one
    side. distractors: number of single-colour objects (balls, ellipses, patches) in palette
    colours, placed clear of the landmarks, `distractor_size_px` (min, max) across.
    """

    noise_sigma: float = 0.0
    blur_sigma_px: float = 0.0
    gain: float = 1.0
    occlusion_prob: float = 0.0
    occlusion_frac: tuple[float, float] = (0.2, 0.6)
    distractors: int = 0
    distractor_size_px: tuple[float, float] = (4.0, 30.0)


@dataclass(frozen=True)
class LandmarkTruth:
    """What the renderer drew of one landmark: projected box (x, y, w, h) px and whether it is
    fully visible (inside the frame, facing the camera, not occluded, clear of other landmarks)."""

    landmark: WorldLandmark
    box_px: tuple[int, int, int, int]
    fully_visible: bool
    occluded: bool = False
    corners_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of an (n, 3) optical-frame polygon to z >= NEAR_M."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def _inset(poly: np.ndarray, by: float) -> np.ndarray:
    """(n, 2) convex polygon with every edge moved `by` inwards (vertices along the bisectors)."""
    edges = np.roll(poly, -1, axis=0) - poly
    lengths = np.linalg.norm(edges, axis=1, keepdims=True)
    if np.any(lengths < 1e-9):
        return poly
    twice_area = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sign = 1.0 if twice_area > 0 else -1.0
    inward = sign * np.stack([-edges[:, 1], edges[:, 0]], axis=1) / lengths  # normal of edge i → i+1
    before = np.roll(inward, 1, axis=0)  # normal of the edge ending at each vertex
    return poly + by * (inward + before) / (1.0 + np.sum(inward * before, axis=1, keepdims=True))


class EmulatedCamera:
    """Renders frames of `world` through `profile`'s camera; `seed` fixes every random effect."""

    def __init__(self, world: World, profile: RobotProfile, palette: Palette,
                 effects: RenderEffects | None = None, seed: int = 0):
        self.world = world
        self.model = CameraModel.from_profile(profile)
        self.palette = palette
        self.effects = effects or RenderEffects()
        self.seed = int(seed)
        self._quads = {lm.landmark_id: self._landmark_quads(lm) for lm in world.landmarks}
        self._room = self._room_quads()

    # -- world geometry -----------------------------------------------------------------------

    def _landmark_quads(self, lm: WorldLandmark) -> list[tuple[np.ndarray, tuple[int, int, int]]]:
        """K (4, 3) world-frame primitive quads with their colours, for one landmark."""
        layout = self.palette.layout
        normal = np.array([math.cos(lm.facing_rad), math.sin(lm.facing_rad), 0.0])
        right = np.array([-math.sin(lm.facing_rad), math.cos(lm.facing_rad), 0.0])  # viewer's right
        up = np.array([0.0, 0.0, 1.0])
        centre = np.array([lm.x_m, lm.y_m, lm.height_m]) + _WALL_STANDOFF_M * normal
        reading = -up if layout.stacked else right  # ids read left to right, or top to bottom
        half_w, half_h = layout.width_m / 2, layout.height_m / 2
        quads = []
        for offset, letter in zip(layout.offsets_m(), lm.class_code, strict=False):  # what it shows
            c = centre + offset * reading
            corners = [c - half_w * right - half_h * up, c + half_w * right - half_h * up,
                       c + half_w * right + half_h * up, c - half_w * right + half_h * up]
            colour = self.palette.colour(letter).bgr if letter in self.palette.letters else (128, 128, 128)
            quads.append((np.array(corners), colour))
        return quads

    def _room_quads(self) -> list[tuple[np.ndarray, tuple[int, int, int]]]:
        x0, y0, x1, y1 = self.world.bounds_m
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        quads = []
        for i in range(4):
            (ax, ay), (bx, by) = corners[i], corners[(i + 1) % 4]
            quads.append((np.array([[ax, ay, 0], [bx, by, 0], [bx, by, WALL_HEIGHT_M],
                                    [ax, ay, WALL_HEIGHT_M]], dtype=float), _WALL_BGR[i]))
        quads.append((np.array([[x, y, 0.0] for x, y in corners]), _FLOOR_BGR))
        return quads

    # -- drawing ------------------------------------------------------------------------------

    def _project_quad(self, quad_world: np.ndarray, pose, pan_rad: float, tilt_rad: float
                      ) -> np.ndarray | None:
        """(4, 3) world quad → (m, 2) pixel polygon clipped at the near plane, or None."""
        optical = self.model.to_optical(robot_from_world(quad_world, pose), pan_rad, tilt_rad)
        clipped = _clip_near(optical)
        if len(clipped) < 3:
            return None
        return self.model.normalised_to_pixels(clipped[:, :2] / clipped[:, 2:3])

    @staticmethod
    def _draw_exact(img: np.ndarray, polys: list[tuple[np.ndarray, tuple[int, int, int]]]) -> None:
        """Fill pixel polygons with area-weighted edges: SUPERSAMPLE× inside their box, then averaged.

        cv2.fillConvexPoly covers every pixel whose centre lies on or inside the polygon, which
        makes a filled shape one pixel wider and taller than its outline; drawn supersampled,
        with the outline moved half a fine pixel inwards, a landmark has its true size to
        ~1/(2·SUPERSAMPLE) px, which the detector's range-from-size needs.
        """
        height, width = img.shape[:2]
        corners = np.concatenate([p for p, _ in polys])
        x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + 3, [width, height])
        if x1 <= x0 or y1 <= y0:
            return
        s = SUPERSAMPLE
        fine = cv2.resize(img[y0:y1, x0:x1], None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
        for poly, colour in polys:
            # A coarse pixel centre u is the centre of fine pixels s·u … s·u + s − 1.
            fine_poly = _inset((poly - [x0, y0]) * s + (s - 1) / 2.0, 0.5)
            pts = np.round(fine_poly * (1 << _SHIFT)).astype(np.int32)
            cv2.fillConvexPoly(fine, pts, tuple(int(v) for v in colour), cv2.LINE_8, _SHIFT)
        img[y0:y1, x0:x1] = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

    @staticmethod
    def _fill(img: np.ndarray, poly_px: np.ndarray, colour) -> None:
        pts = np.round(poly_px * (1 << _SHIFT)).astype(np.int64)
        pts = np.clip(pts, -(1 << 28), 1 << 28).astype(np.int32)  # keep far-off vertices in int range
        cv2.fillConvexPoly(img, pts, tuple(int(v) for v in colour), cv2.LINE_AA, _SHIFT)

    def render(self, pose: tuple[float, float, float], pan_rad: float = 0.0, tilt_rad: float = 0.0,
               frame_index: int = 0) -> np.ndarray:
        """One (H, W, 3) uint8 BGR frame seen from `pose` = (x_m, y_m, theta_rad) with the head angles.

        Deterministic: the same arguments (and `frame_index`, which varies the noise from frame
        to frame) give the same image.
        """
        return self.render_with_truth(pose, pan_rad, tilt_rad, frame_index)[0]

    def render_with_truth(self, pose: tuple[float, float, float], pan_rad: float = 0.0,
                          tilt_rad: float = 0.0, frame_index: int = 0
                          ) -> tuple[np.ndarray, list[LandmarkTruth]]:
        """The frame and, for each landmark in front of the camera, what was drawn of it."""
        rng = np.random.default_rng([self.seed, int(frame_index) & 0xFFFFFFFF])
        fx = self.effects
        width, height = self.model.size_px
        img = np.empty((height, width, 3), dtype=np.uint8)
        img[:] = _SKY_BGR
        for quad, colour in self._room:
            poly = self._project_quad(quad, pose, pan_rad, tilt_rad)
            if poly is not None:
                self._fill(img, poly, colour)

        drawn = self._visible_landmarks(pose, pan_rad, tilt_rad)
        boxes = [box for _, _, box, _ in drawn]
        for _ in range(fx.distractors):
            self._draw_distractor(img, rng, boxes)

        truths = []
        for lm, polys, box, corners in drawn:  # far to near: nearer landmarks paint over farther ones
            self._draw_exact(img, polys)
            occluded = bool(fx.occlusion_prob > 0 and rng.random() < fx.occlusion_prob)
            if occluded:
                self._draw_occluder(img, rng, corners)
            inside = (box[0] >= 1 and box[1] >= 1 and box[0] + box[2] <= width - 1
                      and box[1] + box[3] <= height - 1)
            truths.append(LandmarkTruth(lm, box, inside and not occluded, occluded, corners))
        truths = self._mark_overlaps(truths)

        out: np.ndarray = img.astype(np.float32)
        if fx.gain != 1.0:
            out *= fx.gain
        if fx.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), fx.blur_sigma_px)
        if fx.noise_sigma > 0:
            out += fx.noise_sigma * rng.standard_normal(out.shape, dtype=np.float32)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8), truths

    def _visible_landmarks(self, pose, pan_rad: float, tilt_rad: float):
        """[(landmark, [(pixel polygon, colour)], box, (4K, 2) corners)] facing the camera, far first."""
        _, centre_robot = self.model.camera_pose(pan_rad, tilt_rad)
        x, y, theta = pose
        c, s = math.cos(theta), math.sin(theta)
        cam_world = np.array([x + c * centre_robot[0] - s * centre_robot[1],
                              y + s * centre_robot[0] + c * centre_robot[1]])
        found = []
        for lm in self.world.landmarks:
            to_cam = cam_world - np.array([lm.x_m, lm.y_m])
            if to_cam @ np.array([math.cos(lm.facing_rad), math.sin(lm.facing_rad)]) <= 0:
                continue  # seen from behind
            polys = []
            for quad, colour in self._quads[lm.landmark_id]:
                poly = self._project_quad(quad, pose, pan_rad, tilt_rad)
                if poly is None:
                    break  # a primitive wholly behind the camera: the landmark is not in view
                polys.append((poly, colour))
            else:
                corners = np.concatenate([p for p, _ in polys])
                lo, hi = np.floor(corners.min(axis=0)), np.ceil(corners.max(axis=0))
                if hi[0] < 0 or hi[1] < 0 or lo[0] >= self.model.size_px[0] or lo[1] >= self.model.size_px[1]:
                    continue
                box = (int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1]))
                found.append((float(to_cam @ to_cam), lm, polys, box, corners))
        found.sort(key=lambda item: -item[0])
        return [item[1:] for item in found]

    @staticmethod
    def _mark_overlaps(truths: list[LandmarkTruth]) -> list[LandmarkTruth]:
        """Landmarks whose boxes overlap or nearly touch (closer than half the larger box height)
        are not fully visible: neither can be told apart from the other's primitives."""
        out = []
        for i, t in enumerate(truths):
            x, y, w, h = t.box_px
            crowded = False
            for j, (u, v, a, b) in enumerate(o.box_px for o in truths):
                m = 0.5 * max(h, b)
                if j != i and x - m < u + a and u < x + w + m and y - m < v + b and v < y + h + m:
                    crowded = True
            out.append(LandmarkTruth(t.landmark, t.box_px, t.fully_visible and not crowded, t.occluded,
                                     t.corners_px))
        return out

    def _draw_occluder(self, img: np.ndarray, rng: np.random.Generator, corners: np.ndarray) -> None:
        """A grey bar in front of part of the landmark, from its left or right side, full height."""
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        cover = rng.uniform(*self.effects.occlusion_frac) * (hi[0] - lo[0])
        margin = 0.2 * (hi[1] - lo[1]) + 2
        x_a, x_b = (lo[0] - margin, lo[0] + cover) if rng.random() < 0.5 else (hi[0] - cover, hi[0] + margin)
        bar = np.array([[x_a, lo[1] - margin], [x_b, lo[1] - margin], [x_b, hi[1] + margin],
                        [x_a, hi[1] + margin]])
        self._fill(img, bar, _OCCLUDER_BGR)

    def _draw_distractor(self, img: np.ndarray, rng: np.random.Generator, keep_out) -> None:
        """One single-colour object (ball, ellipse or patch) clear of every landmark's box."""
        height, width = img.shape[:2]
        colour = self.palette.classes[rng.integers(len(self.palette.classes))].bgr
        size = rng.uniform(*self.effects.distractor_size_px)
        for _ in range(20):  # rejection sampling of a free spot; give up quietly in a crowded frame
            cx, cy = rng.uniform(0, width), rng.uniform(0, height)
            r = size / 2
            if all(cx + r < x - m or cx - r > x + w + m or cy + r < y - m or cy - r > y + h + m
                   for x, y, w, h in keep_out for m in (0.5 * h + 2,)):
                break
        else:
            return
        centre = (round(cx * 16), round(cy * 16))
        kind = rng.integers(3)
        if kind == 0:  # a ball
            cv2.circle(img, centre, max(16, round(r * 16)), colour, -1, cv2.LINE_AA, _SHIFT)
        elif kind == 1:  # an elongated object at any angle
            axes = (max(16, round(r * 16)), max(16, round(r * rng.uniform(0.15, 0.6) * 16)))
            cv2.ellipse(img, centre, axes, rng.uniform(0, 180), 0, 360, colour, -1, cv2.LINE_AA, _SHIFT)
        else:  # a rectangular patch, tilted
            corners = cv2.boxPoints(((cx, cy), (size, size * rng.uniform(0.3, 1.0)), rng.uniform(0, 90)))
            self._fill(img, corners.astype(float), colour)
