"""Operating points fitted by `envid calibrate`'s own code for the test databases (cached per
database content: the same maps, robot and seed give the same point)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from agent.method.identify import IdentifyParams
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import load_robot_profile
from agent.offline.calibration import calibrate
from agent.runtime.envdb import EnvDatabase
from agent.runtime.operating_point import OperatingPoint
from agent.runtime.settings import load_agent_config

VISITS = 12
TARGET_FA = 0.02


_FITTED: dict[tuple, OperatingPoint] = {}


def operating_point(entries: Sequence[tuple[int, LandmarkMap]], robot: str, revision: int = 0) -> OperatingPoint:
    key = (robot, *((k, m.name, m.ids, m.means_m.tobytes(), m.covs_m2.tobytes()) for k, m in entries))
    if key not in _FITTED:
        config = load_agent_config()
        _FITTED[key] = calibrate(list(entries), load_robot_profile(robot), config.mapping, config.identify,
                                 VISITS, TARGET_FA, seed=0, revision=0)
    return replace(_FITTED[key], revision=revision)


def calibrate_database(db: EnvDatabase, robot: str) -> OperatingPoint:
    """Fit and store the database's operating point, as `envid calibrate` would."""
    point = operating_point(db.maps(), robot, db.revision)
    db.store_operating_point(point)
    return point


def calibrated_params(entries: Sequence[tuple[int, LandmarkMap]], robot: str) -> IdentifyParams:
    return operating_point(entries, robot).apply(load_agent_config().identify)[0]
