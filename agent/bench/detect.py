"""Benchmark `detect_ms`: median milliseconds per frame of the landmark detector, one thread.

Keys "WxH" give the wall time, "cpu_ms" the CPU time (process_time) of the same calls, per
resolution; "cvtcolor_cpu_ms" the CPU time of one OpenCV colour conversion (BGR to HSV) of the
same frames, timed in the same turns: the floor of any colour detector, and a same-run yardstick
of this machine's speed for pixel work. The resolutions are timed in turns, after a warm-up, and
the median of the rounds is reported (`timings`): a burst of load on a shared machine, or a first
call's costs, no longer land on one resolution.

Frames are rendered by the emulator's camera: four landmarks in view 1.8-2.6 m away, with
sensor noise and blur, at the three profile resolutions (AIBO-like 176×144, SDR-4X-like
320×240, rover 640×480).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import cv2
import numpy as np

from agent.bench.timing import interleaved_timings, one_opencv_thread
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from drivers.emulator.camera import EmulatedCamera, RenderEffects

RESOLUTIONS = {"176x144": "aibo", "320x240": "sdr4x", "640x480": "rover"}
N_FRAMES = 6
REPEATS = 41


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


def detect_all(detect: Callable[[np.ndarray, float, float], list],
               frames: list[tuple[np.ndarray, float, float]]) -> None:
    """One `detect(image, pan, tilt)` call per frame: the call the benchmark times."""
    for image, pan, tilt in frames:
        detect(image, pan, tilt)


def convert_all(frames: list[tuple[np.ndarray, float, float]]) -> None:
    """One BGR-to-HSV conversion per frame: the yardstick beside the detector."""
    for image, _, _ in frames:
        cv2.cvtColor(image, cv2.COLOR_BGR2HSV)


def timings(detector_class: type[LandmarkDetector]) -> dict[str, object]:
    """Per resolution "WxH": the median wall ms per frame of `detector_class`, "cpu_ms": the CPU
    ms of the same calls, and "cvtcolor_cpu_ms": that of a colour conversion of each frame. One
    round detects each resolution's frames once and converts them once, the resolutions taking
    turns (agent.bench.timing.interleaved_timings), after one untimed round; the figure is the
    median over REPEATS rounds of a round's mean per frame, on one OpenCV thread."""
    runs = {}
    n_frames = {}
    for key, robot in RESOLUTIONS.items():
        frames = bench_frames(robot)
        runs[key] = functools.partial(detect_all, detector_class(load_robot_profile(robot),
                                                                 load_palette(robot=robot)).detect, frames)
        runs[f"{key} cvtColor"] = functools.partial(convert_all, frames)
        n_frames[key] = len(frames)
    with one_opencv_thread():
        timed = interleaved_timings(runs, REPEATS, warmup=1)
    out: dict[str, object] = {key: round(timed[key].wall_ms / n, 4) for key, n in n_frames.items()}
    out["cpu_ms"] = {key: round(timed[key].cpu_ms / n, 4) for key, n in n_frames.items()}
    out["cvtcolor_cpu_ms"] = {key: round(timed[f"{key} cvtColor"].cpu_ms / n, 4) for key, n in n_frames.items()}
    return out


def run() -> dict[str, object]:
    return timings(LandmarkDetector)
