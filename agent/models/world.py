"""Worlds: where landmarks stand in an environment (the emulator's world and a predefined map).

A world file (YAML, see configs/README.md) names the room's floor rectangle, the default
robot profile, a start pose, optional exploration waypoints, and the landmarks: id (the
colour code read left to right), position, the direction the landmark's face points, its
mounting height and, where landmarks look alike, its class (the colour code it shows; the id
then only names the instance, as `Y#2` or `beacon7`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.config_files import Section, load_yaml
from agent.errors import ConfigError
from agent.models.landmark_map import LandmarkMap


@dataclass(frozen=True)
class WorldLandmark:
    """One landmark: id, centre position (m), facing direction (rad, CCW from +x), centre height (m)
    and class_code, the colour code it shows ("" given: its id, a landmark told apart from all)."""

    landmark_id: str
    x_m: float
    y_m: float
    facing_rad: float
    height_m: float
    class_code: str = ""

    def __post_init__(self) -> None:
        if not self.class_code:
            object.__setattr__(self, "class_code", self.landmark_id)

    @property
    def ambiguous(self) -> bool:
        """Whether it shows a class code other than its id: a sensor cannot tell it by its looks alone."""
        return self.class_code != self.landmark_id


@dataclass(frozen=True)
class World:
    """An environment. bounds_m = (x_min, y_min, x_max, y_max) of the floor; walls stand on it."""

    name: str
    robot: str
    bounds_m: tuple[float, float, float, float]
    start_pose: tuple[float, float, float]
    landmarks: tuple[WorldLandmark, ...]
    waypoints_m: tuple[tuple[float, float], ...] = ()
    description: str = ""

    def positions_m(self) -> np.ndarray:
        """(n, 2) landmark positions, metres."""
        return np.array([[lm.x_m, lm.y_m] for lm in self.landmarks], dtype=float).reshape(-1, 2)

    def ids(self) -> tuple[str, ...]:
        return tuple(lm.landmark_id for lm in self.landmarks)

    def classes(self) -> tuple[str, ...]:
        """Each landmark's class code (its id where it is told apart from all)."""
        return tuple(lm.class_code for lm in self.landmarks)

    def facings_rad(self) -> np.ndarray:
        """(n,) the direction each landmark's face points, rad (CCW from +x)."""
        return np.array([lm.facing_rad for lm in self.landmarks], dtype=float)

    def as_map(self, sigma_m: float, name: str | None = None, facing_sd_rad: float | None = None) -> LandmarkMap:
        """The layout as a predefined map whose landmarks have covariance sigma_m² I and the
        world's ids and classes; with facing_sd_rad, each also has its facing, with variance
        facing_sd_rad² (else none is known)."""
        metadata = {"source": "world", "world": self.name, "sigma_m": sigma_m}
        if facing_sd_rad is None:
            return LandmarkMap.isotropic(self.ids(), self.positions_m(), sigma_m, name or self.name, metadata,
                                         classes=self.classes())
        return LandmarkMap.isotropic(self.ids(), self.positions_m(), sigma_m, name or self.name,
                                     {**metadata, "facing_sd_rad": facing_sd_rad},
                                     facing_rad=self.facings_rad(), facing_var_rad2=facing_sd_rad**2,
                                     classes=self.classes())


def load_world(path: str | Path) -> World:
    """Read and validate one world file; ConfigError names the file and key on any fault."""
    source = str(path)
    top = Section(load_yaml(path), source)
    name = top.str("name")
    robot = top.str("robot", "aibo")
    description = top.str("description", "")
    x_min, y_min, x_max, y_max = top.floats("bounds_m", 4)
    if x_min >= x_max or y_min >= y_max:
        raise top.error("bounds_m", "expected [x_min, y_min, x_max, y_max] with min < max")
    start = top.section("start_pose", {"x_m": 0.0, "y_m": 0.0, "theta_deg": 0.0})
    start_pose = (start.float("x_m"), start.float("y_m"), math.radians(start.float("theta_deg")))
    start.done()
    landmarks = []
    seen: set[str] = set()
    for item in top.sections("landmarks"):
        lid = item.str("id")
        if not lid or lid in seen:
            raise item.error("id", f"expected a unique, non-empty id; {lid!r} repeats or is empty")
        seen.add(lid)
        landmarks.append(WorldLandmark(
            lid, item.float("x_m"), item.float("y_m"),
            math.radians(item.float("facing_deg")), item.float("height_m", 0.1, min=0.0), _class_code(item, lid),
        ))
        item.done()
    waypoints = []
    for i, wp in enumerate(top.raw("waypoints_m", [])):
        if not (isinstance(wp, list) and len(wp) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in wp)):
            raise ConfigError(source, f"waypoints_m[{i}]", "expected [x_m, y_m]")
        waypoints.append((float(wp[0]), float(wp[1])))
    top.done()
    return World(name, robot, (x_min, y_min, x_max, y_max), start_pose, tuple(landmarks), tuple(waypoints),
                 description)


#: Longest class code of a landmark whose id differs from it: the emulator sends such a landmark
#: as `<class>#?` (drivers/emulator/sensors.py), which ENV_LANDMARK_OBSERVATION's id_code carries in 16.
MAX_SHARED_CLASS_CHARS = 14


def _class_code(item: Section, lid: str) -> str:
    """The `class` of a world landmark (default its id): printable ASCII the link carries."""
    code = item.str("class", lid)
    limit = 16 if code == lid else MAX_SHARED_CLASS_CHARS
    if not (0 < len(code) <= limit and code.isascii() and code.isprintable()):
        raise item.error("class", f"expected 1-{limit} printable ASCII characters (a colour code), got {code!r}")
    return code
