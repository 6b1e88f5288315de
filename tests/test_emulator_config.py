"""Emulator settings: the YAML file is validated; flags override it."""

import math

import pytest

from agent.cli import build_parser
from agent.commands.emulator import build_config
from agent.errors import ConfigError
from drivers.emulator.scenario import EmulatorConfig, load_emulator_config
from tests.conftest import REPO

EXAMPLE = REPO / "configs" / "emulator_faults.yaml"


def test_example_file_loads():
    config = load_emulator_config(EXAMPLE)
    assert config.seed == 7 and config.mode == "frames"
    assert config.link_faults.loss_pct == 0.5 and config.link_faults.latency_s == pytest.approx(0.02)
    assert config.link_faults.jitter_s == pytest.approx(0.01)
    assert config.link_faults.outages_s == ((30.0, 33.0),)
    assert config.frame_faults.drop_pct == 5.0 and config.render.noise_sigma == 3.0
    assert config.sensor == EmulatorConfig().sensor


def test_the_facing_option_is_off_by_default_and_read_in_degrees(tmp_path):
    assert EmulatorConfig().sensor.facing_sigma_rad == 0.0
    path = tmp_path / "facing.yaml"
    path.write_text("sensor: {facing_sigma_deg: 3, facing_sigma_max_deg: 20}\n")
    sensor = load_emulator_config(path).sensor
    assert sensor.facing_sigma_rad == pytest.approx(math.radians(3.0))
    assert sensor.facing_sigma_max_rad == pytest.approx(math.radians(20.0))


def test_empty_file_gives_the_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_emulator_config(path) == EmulatorConfig()


@pytest.mark.parametrize("text,key", [
    ("mode: video\n", "mode"),
    ("seed: -1\n", "seed"),
    ("link_faults: {byte_loss_pct: 120}\n", "link_faults.byte_loss_pct"),
    ("link_faults: {outages_s: [[5, 3]]}\n", "link_faults.outages_s[0]"),
    ("frame_faults: {drop_pct: nan}\n", "frame_faults.drop_pct"),
    ("sensor: {min_range_m: 4.0}\n", "sensor.min_range_m"),
    ("sensor: {fov_deg: 60}\n", "sensor.fov_deg"),
    ("sensor: {facing_sigma_deg: -1}\n", "sensor.facing_sigma_deg"),
    ("sensor: {facing_sigma_max_deg: 0}\n", "sensor.facing_sigma_max_deg"),
    ("speed: 3\n", "speed"),
    ("odometry_faults: {noise_scale: -1}\n", "odometry_faults.noise_scale"),
    ("odometry_faults: {slip_loss: 1.5}\n", "odometry_faults.slip_loss"),
    ("odometry_faults: {heading_drift_deg_s: 1}\n", "odometry_faults.heading_drift_deg_s"),
])
def test_bad_values_name_the_key(tmp_path, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_emulator_config(path)
    assert err.value.key == key and str(path) in str(err.value)


def test_flags_override_the_file():
    args = build_parser().parse_args([
        "emulator", "--world", "aibo_place_a", "--config", str(EXAMPLE), "--seed", "3",
        "--mode", "observations", "--byte-loss", "2", "--latency-ms", "100", "--outage", "1:2.5",
        "--outage", "4:5", "--drop-frames", "10", "--reboot-at", "20"])
    config = build_config(args)
    assert (config.seed, config.mode, config.reboot_at_s) == (3, "observations", 20.0)
    assert config.link_faults.loss_pct == 2.0 and config.link_faults.corrupt_pct == 0.1
    assert config.link_faults.latency_s == pytest.approx(0.1)
    assert config.link_faults.outages_s == ((1.0, 2.5), (4.0, 5.0))
    assert config.frame_faults.drop_pct == 10.0 and config.frame_faults.corrupt_pct == 2.0
    assert math.isclose(config.render.blur_sigma_px, 0.6)


def test_odometry_faults_load_in_degrees_and_flags_override_them(tmp_path):
    path = tmp_path / "lies.yaml"
    path.write_text("odometry_faults: {noise_scale: 2, heading_bias_sigma_deg_s: 0.5, slip_yaw_deg_s: 20,\n"
                    "                  slips_per_min: 3, scale_drift_per_sqrt_min: 0.01}\n")
    lies = load_emulator_config(path).odometry_faults
    assert lies.noise_scale == 2.0 and lies.slips_per_min == 3.0 and lies.scale_drift_per_sqrt_min == 0.01
    assert lies.heading_bias_sigma_rad_s == pytest.approx(math.radians(0.5))
    assert lies.slip_yaw_rad_s == pytest.approx(math.radians(20.0))
    args = build_parser().parse_args(["emulator", "--world", "aibo_place_a", "--config", str(path),
                                      "--odometry-noise-scale", "4", "--heading-drift-deg-s", "1"])
    flagged = build_config(args).odometry_faults
    assert flagged.noise_scale == 4.0 and flagged.slips_per_min == 3.0
    assert flagged.heading_drift_rad_s_per_sqrt_min == pytest.approx(math.radians(1.0))
    bad = build_parser().parse_args(["emulator", "--world", "aibo_place_a", "--slips-per-min", "-2"])
    with pytest.raises(ConfigError, match="--slips-per-min"):
        build_config(bad)
