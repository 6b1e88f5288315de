"""Benchmark `association_ms`: median ms of associating one frame of ambiguous observations.

The map holds 30 landmarks of two classes ("Y" and "B", alternating) on a 1 m grid (6 × 5 m,
σ 3–5 cm each) ahead of the robot, which has driven 1 m forth and back since it mapped them: its
pose is known to σ 7 cm and 12° (an odometry that loses 0.15 rad per metre). One frame has 6
observations, 3 of each class, of the six landmarks nearest, with range-bearing noise of 5 cm
and 2°. Two frames are timed, each the whole of `StochasticMap.associate` (the predicted
measurements, individual gates, and the search):
- "cpu_ms", "wall_ms": the frame seen from the robot's estimated heading turned by 10° (a pose
  error the gate allows), so that observations compete for landmarks and JCBB decides
  ("nodes": the hypotheses it examined);
- "nearest_neighbour": {"cpu_ms", "wall_ms"}: the frame seen before the drive, from the pose the
  landmarks were mapped from, where gated nearest neighbour decides.
Target (issue 15): at most 1 ms CPU for the first. BLAS runs on one thread (as in `ekf_step_ms`).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

from agent.bench.timing import one_thread_env

REPEATS = 200
GRID_M = (6, 5)  # landmarks along x and y, 1 m apart
HEADING_ERROR_RAD = math.radians(10.0)


def run() -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "agent.bench.association"], env=one_thread_env(), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def mapped(driven: bool = True):
    """A StochasticMap holding the benchmark's 30 landmarks (module docstring), robot at the origin
    after the drive forth and back (driven) or before it."""
    import numpy as np

    from agent.method.stochastic_map import MappingParams, StochasticMap
    from agent.models.robot_profile import MotionNoise
    from agent.types import Observation, OdometryDelta

    noise = MotionNoise(trans_per_m=0.05, rot_per_rad=0.05, rot_per_m=0.15, slip_per_m=0.05, floor_m=0.0,
                        floor_rad=0.0)
    smap = StochasticMap(noise, MappingParams(adapt_noise=False))
    R = np.diag([0.03**2, math.radians(0.5) ** 2])
    for k, (x, y) in enumerate(landmark_positions()):
        cls = _class(k)
        smap.add_instance(Observation(cls, math.hypot(x, y), math.atan2(y, x), R, 0, class_id=cls))
    if driven:
        smap.predict(OdometryDelta(1, 1.0, 0.0, 0.0, 1.0))  # the pose grows uncertain (σ ≈ 7 cm, 12°) ...
        smap.predict(OdometryDelta(2, -1.0, 0.0, 0.0, 1.0))  # ... and is back where it was
    return smap


def landmark_positions() -> list[tuple[float, float]]:
    """(x_m, y_m) of the 30 landmarks, ahead of the robot (+x), centred on its line of sight."""
    nx, ny = GRID_M
    return [(1.0 + i, j - (ny - 1) / 2) for i in range(nx) for j in range(ny)]


def _class(k: int) -> str:
    return "Y" if k % 2 else "B"


def frame(smap, heading_error_rad: float) -> list:
    """The benchmark's 6 observations of the landmarks nearest the robot, seen from its estimated
    pose turned by heading_error_rad, with seeded noise."""
    import numpy as np

    from agent.types import Observation

    rng = np.random.default_rng(3)
    R = np.diag([0.05**2, math.radians(2.0) ** 2])
    x, y, th = smap.robot_pose()
    th += heading_error_rad
    nearest = sorted(enumerate(landmark_positions()), key=lambda p: math.hypot(p[1][0] - x, p[1][1] - y))[:6]
    out = []
    for k, (lx, ly) in nearest:
        cls = _class(k)
        r = math.hypot(lx - x, ly - y) + rng.normal(scale=0.05)
        b = math.atan2(ly - y, lx - x) - th + rng.normal(scale=math.radians(2.0))
        out.append(Observation(cls, r, b, R, 3, class_id=cls))
    return out


def measure(repeats: int = REPEATS) -> dict[str, object]:
    """{"cpu_ms", "wall_ms", "nodes", "nearest_neighbour": {"cpu_ms", "wall_ms"}} (module docstring)."""
    from agent.bench.timing import interleaved_timings

    smap, before_drive = mapped(), mapped(driven=False)
    ambiguous, clear = frame(smap, HEADING_ERROR_RAD), frame(before_drive, 0.0)
    smap.associate(ambiguous)
    before_drive.associate(clear)
    nodes = smap.health().association["nodes"]
    if not (smap.health().association["joint_frames"] and before_drive.health().association["nearest_neighbour"]):
        raise RuntimeError("association_ms: the frames no longer take the paths they are to time")
    timings = interleaved_timings({"joint": lambda: smap.associate(ambiguous),
                                   "nearest": lambda: before_drive.associate(clear)}, repeats)
    joint, nearest = timings["joint"], timings["nearest"]
    return {"cpu_ms": round(joint.cpu_ms, 4), "wall_ms": round(joint.wall_ms, 4), "nodes": nodes,
            "nearest_neighbour": {"cpu_ms": round(nearest.cpu_ms, 4), "wall_ms": round(nearest.wall_ms, 4)}}


if __name__ == "__main__":
    print(json.dumps(measure()))
