"""The agent's settings (configs/agent.yaml): the identify, mapping, intake, admission, loop,
console and limits sections.

The raw YAML data is kept beside the parsed sections so that `get KEY` and `set KEY VALUE` on
the console address keys by their dotted path (`identify.max_score`) and every change is
validated by the very parser that reads the file.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from agent.config_files import CONFIG_DIR, Section, load_yaml, parse_yaml
from agent.errors import ConfigError
from agent.method.identify import METHODS, IdentifyParams
from agent.method.landmark_admission import AdmissionParams
from agent.method.stochastic_map import MappingParams
from agent.models.bounds import InputLimits, limits_from
from agent.runtime.intake import IntakeParams


def identify_params_from(s: Section) -> IdentifyParams:
    d = IdentifyParams()
    p = IdentifyParams(
        method=s.choice("method", METHODS, d.method),
        n_min=s.int("n_min", d.n_min, min=1),
        min_landmarks=s.int("min_landmarks", d.min_landmarks, min=1),
        max_score=s.optional_float("max_score", d.max_score, positive=True),
        min_ratio=s.float("min_ratio", d.min_ratio, min=1.0),
        closed_form_sigma_m=s.float("closed_form_sigma_m", d.closed_form_sigma_m, positive=True),
        model_sigma_m=s.float("model_sigma_m", d.model_sigma_m, min=0.0),
        outlier_chi2=s.float("outlier_chi2", d.outlier_chi2, min=0.0),
        max_outlier_fraction=s.float("max_outlier_fraction", d.max_outlier_fraction, min=0.0, max=0.5),
        outlier_min_inliers=s.int("outlier_min_inliers", d.outlier_min_inliers, min=1),
        exact_below=s.int("exact_below", d.exact_below, min=0),
        ranking_size=s.int("ranking_size", d.ranking_size, min=2),
        change_probability=s.float("change_probability", d.change_probability, positive=True, max=0.5),
        twin_difference=s.float("twin_difference", d.twin_difference, positive=True, max=0.9),
        twin_prior=s.float("twin_prior", d.twin_prior, min=0.0),
        miss_probability=s.float("miss_probability", d.miss_probability, min=0.0, max=1.0),
        view_range_m=s.float("view_range_m", d.view_range_m, min=0.0),
        area_margin_m=s.float("area_margin_m", d.area_margin_m, min=0.0),
        new_place_prior=s.float("new_place_prior", d.new_place_prior, positive=True, max=0.999),
        temperature=s.float("temperature", d.temperature, positive=True, max=100.0),
        accept_posterior=s.float("accept_posterior", d.accept_posterior, min=0.5, max=1.0),
    )
    s.done()
    if p.min_landmarks < p.n_min:
        raise s.error("min_landmarks", f"expected a value >= n_min ({p.n_min})")
    return p


def load_identify_params(path: str | Path | None = None, **overrides) -> IdentifyParams:
    """The `identify` section of an agent config (default configs/agent.yaml), then overrides.

    Overrides whose value is None are ignored, so CLI options can be passed straight through.
    """
    path = Path(path) if path is not None else CONFIG_DIR / "agent.yaml"
    top = Section(load_yaml(path) or {}, str(path))
    params = identify_params_from(Section(top.data.get("identify", {}), str(path), "identify"))
    chosen = {k: v for k, v in overrides.items() if v is not None}
    if chosen.get("method", params.method) not in METHODS:
        raise ValueError(f"unknown method {chosen['method']!r}; expected one of {', '.join(METHODS)}")
    return replace(params, **chosen)


def config_identify_keys(path: str | Path | None = None) -> tuple[str, ...]:
    """The keys an agent config file's `identify` section sets itself (default configs/agent.yaml)."""
    path = Path(path) if path is not None else CONFIG_DIR / "agent.yaml"
    section = (load_yaml(path) or {}).get("identify") if path.exists() else None
    return tuple(section) if isinstance(section, dict) else ()


def mapping_params_from(section: Section) -> MappingParams:
    """Read a `mapping:` section; absent keys keep their defaults."""
    d = MappingParams()
    params = MappingParams(
        section.int("relinearisations", d.relinearisations, min=0, max=10),
        section.float("gate_probability", d.gate_probability, min=0.5, max=1.0 - 1e-12),
        section.int("initial_landmarks", d.initial_landmarks, min=1, max=100_000),
        section.int("nis_window", d.nis_window, min=1, max=100_000),
        section.bool("adapt_noise", d.adapt_noise),
        _scale_limits(section, "noise_scale_limits", d.noise_scale_limits),
        section.float("max_inflation", d.max_inflation, min=0.0, max=1e6),
        _scale_limits(section, "sighting_scale_limits", d.sighting_scale_limits),
        section.int("association_node_budget", d.association_node_budget, min=1, max=10_000_000),
        section.int("adaptation_window", d.adaptation_window, min=0, max=100_000),
        section.float("relinearisation_tolerance", d.relinearisation_tolerance, min=0.0, max=1e6),
        section.bool("inflate_recent", d.inflate_recent),
    )
    section.done()
    return params


def _scale_limits(section: Section, key: str, default: tuple[float, float]) -> tuple[float, float]:
    low, high = section.floats(key, 2, list(default))
    if not (0.0 < low <= 1.0 <= high <= 1e6):
        raise section.error(key, "[low, high] with 0 < low <= 1 <= high")
    return low, high


def load_mapping_params(path: str | Path | None = None) -> MappingParams:
    """The `mapping:` section of configs/agent.yaml (or `path`); defaults when file or section is absent."""
    path = Path(path) if path is not None else CONFIG_DIR / "agent.yaml"
    if not path.exists():
        return MappingParams()
    top = Section(load_yaml(path) or {}, str(path))
    return mapping_params_from(top.section("mapping", {}))


@dataclass(frozen=True)
class LoopParams:
    """The fixed-rate loop (`loop:` section).

    rate_hz: ticks per second. identify_rate_hz: most identifications per second (run only when
    the map changed). publish_rate_hz: ENV_IDENTIFICATION messages per second (plus one at once on
    every change of state or environment). hold_ms: how far the filter stays behind the newest
    odometry so that late measurements (frames in transit) can still be placed at their own
    time. measurement_wait_ms: how long a measurement waits for odometry to cover its stamp
    before it is applied at the filter's time. robot: the robot profile to use.
    learn_retry_s: after a failed store of a learned map (a full disk, a read-only database), how
    long the loop waits before it tries again. opencv_threads: threads OpenCV may use for a frame's
    pixel work; 1 keeps it on the loop's thread (at 640×480 on two cores its pool of two took 40 %
    more CPU for the same wall time: CPU that the robot's firmware beside the agent needs, and that
    the loop thread's clock would not see); 0 leaves the number to OpenCV (every core).
    """

    rate_hz: float = 30.0
    identify_rate_hz: float = 5.0
    publish_rate_hz: float = 2.0
    hold_ms: float = 150.0
    measurement_wait_ms: float = 500.0
    robot: str = "aibo"
    learn_retry_s: float = 30.0
    opencv_threads: int = 1


@dataclass(frozen=True)
class ConsoleParams:
    """The console (`console:` section), read once at start: `set` refuses these keys.

    token: needed by `auth` before state-changing commands; a secret, never shown by `get`.
    max_clients: TCP clients served at once (more are turned away). idle_timeout_s: a client
    silent this long is closed (on a pty or serial line, its session ends). auth_free_tries:
    failed `auth` tries before the back-off, per connection; all connections together get
    max_clients times as many. auth_lockout_s: the first back-off, doubled at every further
    failure up to auth_lockout_max_s. map_folder: the folder `save-map` writes into (None: off).
    """

    token: str | None = None
    max_clients: int = 4
    idle_timeout_s: float = 300.0
    auth_free_tries: int = 3
    auth_lockout_s: float = 1.0
    auth_lockout_max_s: float = 60.0
    map_folder: str | None = None


#: Settings whose value `get` never shows.
SECRET_SETTINGS = frozenset({"console.token"})


@dataclass(frozen=True)
class AgentConfig:
    identify: IdentifyParams
    mapping: MappingParams
    loop: LoopParams
    console: ConsoleParams
    limits: InputLimits
    intake: IntakeParams
    admission: AdmissionParams
    data: dict
    source: str


def _loop(s: Section) -> LoopParams:
    d = LoopParams()
    p = LoopParams(
        rate_hz=s.float("rate_hz", d.rate_hz, positive=True, max=1000.0),
        identify_rate_hz=s.float("identify_rate_hz", d.identify_rate_hz, positive=True),
        publish_rate_hz=s.float("publish_rate_hz", d.publish_rate_hz, positive=True),
        hold_ms=s.float("hold_ms", d.hold_ms, min=0.0, max=5000.0),
        measurement_wait_ms=s.float("measurement_wait_ms", d.measurement_wait_ms, min=0.0, max=60000.0),
        robot=s.str("robot", d.robot),
        learn_retry_s=s.float("learn_retry_s", d.learn_retry_s, positive=True),
        opencv_threads=s.int("opencv_threads", d.opencv_threads, min=0, max=256),
    )
    s.done()
    return p


def _intake(s: Section) -> IntakeParams:
    d = IntakeParams()

    p = IntakeParams(
        max_range_m=s.float("max_range_m", d.max_range_m, positive=True, max=1000.0),
        min_range_sigma_m=s.float("min_range_sigma_m", d.min_range_sigma_m, positive=True),
        max_range_sigma_m=s.float("max_range_sigma_m", d.max_range_sigma_m, positive=True, max=1000.0),
        min_bearing_sigma_deg=s.float("min_bearing_sigma_deg", d.min_bearing_sigma_deg, positive=True),
        max_bearing_sigma_deg=s.float("max_bearing_sigma_deg", d.max_bearing_sigma_deg, positive=True,
                                      max=180.0),
        speed_margin=s.float("speed_margin", d.speed_margin, min=1.0, max=100.0),
        max_time_jump_s=s.float("max_time_jump_s", d.max_time_jump_s, positive=True, max=86400.0),
        max_odometry_gap_s=s.float("max_odometry_gap_s", d.max_odometry_gap_s, positive=True, max=86400.0),
        new_clock_samples=s.int("new_clock_samples", d.new_clock_samples, min=2, max=1000),
        finished_confirmations=s.int("finished_confirmations", d.finished_confirmations, min=1, max=100),
        finished_hold_s=s.float("finished_hold_s", d.finished_hold_s, min=0.0, max=3600.0),
        min_exploration_s=s.float("min_exploration_s", d.min_exploration_s, min=0.0),
    )
    if p.min_range_sigma_m >= p.max_range_sigma_m:
        raise s.error("min_range_sigma_m", "expected less than max_range_sigma_m")
    if p.min_bearing_sigma_deg >= p.max_bearing_sigma_deg:
        raise s.error("min_bearing_sigma_deg", "expected less than max_bearing_sigma_deg")
    s.done()
    return p


def _admission(s: Section) -> AdmissionParams:
    d = AdmissionParams()
    p = AdmissionParams(
        min_sightings=s.int("min_sightings", d.min_sightings, min=1, max=1000),
        window_s=s.float("window_s", d.window_s, positive=True, max=3600.0),
        max_tentative=s.int("max_tentative", d.max_tentative, min=1, max=100_000),
        max_landmarks=s.int("max_landmarks", d.max_landmarks, min=1, max=100_000),
    )
    s.done()
    return p


def _console(s: Section) -> ConsoleParams:
    d = ConsoleParams()
    p = ConsoleParams(
        token=_optional_text(s, "token"),
        max_clients=s.int("max_clients", d.max_clients, min=1, max=1000),
        idle_timeout_s=s.float("idle_timeout_s", d.idle_timeout_s, positive=True),
        auth_free_tries=s.int("auth_free_tries", d.auth_free_tries, min=1),
        auth_lockout_s=s.float("auth_lockout_s", d.auth_lockout_s, positive=True),
        auth_lockout_max_s=s.float("auth_lockout_max_s", d.auth_lockout_max_s, positive=True),
        map_folder=_optional_text(s, "map_folder"),
    )
    s.done()
    if p.auth_lockout_max_s < p.auth_lockout_s:
        raise s.error("auth_lockout_max_s", f"expected a value >= auth_lockout_s ({p.auth_lockout_s})")
    return p


def _optional_text(s: Section, name: str) -> str | None:
    value = s.raw(name, None)
    if value is not None and (not isinstance(value, str) or not value):
        raise s.error(name, "expected non-empty text or nothing")
    return value


def config_from_data(data: Any, source: str) -> AgentConfig:
    """Parse and validate a whole agent config; ConfigError names the file and key."""
    top = Section(data if data is not None else {}, source)
    config = AgentConfig(
        identify=identify_params_from(top.section("identify", {})),
        mapping=mapping_params_from(top.section("mapping", {})),
        loop=_loop(top.section("loop", {})),
        console=_console(top.section("console", {})),
        limits=limits_from(top.section("limits", {})),
        intake=_intake(top.section("intake", {})),
        admission=_admission(top.section("admission", {})),
        data=copy.deepcopy(dict(top.data)),
        source=source,
    )
    top.done()
    return config


def load_agent_config(path: str | Path | None = None) -> AgentConfig:
    path = Path(path) if path is not None else CONFIG_DIR / "agent.yaml"
    return config_from_data(load_yaml(path), str(path))


def _split(key: str, source: str) -> tuple[str, str]:
    section, _, name = key.partition(".")
    if not section or not name or "." in name:
        raise ConfigError(source, key, "expected SECTION.KEY, e.g. identify.max_score")
    return section, name


def get_setting(config: AgentConfig, key: str) -> Any:
    """The effective value of `section.key` (defaults included)."""
    section, name = _split(key, config.source)
    params = getattr(config, section, None)
    if section in ("data", "source") or not is_dataclass(params) \
            or name not in {f.name for f in fields(params)}:
        raise ConfigError(config.source, key, "no such setting")
    return getattr(params, name)


def with_setting(config: AgentConfig, key: str, value_text: str) -> AgentConfig:
    """A new config with `section.key` set to the YAML value `value_text`, fully re-validated."""
    section, name = _split(key, config.source)
    get_setting(config, key)
    try:
        value = parse_yaml(value_text, config.source)
    except ConfigError as exc:
        raise ConfigError(config.source, key, f"value {value_text!r} is not valid YAML") from exc
    data = copy.deepcopy(config.data)
    if not isinstance(data.get(section), dict):
        data[section] = {}
    data[section][name] = value
    return config_from_data(data, config.source)
