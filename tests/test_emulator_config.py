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
    ("speed: 3\n", "speed"),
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
