"""Calibration metrics: properties of ECE, the Brier score and the reliability bins."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.offline.calibration_metrics import (
    brier_score,
    confident_wrong,
    expected_calibration_error,
    reliability_bins,
)

confidences = st.floats(0.0, 1.0, allow_nan=False)
samples = st.lists(st.tuples(confidences, st.booleans()), min_size=1, max_size=200)


def split(pairs):
    return [c for c, _ in pairs], [r for _, r in pairs]


@settings(derandomize=True, max_examples=200)
@given(samples)
def test_brier_and_ece_lie_in_the_unit_interval(pairs):
    c, r = split(pairs)
    assert 0.0 <= brier_score(c, r) <= 1.0
    assert 0.0 <= expected_calibration_error(c, r) <= 1.0


@settings(derandomize=True, max_examples=200)
@given(samples)
def test_bins_partition_the_answers_and_1_falls_in_the_last(pairs):
    c, r = split(pairs)
    bins = reliability_bins(c, r)
    assert len(bins) == 10 and sum(b.count for b in bins) == len(c)
    for b in bins:
        if b.count:
            assert b.lo <= b.mean_confidence <= b.hi
    assert reliability_bins([1.0], [True])[-1].count == 1


@settings(derandomize=True, max_examples=200)
@given(st.integers(0, 9), st.lists(st.tuples(st.floats(0.0, 0.0999), st.booleans()), min_size=1, max_size=50))
def test_ece_of_one_bin_is_the_gap_of_its_means(bin_index, pairs):
    c = [bin_index / 10 + x for x, _ in pairs]
    r = [y for _, y in pairs]
    assert expected_calibration_error(c, r) == pytest.approx(abs(np.mean(c) - np.mean(r)), abs=1e-12)


@settings(derandomize=True, max_examples=10)
@given(st.integers(0, 2**32 - 1))
def test_ece_of_a_calibrated_sample_tends_to_zero(seed):
    rng = np.random.default_rng(seed)
    small, large = 200, 20000

    def ece(n):
        c = rng.uniform(0.0, 1.0, n)
        return expected_calibration_error(c, rng.random(n) < c)

    # the sampling error of each bin's accuracy falls as 1/√n; the within-bin spread is 0 on average
    assert ece(large) < 0.03
    assert np.mean([ece(large) for _ in range(3)]) < np.mean([ece(small) for _ in range(3)])


def test_known_values():
    assert brier_score([0.5] * 4, [True, False, True, False]) == pytest.approx(0.25)
    assert brier_score([1.0, 0.0], [True, False]) == 0.0 and brier_score([1.0], [False]) == 1.0
    assert expected_calibration_error([1.0, 1.0], [True, True]) == 0.0
    assert expected_calibration_error([1.0, 1.0, 0.05], [True, False, False]) == pytest.approx(
        2 / 3 * 0.5 + 1 / 3 * 0.05)
    assert confident_wrong([0.99, 0.995, 0.98, 1.0], [False, True, False, False]) == 2
    assert expected_calibration_error([], []) is None and brier_score([], []) is None
    assert confident_wrong([], []) == 0


@pytest.mark.parametrize("c,r", [([1.2], [True]), ([float("nan")], [True]), ([0.5, 0.5], [True])])
def test_bad_input_is_refused(c, r):
    with pytest.raises(ValueError):
        brier_score(c, r)
