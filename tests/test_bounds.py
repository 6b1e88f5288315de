"""Input limits (agent.models.bounds): one set of physical bounds and sizes for every input path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agent.config_files import CONFIG_DIR, Section, dump_yaml, load_yaml, parse_yaml
from agent.errors import ConfigError, EnvidError
from agent.models.bounds import DEFAULT_LIMITS, InputLimits, limits_from, variance_range_m2
from agent.runtime.json_text import json_text
from agent.runtime.settings import config_from_data, load_agent_config, with_setting

EYE = np.eye(2)


def test_eigenvalues_in_closed_form_match_numpy() -> None:
    rng = np.random.default_rng(4)
    a = rng.normal(size=(200, 2, 2)) * rng.uniform(1e-4, 1e3, (200, 1, 1))
    covs = a @ a.transpose(0, 2, 1) + 1e-9 * EYE
    low, high = variance_range_m2(covs)
    expected = np.linalg.eigvalsh(covs)
    np.testing.assert_allclose(low, expected[:, 0], rtol=1e-6, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_allclose(high, expected[:, 1], rtol=1e-12)


@pytest.mark.parametrize(("mean", "cov", "flaw"), [
    ([1.0, -2.0], 0.01 * EYE, 0),
    ([DEFAULT_LIMITS.max_extent_m, -DEFAULT_LIMITS.max_extent_m], DEFAULT_LIMITS.max_variance_m2 * EYE, 0),
    ([1e300, 0.0], 0.01 * EYE, 1),                    # the finite but extreme mean
    ([0.0, -10_000.5], 0.01 * EYE, 1),
    ([np.nan, 0.0], 0.01 * EYE, 1),
    ([0.0, 0.0], 1e308 * EYE, 2),                     # the finite but extreme covariance
    ([0.0, 0.0], 1e-13 * EYE, 2),                     # a precision no sensor has
    ([0.0, 0.0], [[1.0, 1.0 - 1e-14], [1.0 - 1e-14, 1.0]], 2),  # narrow along one direction only
    ([0.0, 0.0], [[np.inf, 0.0], [0.0, 1.0]], 2),
    ([0.0, 0.0], [[np.nan, 0.0], [0.0, 1.0]], 2),
])
def test_landmark_flaws(mean, cov, flaw) -> None:
    with np.errstate(all="raise"):  # no warning on any input
        assert DEFAULT_LIMITS.landmark_flaws(np.array([mean]), np.array([cov])).tolist() == [flaw]


def test_map_problem_names_the_landmark_the_field_and_the_limit() -> None:
    ids = ("RGB", "GYR")
    means = np.array([[0.0, 0.0], [1e300, 0.0]])
    assert DEFAULT_LIMITS.map_problem(ids, means[:1], 0.01 * EYE[None]) is None
    problem = DEFAULT_LIMITS.map_problem(ids, means, np.stack([EYE, EYE]))
    assert problem is not None and "'GYR': mean_m" in problem and "limits.max_extent_m" in problem
    assert "limits.max_landmarks_per_map (1)" in str(InputLimits(max_landmarks_per_map=1).map_problem(
        ids, means, np.stack([EYE, EYE])))


def test_the_limits_section_defaults_and_errors() -> None:
    assert load_agent_config().limits == DEFAULT_LIMITS  # agent.yaml states the defaults
    assert limits_from(Section({}, "s")) == InputLimits()
    assert config_from_data({"limits": {"max_extent_m": 50}}, "c.yaml").limits.max_extent_m == 50.0
    with pytest.raises(ConfigError, match=r"c.yaml: limits.max_variance_m2: expected a value > min_variance_m2"):
        config_from_data({"limits": {"min_variance_m2": 1.0, "max_variance_m2": 1.0}}, "c.yaml")
    with pytest.raises(ConfigError, match=r"limits.max_map_file_bytes: expected a whole number >= 1"):
        config_from_data({"limits": {"max_map_file_bytes": 0}}, "c.yaml")
    with pytest.raises(ConfigError, match=r"limits.max_extent: unknown key"):
        config_from_data({"limits": {"max_extent": 1}}, "c.yaml")


def test_exponent_floats_without_a_dot_are_numbers() -> None:
    """YAML 1.1 needs a dot (`1e-4` was text, refused as "got '1e-4'"); they are read as YAML 1.2 does."""
    assert parse_yaml("[1e-4, 1E+5, -2e3, .5e1, 3e0]", "s") == [1e-4, 1e5, -2e3, 5.0, 3.0]
    assert parse_yaml("[1e, e5, '1e-4', 12, 0x1f]", "s") == ["1e", "e5", "1e-4", 12, 31]
    config = config_from_data({"loop": {"learn_retry_s": parse_yaml("1e1", "s")}}, "c.yaml")
    assert config.loop.learn_retry_s == 10.0
    assert with_setting(load_agent_config(), "identify.max_score", "1e1").identify.max_score == 10.0


def test_text_that_looks_like_a_number_is_written_quoted() -> None:
    data = {"name": "1e-4", "other": "0E0", "1e5": [1e-4, -0.0]}
    assert parse_yaml(dump_yaml(data, default_flow_style=True), "s") == data


def test_a_file_above_the_byte_limit_is_refused_before_parsing(tmp_path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text("[" * 2000)  # malformed, but never parsed
    with pytest.raises(ConfigError, match=r"big.yaml: the file is larger than 1000 bytes"):
        load_yaml(path, max_bytes=1000)
    assert load_yaml(CONFIG_DIR / "agent.yaml", max_bytes=100_000)["loop"]["robot"] == "aibo"


def test_json_output_refuses_nan_and_infinity() -> None:
    assert json.loads(json_text({"x": 1.5, "y": None})) == {"x": 1.5, "y": None}
    for bad in (float("nan"), float("inf"), [1.0, -float("inf")]):
        with pytest.raises(EnvidError, match="not finite"):
            json_text({"confidence": bad})
