"""Exploration control of the emulated robot (paper Fig. 1: it ends with "finished").

Two behaviours give a velocity command (v_m_s, w_rad_s) from the robot's TRUE pose (the
emulator plays a robot that knows where to walk; the agent never sees this pose):

- `WaypointExplorer`: walk the world's scripted `waypoints_m` in order; finished at the last.
- `LandmarkExplorer`: "visit each landmark until all have been seen": walk to a viewpoint
  in front of the nearest landmark seen but not yet visited, face it until it has been seen
  `min_sightings` more times from there, and search (walk the waypoints) while none is
  pending; finished when every landmark has been visited.

Sightings are counted by the caller (`record(visible_mask, pose)`, once per camera frame) from
the emulator's own visibility geometry (`drivers.emulator.sensors.Visibility`).
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.angles import wrap_angle
from agent.models.robot_profile import Locomotion
from agent.models.world import World
from drivers.emulator.robot import Pose

_ARRIVED_M = 0.08
_TURN_IN_PLACE_RAD = math.radians(35.0)
_HEADING_GAIN = 2.0


def drive_towards(pose: Pose, target_xy: tuple[float, float], loco: Locomotion) -> tuple[float, float]:
    """Turn-then-go controller: rotate in place while the heading error is large, else walk
    with speed scaled by cos(error) and a proportional heading correction."""
    dx, dy = target_xy[0] - pose[0], target_xy[1] - pose[1]
    dist_m = math.hypot(dx, dy)
    error = wrap_angle(math.atan2(dy, dx) - pose[2])
    w = float(np.clip(_HEADING_GAIN * error, -loco.max_turn_rad_s, loco.max_turn_rad_s))
    if abs(error) > _TURN_IN_PLACE_RAD:
        return 0.0, w
    # Slow down on arrival so the last step does not overshoot the target.
    v = min(loco.max_speed_m_s, 1.5 * dist_m) * math.cos(error)
    return v, w


def turn_towards(pose: Pose, target_xy: tuple[float, float], loco: Locomotion) -> tuple[float, float]:
    error = wrap_angle(math.atan2(target_xy[1] - pose[1], target_xy[0] - pose[0]) - pose[2])
    return 0.0, float(np.clip(_HEADING_GAIN * error, -loco.max_turn_rad_s, loco.max_turn_rad_s))


class _Explorer:
    """Sighting bookkeeping shared by both behaviours."""

    def __init__(self, world: World, loco: Locomotion):
        self.world = world
        self.loco = loco
        self.sightings = np.zeros(len(world.landmarks), dtype=int)
        self.finished = False

    def record(self, visible: np.ndarray, pose: Pose) -> None:
        """Count one camera frame's visibility mask, shape (n_landmarks,) bool, seen from pose."""
        self.sightings += visible.astype(int)

    @property
    def landmarks_seen(self) -> int:
        """Distinct landmarks seen at least once."""
        return int(np.count_nonzero(self.sightings))


class WaypointExplorer(_Explorer):
    """Walk the scripted waypoints in order, then stop (finished)."""

    def __init__(self, world: World, loco: Locomotion):
        super().__init__(world, loco)
        self.next_index = 0
        self.finished = not world.waypoints_m

    def command(self, pose: Pose) -> tuple[float, float]:
        while not self.finished:
            target = self.world.waypoints_m[self.next_index]
            if math.hypot(target[0] - pose[0], target[1] - pose[1]) > _ARRIVED_M:
                return drive_towards(pose, target, self.loco)
            self.next_index += 1
            self.finished = self.next_index >= len(self.world.waypoints_m)
        return 0.0, 0.0


class LandmarkExplorer(_Explorer):
    """Visit each landmark until all have been seen (the paper's autonomous exploration).

    It starts by turning once on the spot (look_around_rad, at the profile's turn rate) so
    the scanning head sweeps the whole room. Then, like a robot that knows only what it has
    seen, it targets the nearest landmark that was seen but not yet visited; with none
    pending it searches (walks the world's waypoints in
    a loop, or turns on the spot if there are none). A landmark is visited when the robot
    stood at its viewpoint, standoff_m in front of its face and margin_m inside the floor
    rectangle, and saw it there `min_sightings` more times; seeing it that often from within
    near_m of it on the way counts as a visit too. Finished when all are visited.
    """

    def __init__(self, world: World, loco: Locomotion, min_sightings: int = 5,
                 standoff_m: float = 0.7, margin_m: float = 0.25, look_around_rad: float = 2.0 * math.pi,
                 near_m: float = 0.9):
        super().__init__(world, loco)
        self.min_sightings = min_sightings
        self.near_m = near_m
        self.near_sightings = np.zeros(len(world.landmarks), dtype=int)
        self._look_left_rad = look_around_rad
        self._last_heading: float | None = None
        x_min, y_min, x_max, y_max = world.bounds_m
        mx = min(margin_m, (x_max - x_min) / 2.0)
        my = min(margin_m, (y_max - y_min) / 2.0)
        xy = self._xy_m = world.positions_m()
        facing = np.array([lm.facing_rad for lm in world.landmarks], dtype=float).reshape(-1)
        front = xy + standoff_m * np.column_stack([np.cos(facing), np.sin(facing)])
        self.viewpoints_m = np.column_stack([np.clip(front[:, 0], x_min + mx, x_max - mx),
                                             np.clip(front[:, 1], y_min + my, y_max - my)])
        self.visited = np.zeros(len(world.landmarks), dtype=bool)
        self.target: int | None = None
        self._arrival_sightings: int | None = None
        self._search_index = 0
        self.finished = len(world.landmarks) == 0

    def record(self, visible: np.ndarray, pose: Pose) -> None:
        super().record(visible, pose)
        near = np.hypot(*(self._xy_m - pose[:2]).T) <= self.near_m
        self.near_sightings += (visible & near).astype(int)
        self.visited |= self.near_sightings >= self.min_sightings

    def command(self, pose: Pose) -> tuple[float, float]:
        if self.target is not None and self.visited[self.target]:
            self.target = None  # visited on the way
        self.finished = self.finished or bool(self.visited.all())
        if self.finished:
            return 0.0, 0.0
        if self._look_left_rad > 0.0:
            if self._last_heading is not None:
                self._look_left_rad -= abs(wrap_angle(pose[2] - self._last_heading))
            self._last_heading = pose[2]
            if self._look_left_rad > 0.0:
                return 0.0, self.loco.max_turn_rad_s
        if self.target is None:
            pending = np.flatnonzero((self.sightings > 0) & ~self.visited)
            if pending.size == 0:
                return self._search(pose)
            dist = np.hypot(*(self.viewpoints_m[pending] - pose[:2]).T)
            self.target = int(pending[np.argmin(dist)])
            self._arrival_sightings = None
        view = tuple(self.viewpoints_m[self.target])
        if self._arrival_sightings is None:
            if math.hypot(view[0] - pose[0], view[1] - pose[1]) > _ARRIVED_M:
                return drive_towards(pose, view, self.loco)
            self._arrival_sightings = int(self.sightings[self.target])
        if self.sightings[self.target] - self._arrival_sightings >= self.min_sightings:
            self.visited[self.target] = True
            self.target = None
            self.finished = bool(self.visited.all())
            return 0.0, 0.0
        lm = self.world.landmarks[self.target]
        return turn_towards(pose, (lm.x_m, lm.y_m), self.loco)

    def _search(self, pose: Pose) -> tuple[float, float]:
        waypoints = self.world.waypoints_m
        if not waypoints:
            return 0.0, self.loco.max_turn_rad_s / 2.0
        target = waypoints[self._search_index % len(waypoints)]
        if math.hypot(target[0] - pose[0], target[1] - pose[1]) <= _ARRIVED_M:
            self._search_index += 1
        return drive_towards(pose, target, self.loco)
