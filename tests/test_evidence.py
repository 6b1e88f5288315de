"""The visit model behind the decision: log-likelihood ratios against a new place, posteriors."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.method.evidence import EvidenceParams, changed_pairs, log_likelihood_ratio, pair_terms, posteriors

EV = EvidenceParams()
LOG_AREA = np.array([math.log(36.0)])


def _llr(d2: list[float], added: int = 0, unseen: int = 0, difference: float = EV.change_probability) -> float:
    d2a = np.array([d2])
    log_density = -0.5 * d2a - 0.5 * math.log(1e-4**2) - math.log(2 * math.pi)  # σ = 1 cm pairs
    mask = np.ones_like(d2a, dtype=bool)
    return float(log_likelihood_ratio(log_density, mask, LOG_AREA, float(LOG_AREA[0]), np.array([added]),
                                      np.array([unseen]), difference, EV.miss_probability)[0])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 50.0), min_size=3, max_size=12), st.floats(0.0, 1e6))
def test_a_changed_pair_costs_at_most_log_epsilon(d2, far):
    """The mixture bounds the cost of one disagreeing pair: however far off, log ε (robust)."""
    with_far = _llr([*d2, far])
    assert with_far >= _llr(d2) + math.log(EV.change_probability) - 1e-9
    assert with_far <= _llr([*d2, 0.0]) + 1e-9  # and never more than an agreeing one


def test_added_and_unseen_landmarks_are_evidence_against_the_map():
    base = _llr([1.0] * 6)
    assert _llr([1.0] * 6, added=2) == base + 2 * math.log(EV.change_probability)
    miss = math.log(EV.change_probability + (1 - EV.change_probability) * EV.miss_probability)
    assert math.isclose(_llr([1.0] * 6, unseen=3), base + 3 * miss)


def test_a_twin_explains_a_difference_better_and_agreement_worse():
    """δ > ε: a twin loses on every agreeing pair and wins on every differing one."""
    agree = [1.0] * 8
    assert _llr(agree, difference=0.3) < _llr(agree)
    assert _llr([*agree[:6], 1e4, 1e4], difference=0.3) > _llr([*agree[:6], 1e4, 1e4])


def test_changed_pairs_are_the_ones_the_mixture_gives_up_on():
    d2 = np.array([[0.5, 2.0, 400.0]])
    log_density = -0.5 * d2 - 0.5 * math.log(1e-4) - math.log(2 * math.pi)
    flags = changed_pairs(log_density, np.ones_like(d2, dtype=bool), LOG_AREA, EV)
    assert flags.tolist() == [[False, False, True]]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-50, 200), min_size=1, max_size=6), st.floats(0.0, 3.0), st.floats(0.05, 1.0))
def test_posteriors_are_a_distribution_and_follow_the_evidence(llr, rho, tau):
    a = np.array(llr)
    params = EvidenceParams(temperature=tau)
    post, p_new = posteriors(a, a - 1.0, np.full(a.size, rho / a.size), rho, a.size + 2, params)
    assert np.all(post >= 0) and 0 <= p_new <= 1 and math.isclose(post.sum() + p_new, 1.0)
    better, p_better = posteriors(a + 5.0, a - 1.0, np.full(a.size, rho / a.size), rho, a.size + 2, params)
    assert p_better <= p_new + 1e-12 and better.sum() >= post.sum() - 1e-12
    empty, p_empty = posteriors(np.zeros(0), np.zeros(0), np.zeros(0), 0.0, 3, params)
    assert empty.size == 0 and p_empty == 1.0


def test_a_larger_stored_room_gains_nothing_for_the_same_pairs():
    """Every candidate's ratio shares the new place's area A₀: the same agreeing pairs give a
    larger stored room no more evidence (its changed-landmark density is only thinner)."""
    d2 = np.array([[1.0, 0.5, 2.0, 0.1]])
    log_density = -0.5 * d2 - 0.5 * math.log(1e-4**2) - math.log(2 * math.pi)
    mask = np.ones_like(d2, dtype=bool)

    def llr(log_area_stored: float) -> float:
        return float(log_likelihood_ratio(log_density, mask, np.array([log_area_stored]), float(LOG_AREA[0]),
                                          np.array([0]), np.array([0]), EV.change_probability,
                                          EV.miss_probability)[0])
    small, large = llr(math.log(9.0)), llr(math.log(100.0))
    assert large <= small
    assert math.isclose(large, small, abs_tol=1e-3)  # agreeing pairs: ε / A_j is negligible beside N


def test_several_rates_at_once_give_each_rate_s_own_ratios():
    rng = np.random.default_rng(2)
    log_density = rng.normal(-3.0, 4.0, (6, 5))
    mask = rng.random((6, 5)) < 0.8
    log_area = rng.uniform(2.0, 5.0, 6)
    added, unseen = rng.integers(0, 3, 6), rng.integers(0, 3, 6)
    rates = np.stack([np.full(6, 0.05), rng.uniform(0.1, 0.5, 6)])
    both = log_likelihood_ratio(log_density, mask, log_area, 3.0, added, unseen, rates, EV.miss_probability)
    for row, rate in zip(both, rates, strict=True):
        np.testing.assert_array_equal(row, log_likelihood_ratio(log_density, mask, log_area, 3.0, added, unseen,
                                                                rate, EV.miss_probability))
    np.testing.assert_array_equal(both[0], log_likelihood_ratio(log_density, mask, log_area, 3.0, added, unseen,
                                                                0.05, EV.miss_probability))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e3), min_size=1, max_size=8), st.floats(1e-6, 0.9), st.floats(-5.0, 30.0))
def test_each_pair_term_is_the_mixture_density_however_far_its_residual(log_density, difference, log_area):
    # log[(1 − d) N A + d] + log A₀ − log A, as np.logaddexp gives it: no overflow for a pair of huge
    # density, no −inf for one of none, the same number for every other.
    ld = np.array([[*log_density, -np.inf]])
    area = np.array([log_area])
    terms = pair_terms(ld, area, 1.5, difference)[0]
    expected = np.logaddexp(math.log1p(-difference) + ld[0] + log_area, math.log(difference)) + 1.5 - log_area
    assert np.all(np.isfinite(terms))
    np.testing.assert_allclose(terms, expected, rtol=1e-14, atol=1e-12)
