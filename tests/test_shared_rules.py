"""The rules that have one home each: angle wrapping, covariance validity, config choices, severities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import firmware_proto
from agent.config_files import Section
from agent.errors import ConfigError
from agent.models.angles import wrap_angle
from agent.types import (
    COVARIANCE_FLAWS,
    LinkCounters,
    LinkHealth,
    covariance_flaws,
    is_covariance,
    is_covariance_entries,
)

angles = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@given(angles)
def test_wrap_angle_folds_into_half_open_circle(a):
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    turns = (a - w) / (2 * math.pi)
    assert abs(turns - round(turns)) < 1e-6


@given(st.lists(angles, min_size=1, max_size=20))
def test_wrap_angle_of_an_array_is_the_scalar_rule_per_element(values):
    wrapped = wrap_angle(np.array(values))
    assert wrapped.shape == (len(values),)
    np.testing.assert_array_equal(wrapped, [wrap_angle(v) for v in values])


def test_wrap_angle_at_the_seam():
    assert wrap_angle(math.pi) == -math.pi
    assert wrap_angle(-math.pi) == -math.pi
    assert wrap_angle(0.0) == 0.0


scales = st.floats(min_value=1e-8, max_value=1e8)


@given(scales, scales, st.floats(min_value=-0.99, max_value=0.99))
def test_every_covariance_built_from_sigmas_and_a_correlation_is_valid(sx, sy, rho):
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    assert covariance_flaws(cov) == 0 and is_covariance(cov)


def test_each_flaw_is_named_and_a_stack_is_judged_per_matrix():
    stack = np.array([
        np.eye(2),
        [[1.0, 0.0], [0.0, np.nan]],
        [[1.0, 0.5], [0.4, 1.0]],
        [[1.0, 2.0], [2.0, 1.0]],
        [[-1.0, 0.0], [0.0, -1.0]],
        [[np.inf, 0.0], [0.0, 1.0]],
    ])
    flaws = covariance_flaws(stack)
    assert flaws.tolist() == [0, 1, 2, 3, 3, 1]
    assert [COVARIANCE_FLAWS[f] for f in flaws[1:4]] == ["is not finite", "is not symmetric",
                                                        "is not positive definite"]
    assert not is_covariance(np.eye(3)) and not is_covariance(np.zeros((2, 2)))


entries = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(min_value=-2.0, max_value=2.0), st.sampled_from([0.0, 1.0, -1.0, 1e-12]))


@given(st.lists(entries, min_size=4, max_size=4), st.booleans())
def test_is_covariance_is_the_array_rule_for_one_matrix(values, symmetric):
    if symmetric:
        values[2] = values[1]
    cov = np.array(values).reshape(2, 2)
    with np.errstate(all="ignore"):
        assert is_covariance(cov) == (covariance_flaws(cov) == 0)
    assert is_covariance(cov.tolist()) == is_covariance(cov)
    assert is_covariance_entries(*values) == is_covariance(cov)


def test_huge_but_finite_covariances_are_judged_without_overflow():
    with np.errstate(all="raise"):
        assert covariance_flaws(np.diag([1e300, 1e300])) == 0
        assert covariance_flaws(np.full((2, 2), 1e300)) == 3


def test_a_choice_keeps_its_allowed_value_and_names_the_key_when_wrong():
    s = Section({"mode": "frames"}, "x.yaml", "emulator")
    assert s.choice("mode", ("frames", "observations")) == "frames"
    with pytest.raises(ConfigError, match=r"x\.yaml.*emulator\.mode.*expected one of frames, observations"):
        Section({"mode": "film"}, "x.yaml", "emulator").choice("mode", ("frames", "observations"))
    assert Section({}, "x.yaml").choice("mode", ("frames", "observations"), "observations") == "observations"


def test_severities_are_the_generated_enums():
    # MAVLink's common.xml numbers them 0 (EMERGENCY) to 7 (DEBUG).
    names = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
    assert [firmware_proto.severity(n) for n in names] == list(range(8))
    with pytest.raises(AttributeError):
        firmware_proto.severity("LOUD")


def test_link_health_carries_exactly_the_codec_counters():
    counters = LinkCounters(messages_in=5, bad_crc=2, malformed=1)
    health = LinkHealth(**vars(counters), peer_alive=True, reconnects=3)
    assert isinstance(health, LinkCounters)
    assert {k: v for k, v in vars(health).items() if k in vars(counters)} == vars(counters)
    own = {"peer_alive", "reconnects", "transport_losses", "peer_power_offs"}
    assert set(vars(health)) - set(vars(counters)) == own
