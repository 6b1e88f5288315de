"""The landmark palette: loading, per-robot overrides, validation and classification."""

import cv2
import numpy as np
import pytest
import yaml

from agent.errors import ConfigError
from agent.models.palette import DEFAULT_PALETTE, load_palette


def test_default_palette_has_six_colours_and_three_primitives():
    p = load_palette()
    assert sorted(p.letters) == sorted("RGBYMC")
    assert p.layout.primitives == 3 and not p.layout.stacked
    assert p.layout.mount_height_m is None
    np.testing.assert_allclose(p.layout.offsets_m(), [-0.1, 0.0, 0.1])


def test_robot_override_sets_mount_height_only():
    base, aibo, sdr = load_palette(), load_palette(robot="aibo"), load_palette(robot="sdr4x")
    assert aibo.layout.mount_height_m == pytest.approx(0.1)
    assert sdr.layout.mount_height_m == pytest.approx(0.3)
    assert aibo.classes == base.classes
    assert load_palette(robot="no-such-robot") == base


def test_ids_any_distinct_sequence_or_the_listed_ones(tmp_path):
    p = load_palette()
    assert p.is_valid_id("RGB") and p.is_valid_id("MCY")
    assert not p.is_valid_id("RRG") and not p.is_valid_id("RG") and not p.is_valid_id("RGX")
    data = yaml.safe_load(DEFAULT_PALETTE.read_text())
    data["ids"] = ["RGB", "GBY"]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(data))
    listed = load_palette(path)
    assert listed.is_valid_id("GBY") and not listed.is_valid_id("MCY")


def test_render_colours_classify_as_their_own_class():
    p = load_palette()
    bgr = np.array([[c.bgr for c in p.classes]], dtype=np.uint8)
    for gain in (0.5, 1.0, 1.5):
        scaled = np.clip(bgr.astype(float) * gain, 0, 255).astype(np.uint8)
        hsv = cv2.cvtColor(scaled, cv2.COLOR_BGR2HSV_FULL).astype(float)
        got = p.classify_hsv(hsv[..., 0] * 360 / 256, hsv[..., 1], hsv[..., 2])
        np.testing.assert_array_equal(got[0], np.arange(1, len(p.classes) + 1))
    grey = p.classify_hsv(np.array([30.0]), np.array([20.0]), np.array([200.0]))
    assert grey[0] == 0


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["classes"]["R"].update(hue_deg=[400, 10]), "classes.R.hue_deg"),
    (lambda d: d["classes"]["R"].update(sat_min="high"), "classes.R.sat_min"),
    (lambda d: d["classes"].update(r={"name": "x"}), "classes.r"),
    (lambda d: d["layout"].update(arrangement="diagonal"), "layout.arrangement"),
    (lambda d: d["layout"].update(width_m=0), "layout.width_m"),
    (lambda d: d["layout"].update(colour="red"), "layout.colour"),
    (lambda d: d.update(ids=["RGX"]), "ids"),
    (lambda d: d["robots"]["aibo"].update(classes={"Q": {"sat_min": 3}}), "robots.aibo.classes.Q"),
    (lambda d: d["robots"]["aibo"]["layout"].update(mount_height_m=-1), "robots.aibo.layout.mount_height_m"),
])
def test_malformed_palette_names_the_key(tmp_path, edit, key):
    data = yaml.safe_load(DEFAULT_PALETTE.read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_palette(path)
    assert err.value.key == key
