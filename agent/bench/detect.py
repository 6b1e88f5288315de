"""Benchmark `detect_ms`: median milliseconds per frame of the landmark detector, one thread.

Keys "WxH" give the wall time, "cpu_ms" the CPU time (process_time) per resolution, measured in a
second pass.

Frames are rendered by the emulator's camera: four landmarks in view 1.8-2.6 m away, with
sensor noise and blur, at the three profile resolutions (AIBO-like 176×144, SDR-4X-like
320×240, rover 640×480).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import cv2
import numpy as np

from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from drivers.emulator.camera import EmulatedCamera, RenderEffects

RESOLUTIONS = {"176x144": "aibo", "320x240": "sdr4x", "640x480": "rover"}
N_FRAMES = 6
REPEATS = 25


def bench_frames(robot: str, n_frames: int = N_FRAMES) -> list[tuple[np.ndarray, float, float]]:
    """(image, pan_rad, tilt_rad) frames of `robot`'s camera with four landmarks in view."""
    profile, palette = load_robot_profile(robot), load_palette(robot=robot)
    camera_height = profile.head.neck_height_m + profile.head.camera_offset_m[2]
    height = palette.layout.mount_height_m if palette.layout.mount_height_m is not None else 0.3
    frames = []
    for i in range(n_frames):
        rng = np.random.default_rng(i)
        codes = ("RGB", "YMC", "BRG", "CYM")
        landmarks = []
        for code, bearing_deg in zip(codes, (-18.0, -6.0, 6.0, 18.0), strict=True):
            b = math.radians(bearing_deg + rng.uniform(-1.0, 1.0))
            r = rng.uniform(1.8, 2.6)
            landmarks.append(WorldLandmark(code, r * math.cos(b), r * math.sin(b),
                                           b + math.pi + rng.uniform(-0.3, 0.3), height))
        world = World("bench", robot, (-4.0, -4.0, 4.0, 4.0), (0.0, 0.0, 0.0), tuple(landmarks))
        effects = RenderEffects(noise_sigma=3.0, blur_sigma_px=0.6, gain=rng.uniform(0.8, 1.2), distractors=2)
        tilt = math.atan2(camera_height - height, 2.0)
        image = EmulatedCamera(world, profile, palette, effects, seed=i).render((0.0, 0.0, 0.0), 0.0, tilt, i)
        frames.append((image, 0.0, tilt))
    return frames


def median_ms(detect: Callable[[np.ndarray, float, float], list],
              frames: list[tuple[np.ndarray, float, float]], repeats: int = REPEATS,
              clock_s: Callable[[], float] = time.perf_counter) -> float:
    """Median time of one `detect(image, pan, tilt)` call over frames × repeats, ms, one thread, on
    `clock_s` (wall by default; time.process_time for CPU)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        times = []
        for image, pan, tilt in frames:
            detect(image, pan, tilt)  # warm caches
            for _ in range(repeats):
                start = clock_s()
                detect(image, pan, tilt)
                times.append(clock_s() - start)
    finally:
        cv2.setNumThreads(threads)
    return round(float(np.median(times)) * 1e3, 4)


def timings(detector_class: type[LandmarkDetector]) -> dict[str, object]:
    """Median wall ms per frame of `detector_class` at each benchmark resolution, and "cpu_ms": the CPU ms."""
    out: dict[str, object] = {}
    cpu_ms = {}
    for key, robot in RESOLUTIONS.items():
        detector = detector_class(load_robot_profile(robot), load_palette(robot=robot))
        frames = bench_frames(robot)
        out[key] = median_ms(detector.detect, frames)
        cpu_ms[key] = median_ms(detector.detect, frames, clock_s=time.process_time)
    out["cpu_ms"] = cpu_ms
    return out


def run() -> dict[str, object]:
    return timings(LandmarkDetector)
