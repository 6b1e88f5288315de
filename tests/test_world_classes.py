"""Landmarks that look alike: world classes, the emulator's renderings and observations of them,
the palette of few codes and what the detector and the intake make of them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config_files import CONFIG_DIR
from agent.errors import ConfigError
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark, load_world
from agent.runtime.intake import IntakeParams, observation_flaw
from agent.types import Observation
from drivers import mavlink_codec as mc
from drivers.emulator.camera import EmulatedCamera
from drivers.emulator.head import look_tilt_rad
from drivers.emulator.sensors import SensorModel, SmartCamera, Visibility

SDR4X = load_robot_profile("sdr4x")
TWO_COLOUR = load_palette(CONFIG_DIR / "landmarks_two_colour.yaml", robot="sdr4x")

WORLD_YAML = """
name: beacons
robot: sdr4x
bounds_m: [-2.0, -1.5, 2.0, 1.5]
landmarks:
  - {id: "YB#1", class: YB, x_m: 2.0, y_m: -0.3, facing_deg: 180, height_m: 0.3}
  - {id: beacon7, class: YB, x_m: 2.0, y_m: 0.3, facing_deg: 180, height_m: 0.3}
  - {id: RGB, x_m: -2.0, y_m: 0.0, facing_deg: 0, height_m: 0.3}
"""


def write_world(tmp_path, text: str = WORLD_YAML):
    path = tmp_path / "world.yaml"
    path.write_text(text)
    return path


def test_a_world_landmark_shows_its_class_which_defaults_to_its_id(tmp_path) -> None:
    world = load_world(write_world(tmp_path))
    assert world.ids() == ("YB#1", "beacon7", "RGB")
    assert world.classes() == ("YB", "YB", "RGB")
    assert [lm.ambiguous for lm in world.landmarks] == [True, True, False]
    stored = world.as_map(0.05, facing_sd_rad=0.1)
    assert stored.ids == world.ids() and stored.classes == world.classes()
    assert load_world(CONFIG_DIR / "worlds" / "sdr4x_a.yaml").as_map(0.05).classes == \
        load_world(CONFIG_DIR / "worlds" / "sdr4x_a.yaml").ids()


@pytest.mark.parametrize("entry, match", [
    ('{id: "Y#1", class: "", x_m: 0, y_m: 0, facing_deg: 0}', "class"),
    ('{id: "Y#1", class: "ABCDEFGHIJKLMNO", x_m: 0, y_m: 0, facing_deg: 0}', "1-14 printable"),
    ('{id: "Y#1", class: 7, x_m: 0, y_m: 0, facing_deg: 0}', "class"),
])
def test_a_bad_class_is_refused_naming_the_key(tmp_path, entry, match) -> None:
    text = f"name: w\nbounds_m: [-1, -1, 1, 1]\nlandmarks:\n  - {entry}\n"
    with pytest.raises(ConfigError, match=match) as caught:
        load_world(write_world(tmp_path, text))
    assert "landmarks[0].class" in str(caught.value)


def test_the_smart_camera_reports_a_shared_class_and_no_identity(tmp_path) -> None:
    world = load_world(write_world(tmp_path))
    layout = TWO_COLOUR.layout
    camera = SmartCamera(Visibility(world, SDR4X, layout, SensorModel()), np.random.default_rng(1))
    tilt = look_tilt_rad(SDR4X.head, 0.3, 1.5)
    seen = camera.observe((0.5, 0.0, 0.0), 0.0, tilt, 1000)
    assert sorted((o.landmark_id, o.class_id) for o in seen) == [("YB#?", "YB"), ("YB#?", "YB")]
    behind = camera.observe((-0.5, 0.0, math.pi), 0.0, tilt, 1000)
    assert [(o.landmark_id, o.class_id) for o in behind] == [("RGB", "")]  # a unique landmark as before


def test_the_class_survives_the_wire(tmp_path) -> None:
    """The wire reads a class equal to the id as no class of its own: the label keeps them apart."""
    world = load_world(write_world(tmp_path))
    camera = SmartCamera(Visibility(world, SDR4X, TWO_COLOUR.layout, SensorModel()), np.random.default_rng(1))
    (obs, _) = camera.observe((0.5, 0.0, 0.0), 0.0, look_tilt_rad(SDR4X.head, 0.3, 1.5), 1000)
    tx, rx = mc.MavlinkCodec(1, 1), mc.MavlinkCodec(1, 191)
    (msg,) = rx.decode(tx.encode(mc.encode_observation(tx.mav, obs)))
    got = mc.decode_observation(msg)
    assert (got.landmark_id, got.class_id) == ("YB#?", "YB")


def test_the_renderer_paints_the_class_not_the_name() -> None:
    def frame(landmark_id: str, class_code: str) -> np.ndarray:
        lm = WorldLandmark(landmark_id, 1.5, 0.0, math.pi, 0.3, class_code)
        world = World("one", "sdr4x", (-3.0, -3.0, 3.0, 3.0), (0.0, 0.0, 0.0), (lm,))
        return EmulatedCamera(world, SDR4X, TWO_COLOUR).render((0.0, 0.0, 0.0), 0.0,
                                                               look_tilt_rad(SDR4X.head, 0.3, 1.5))

    assert np.array_equal(frame("beacon7", "YB"), frame("YB", ""))
    assert not np.array_equal(frame("beacon7", "YB"), frame("BY", ""))


def test_the_detector_reports_codes_of_a_palette_of_few_codes_as_classes() -> None:
    """Two beacons of the same code in one frame: two observations, each of class YB."""
    landmarks = tuple(WorldLandmark(f"YB#{k}", 1.6, y, math.pi, 0.3, "YB") for k, y in ((1, -0.25), (2, 0.25)))
    world = World("two", "sdr4x", (-3.0, -3.0, 3.0, 3.0), (0.0, 0.0, 0.0), landmarks)
    image = EmulatedCamera(world, SDR4X, TWO_COLOUR).render((0.0, 0.0, 0.0), 0.0, look_tilt_rad(SDR4X.head, 0.3, 1.6))
    seen = LandmarkDetector(SDR4X, TWO_COLOUR).detect(image)
    assert [(o.landmark_id, o.class_id) for o in seen] == [("YB", "YB"), ("YB", "YB")]
    bearings = sorted(o.bearing_rad for o in seen)
    assert bearings == pytest.approx([math.atan2(-0.25, 1.6), math.atan2(0.25, 1.6)], abs=0.02)
    unique = LandmarkDetector(SDR4X, load_palette(robot="sdr4x"))  # codes of a unique palette stay ids
    rgb = World("rgb", "sdr4x", world.bounds_m, world.start_pose, (WorldLandmark("RGB", 1.6, 0.0, math.pi, 0.3),))
    image = EmulatedCamera(rgb, SDR4X, load_palette(robot="sdr4x")).render((0.0, 0.0, 0.0), 0.0,
                                                                           look_tilt_rad(SDR4X.head, 0.3, 1.6))
    assert [(o.landmark_id, o.class_id) for o in unique.detect(image)] == [("RGB", "")]


def test_the_shipped_palette_of_few_codes_says_its_codes_repeat() -> None:
    assert not TWO_COLOUR.unique_ids and TWO_COLOUR.known_ids == ("YB", "BY")
    assert load_palette().unique_ids and load_palette(CONFIG_DIR / "landmarks_beacons.yaml").unique_ids


def test_the_intake_judges_an_ambiguous_observation_by_its_class() -> None:
    cov = np.diag([0.01, 0.001])
    params = IntakeParams()
    assert observation_flaw(Observation("YB#?", 1.0, 0.1, cov, 0, class_id="YB"), params, TWO_COLOUR) == ""
    assert observation_flaw(Observation("YB#?", 1.0, 0.1, cov, 0, class_id="RG"), params, TWO_COLOUR) == \
        "observation_id"
    assert observation_flaw(Observation("YB#?", 1.0, 0.1, cov, 0), params, TWO_COLOUR) == "observation_id"
    assert observation_flaw(Observation("YB", 1.0, 0.1, cov, 0), params, TWO_COLOUR) == ""


def test_the_emulator_sends_the_landmarks_of_a_class_world_as_classes_over_the_link() -> None:
    from agent.offline.evaluation import Looks, suite_worlds
    from drivers.emulator.clock import SimClock
    from drivers.emulator.runner import Emulator
    from drivers.emulator.scenario import EmulatorConfig
    from drivers.link import open_link

    world = suite_worlds("random", 1, seed=4, looks=Looks(classes=2))[0]
    clock = SimClock()
    emu, agent_end = Emulator.on_wire(world, load_robot_profile(world.robot),
                                      EmulatorConfig(mode="observations", odometry_rate_hz=10.0, head_rate_hz=5.0),
                                      clock)
    agent = open_link(lambda: agent_end, clock)
    seen = []
    for k in range(1, 101):
        emu.step(k * 100_000)
        seen += [m for m in agent.receive(0.0) if isinstance(m, Observation)]
    assert len(seen) > 10
    assert {(o.landmark_id, o.class_id) for o in seen} <= {(c + "#?", c) for c in world.classes()}
