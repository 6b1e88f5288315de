"""What an emulator run is made of: the settings of every part, read from YAML or flags.

An `EmulatorConfig` is plain, frozen data. `load_emulator_config(path)` reads the YAML
format described in configs/README.md ("Emulator"); every key is optional and validated
(errors name the file and the key). The command line overrides single fields with
`dataclasses.replace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agent.config_files import Section, load_yaml
from drivers.emulator.camera import RenderEffects
from drivers.emulator.frame_faults import FrameFaults
from drivers.emulator.odometry_faults import OdometryFaults
from drivers.emulator.sensors import SensorModel
from drivers.faults import FaultSpec

Mode = Literal["frames", "observations"]
ExplorationKind = Literal["landmarks", "waypoints"]
MODES: tuple[Mode, ...] = ("frames", "observations")
EXPLORATIONS: tuple[ExplorationKind, ...] = ("landmarks", "waypoints")


@dataclass(frozen=True)
class EmulatorConfig:
    """Every setting of one emulator run (defaults give a clean, autonomous run).

    mode: "frames" sends JPEG camera frames, "observations" sends smart-camera landmark
    observations. exploration: "landmarks" (visit each landmark until all are seen) or
    "waypoints" (the world's script). Rates in Hz; odometry_rate_hz 0 means the profile's
    (it is also the tick of the main loop), head_rate_hz 0 the odometry rate.
    """

    seed: int = 0
    mode: Mode = "frames"
    exploration: ExplorationKind = "landmarks"
    min_sightings: int = 5
    heartbeat_hz: float = 1.0
    status_hz: float = 1.0
    odometry_rate_hz: float = 0.0
    head_rate_hz: float = 0.0
    jpeg_quality: int = 85
    pan_speed_rad_s: float = 0.8
    view_range_m: float = 1.0
    body_radius_m: float = 0.15
    exploration_timeout_s: float = 600.0
    system_id: int = 1
    reboot_at_s: float | None = None  # a firmware reboot this far into the run (None: never)
    sensor: SensorModel = field(default_factory=SensorModel)
    frame_faults: FrameFaults = field(default_factory=FrameFaults)
    link_faults: FaultSpec = field(default_factory=FaultSpec)
    render: RenderEffects = field(default_factory=RenderEffects)
    odometry_faults: OdometryFaults = field(default_factory=OdometryFaults)


def _outages(s: Section) -> tuple[tuple[float, float], ...]:
    windows = []
    for i, item in enumerate(s.raw("outages_s", [])):
        ok = (isinstance(item, list) and len(item) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item))
        if not ok or not 0.0 <= item[0] < item[1]:
            raise s.error(f"outages_s[{i}]", "expected [start_s, end_s] with 0 <= start < end")
        windows.append((float(item[0]), float(item[1])))
    return tuple(windows)


def _radians(s: Section, key_deg: str, default_rad: float, *, min: float | None = None,
             max: float | None = None, positive: bool = False) -> float:
    """An angle given in degrees under key_deg, in radians (the default exactly when absent)."""
    if not s.has(key_deg):
        return default_rad
    return math.radians(s.float(key_deg, min=min, max=max, positive=positive))


def load_odometry_faults(s: Section) -> OdometryFaults:
    """The `odometry_faults` keys of a section (configs/README.md, "Emulator"); angles in degrees."""
    base = OdometryFaults()
    return OdometryFaults(
        noise_scale=s.float("noise_scale", base.noise_scale, min=0.0),
        scale_bias_sigma=s.float("scale_bias_sigma", base.scale_bias_sigma, min=0.0),
        scale_drift_per_sqrt_min=s.float("scale_drift_per_sqrt_min", base.scale_drift_per_sqrt_min,
                                         min=0.0),
        heading_bias_sigma_rad_s=_radians(s, "heading_bias_sigma_deg_s", base.heading_bias_sigma_rad_s,
                                          min=0.0),
        heading_drift_rad_s_per_sqrt_min=_radians(s, "heading_drift_deg_s_per_sqrt_min",
                                                  base.heading_drift_rad_s_per_sqrt_min, min=0.0),
        slips_per_min=s.float("slips_per_min", base.slips_per_min, min=0.0),
        slip_duration_s=s.float("slip_duration_s", base.slip_duration_s, positive=True),
        slip_loss=s.float("slip_loss", base.slip_loss, min=0.0, max=1.0),
        slip_yaw_rad_s=_radians(s, "slip_yaw_deg_s", base.slip_yaw_rad_s, min=0.0),
    )


def load_emulator_config(path: str | Path) -> EmulatorConfig:
    """Read an emulator config file; every key optional, unknown keys rejected."""
    top = Section(load_yaml(path) or {}, str(path))
    base = EmulatorConfig()
    sensor_s = top.section("sensor", {})
    d_sensor = base.sensor
    sensor = SensorModel(
        sensor_s.float("min_range_m", d_sensor.min_range_m, min=0.0),
        sensor_s.float("max_range_m", d_sensor.max_range_m, positive=True),
        _radians(sensor_s, "max_view_angle_deg", d_sensor.max_view_angle_rad, min=0.0, max=90.0),
        sensor_s.float("border_px", d_sensor.border_px, min=0.0),
        sensor_s.float("range_sigma_frac", d_sensor.range_sigma_frac, min=0.0),
        sensor_s.float("range_sigma_floor_m", d_sensor.range_sigma_floor_m, positive=True),
        _radians(sensor_s, "bearing_sigma_deg", d_sensor.bearing_sigma_rad, positive=True),
        _radians(sensor_s, "facing_sigma_deg", d_sensor.facing_sigma_rad, min=0.0, max=90.0),
        _radians(sensor_s, "facing_sigma_max_deg", d_sensor.facing_sigma_max_rad, positive=True, max=180.0),
    )
    sensor_s.done()
    if sensor.min_range_m >= sensor.max_range_m:
        raise sensor_s.error("min_range_m", "expected less than max_range_m")
    ff_s = top.section("frame_faults", {})
    frame_faults = FrameFaults(ff_s.float("drop_pct", 0.0, min=0.0, max=100.0),
                               ff_s.float("corrupt_pct", 0.0, min=0.0, max=100.0),
                               ff_s.float("corrupt_span", 0.2, positive=True, max=1.0))
    ff_s.done()
    lf_s = top.section("link_faults", {})
    link_faults = FaultSpec(lf_s.float("byte_loss_pct", 0.0, min=0.0, max=100.0),
                            lf_s.float("corrupt_pct", 0.0, min=0.0, max=100.0),
                            lf_s.float("latency_ms", 0.0, min=0.0) / 1e3,
                            lf_s.float("jitter_ms", 0.0, min=0.0) / 1e3, _outages(lf_s),
                            lf_s.int("loss_burst_bytes", 1, min=1, max=65536))
    lf_s.done()
    r_s = top.section("render", {})
    render = RenderEffects(noise_sigma=r_s.float("noise_sigma", 0.0, min=0.0),
                           blur_sigma_px=r_s.float("blur_sigma_px", 0.0, min=0.0),
                           gain=r_s.float("gain", 1.0, positive=True),
                           occlusion_prob=r_s.float("occlusion_prob", 0.0, min=0.0, max=1.0),
                           distractors=r_s.int("distractors", 0, min=0, max=100))
    r_s.done()
    of_s = top.section("odometry_faults", {})
    odometry_faults = load_odometry_faults(of_s)
    of_s.done()
    config = EmulatorConfig(
        seed=top.int("seed", base.seed, min=0),
        mode=top.choice("mode", MODES, base.mode),
        exploration=top.choice("exploration", EXPLORATIONS, base.exploration),
        min_sightings=top.int("min_sightings", base.min_sightings, min=1),
        heartbeat_hz=top.float("heartbeat_hz", base.heartbeat_hz, positive=True),
        status_hz=top.float("status_hz", base.status_hz, positive=True),
        odometry_rate_hz=top.float("odometry_rate_hz", base.odometry_rate_hz, min=0.0, max=1000.0),
        head_rate_hz=top.float("head_rate_hz", base.head_rate_hz, min=0.0),
        jpeg_quality=top.int("jpeg_quality", base.jpeg_quality, min=1, max=100),
        pan_speed_rad_s=_radians(top, "pan_speed_deg_s", base.pan_speed_rad_s, min=0.0),
        view_range_m=top.float("view_range_m", base.view_range_m, positive=True),
        body_radius_m=top.float("body_radius_m", base.body_radius_m, min=0.0),
        exploration_timeout_s=top.float("exploration_timeout_s", base.exploration_timeout_s, positive=True),
        system_id=top.int("system_id", base.system_id, min=1, max=255),
        reboot_at_s=top.float("reboot_at_s", positive=True) if top.has("reboot_at_s") else base.reboot_at_s,
        sensor=sensor, frame_faults=frame_faults, link_faults=link_faults, render=render,
        odometry_faults=odometry_faults,
    )
    top.done()
    return config
