"""Seeded rendered scenes with ground truth, shared by the vision test modules."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from drivers.emulator.camera import EmulatedCamera, LandmarkTruth, RenderEffects

ROBOTS = ("aibo", "sdr4x", "rover")
PROFILES = {name: load_robot_profile(name) for name in ROBOTS}
PALETTES = {name: load_palette(robot=name) for name in ROBOTS}


@dataclass
class Scene:
    robot: str
    image: np.ndarray
    pan_rad: float
    tilt_rad: float
    truths: list[LandmarkTruth]
    # truth range (m) and bearing (rad) in the robot frame, by landmark id
    polar: dict[str, tuple[float, float]]


def random_code(rng: np.random.Generator, letters: str, k: int = 3) -> str:
    return "".join(rng.choice(list(letters), size=k, replace=False))


def blending_code(rng: np.random.Generator, letters: str, blends: dict[tuple[int, int], int]) -> str:
    """A 3-letter code with two neighbours whose boundary blends into a third palette colour
    (blue beside green leaves a strip of cyan), the third letter none of those three."""
    (a, b), c = list(blends.items())[int(rng.integers(len(blends)))]
    pair = letters[a - 1] + letters[b - 1]
    other = rng.choice([x for x in letters if x not in (pair[0], pair[1], letters[c - 1])])
    return pair + other if rng.random() < 0.5 else other + pair


def landmark_scene(seed: int, robot: str, n_landmarks: int = 2, effects: RenderEffects | None = None,
                   range_m: tuple[float, float] = (0.5, 4.0), max_slant_deg: float = 45.0,
                   first_code: str | None = None, jpeg: bool = False) -> Scene:
    """A robot at the origin facing +x; landmarks 0.5-4 m away within ±60° of its heading.

    The head pans towards the first landmark (anywhere in the field of view) and tilts to its
    height; the others stand nearby in the same direction. Effects are drawn at random
    unless given. first_code: the first landmark's id (else drawn); jpeg: the frame goes through
    JPEG at a quality drawn in 60-95, as frames over the link do (its chroma subsampling bleeds
    colour across boundaries).
    """
    rng = np.random.default_rng(seed)
    profile, palette = PROFILES[robot], PALETTES[robot]
    cam = profile.camera
    hfov = 2 * math.atan(cam.width_px / 2 / cam.fx_px)
    vfov = 2 * math.atan(cam.height_px / 2 / cam.fy_px)
    head = profile.head
    camera_height = head.neck_height_m + head.camera_offset_m[2]
    bearing0 = rng.uniform(-math.radians(60), math.radians(60))
    landmarks, used = [], set()
    for i in range(n_landmarks):
        r = rng.uniform(*range_m)
        b = bearing0 if i == 0 else bearing0 + rng.uniform(-0.5, 0.5) * hfov
        code = first_code if i == 0 and first_code else random_code(rng, palette.letters)
        while code in used:
            code = random_code(rng, palette.letters)
        used.add(code)
        height = palette.layout.mount_height_m
        if height is None:
            height = rng.uniform(0.1, 0.6)
        facing = b + math.pi + math.radians(rng.uniform(-max_slant_deg, max_slant_deg))
        landmarks.append(WorldLandmark(code, r * math.cos(b), r * math.sin(b), facing, height))
    world = World("scene", robot, (-6.0, -6.0, 6.0, 6.0), (0.0, 0.0, 0.0), tuple(landmarks))
    first = landmarks[0]
    r0 = math.hypot(first.x_m, first.y_m)
    half_width = math.atan(1.6 * palette.layout.width_m / max(r0 - 0.15, 0.2))
    spread = max(hfov / 2 - half_width - 0.05, 0.0)
    pan = bearing0 + rng.uniform(-spread, spread)
    elevation = math.atan2(camera_height - first.height_m, r0)
    tilt = elevation + rng.uniform(-0.25, 0.25) * vfov
    if effects is None:
        effects = RenderEffects(
            noise_sigma=rng.uniform(0.0, 6.0), blur_sigma_px=rng.uniform(0.0, 1.0),
            gain=rng.uniform(0.6, 1.4), occlusion_prob=0.1, distractors=int(rng.integers(0, 5)))
    camera = EmulatedCamera(world, profile, palette, effects, seed=seed)
    image, truths = camera.render_with_truth((0.0, 0.0, 0.0), pan, tilt, frame_index=seed)
    if jpeg:
        _, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 96))])
        image = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
    polar = {lm.landmark_id: (math.hypot(lm.x_m, lm.y_m), math.atan2(lm.y_m, lm.x_m)) for lm in landmarks}
    return Scene(robot, image, pan, tilt, truths, polar)


def distractor_scene(seed: int, robot: str) -> Scene:
    """No landmark at all, only distractor objects in the palette's colours."""
    rng = np.random.default_rng(seed)
    world = World("empty", robot, (-3.0, -3.0, 3.0, 3.0), (0.0, 0.0, 0.0), ())
    effects = RenderEffects(noise_sigma=rng.uniform(0.0, 6.0), blur_sigma_px=rng.uniform(0.0, 1.0),
                            gain=rng.uniform(0.6, 1.4), distractors=int(rng.integers(6, 14)))
    camera = EmulatedCamera(world, PROFILES[robot], PALETTES[robot], effects, seed=seed)
    pan, tilt = rng.uniform(-1.0, 1.0), rng.uniform(-0.1, 0.3)
    return Scene(robot, camera.render((0.0, 0.0, rng.uniform(-3, 3)), pan, tilt, seed), pan, tilt, [], {})
