"""The batched Newton refinement finds the minimum of W*(θ) that a plain per-map search finds.

The reference minimises each map's W*(θ) on its own: W* on a dense grid over the full turn, then
a golden-section search in the grid cells around the lowest grid points. The maps are drawn at
random (hypothesis) in two families: typical noisy copies, and adversarial ones (covariances
stretched 100:1 in random directions, noise as large as the map's spread, a gross outlier,
landmarks nearly on a line, far from the origin, turns near ±π, two or three pairs only).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.method.matching import (
    _W_TOLERANCE,
    PairBatch,
    _Profile,
    closed_form_alignment,
    cov_triples,
    profiled_error,
    refine,
)
from tests.map_generators import rotation

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)
GRID = 2048
GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def reference_minimum(batch: PairBatch, candidates: int = 4) -> tuple[float, float]:
    """(θ, W*) of the lowest minimum of a one-problem batch: dense grid, then golden section in the
    two cells either side of each of the `candidates` lowest grid minima."""
    grid = np.linspace(-np.pi, np.pi, GRID, endpoint=False)
    one = batch.take(np.zeros(GRID, dtype=int))
    w = profiled_error(one, grid)[0]
    is_min = (w <= np.roll(w, 1)) & (w <= np.roll(w, -1))
    step = grid[1] - grid[0]
    best = (np.inf, 0.0)
    for i in np.flatnonzero(is_min)[np.argsort(w[is_min])[:candidates]]:
        lo, hi = grid[i] - step, grid[i] + step
        for _ in range(60):  # the bracket shrinks by 0.618 each time: below 1e-14 rad
            a, b = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
            wa, wb = profiled_error(batch.take(np.zeros(2, dtype=int)), np.array([a, b]))[0]
            lo, hi = (lo, b) if wa < wb else (a, hi)
        theta = 0.5 * (lo + hi)
        value = float(profiled_error(batch, np.array([theta]))[0][0])
        best = min(best, (value, theta))
    return best[1], best[0]


def stretched_covs(rng: np.random.Generator, n: int, scale_m: float, ratio: float) -> np.ndarray:
    """(n, 2, 2) covariances with axes scale_m and scale_m / ratio, turned at random."""
    covs = np.zeros((n, 2, 2))
    for i in range(n):
        R = rotation(rng.uniform(-np.pi, np.pi))
        covs[i] = R @ np.diag([scale_m**2, (scale_m / ratio) ** 2]) @ R.T
    return covs


def problem(rng: np.random.Generator, adversarial: bool) -> PairBatch:
    """One matching problem (a batch of one) of the family."""
    n = int(rng.integers(2, 5)) if adversarial and rng.random() < 0.3 else int(rng.integers(3, 13))
    current = rng.uniform(-4, 4, (n, 2))
    near_half_turn = adversarial and rng.random() < 0.3
    theta = rng.choice([np.pi - 1e-3, -np.pi + 1e-3]) if near_half_turn else rng.uniform(-np.pi, np.pi)
    offset = rng.uniform(-1e4, 1e4, 2) if adversarial and rng.random() < 0.3 else rng.uniform(-20, 20, 2)
    if adversarial:
        if rng.random() < 0.3:
            current[:, 1] *= 1e-3  # nearly on a line
        scale = float(rng.uniform(0.05, 2.0))
        cov_l, cov_lp = stretched_covs(rng, n, scale, 100.0), stretched_covs(rng, n, scale, 100.0)
        noise = rng.normal(scale=float(rng.uniform(0.0, 1.0)) * np.ptp(current, axis=0).max(), size=(n, 2))
    else:
        cov_l, cov_lp = stretched_covs(rng, n, 0.1, 3.0), stretched_covs(rng, n, 0.1, 3.0)
        noise = rng.normal(scale=0.1, size=(n, 2))
    stored = current @ rotation(theta).T + offset + noise
    if adversarial and rng.random() < 0.3:
        stored[0] += rng.normal(scale=5.0, size=2)  # a landmark moved far
    return PairBatch(current[None], stored[None], cov_triples(cov_l)[None], cov_triples(cov_lp)[None],
                     np.ones((1, n), dtype=bool))


def stack(problems: list[PairBatch]) -> PairBatch:
    """One batch of several problems, padded to the largest."""
    k = max(p.mask.shape[1] for p in problems)

    def pad(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.zeros((1, k - a.shape[1], *a.shape[2:]), dtype=a.dtype)], axis=1)

    return PairBatch(*(np.concatenate([pad(getattr(p, f)) for p in problems])
                       for f in ("l_m", "lp_m", "cov_l", "cov_lp", "mask")))


def angle_between(a: float, b: float) -> float:
    return float(abs(np.angle(np.exp(1j * (a - b)))))


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_refinement_finds_the_reference_minimum_of_typical_maps(seed):
    rng = np.random.default_rng(seed)
    problems = [problem(rng, adversarial=False) for _ in range(4)]
    batch = stack(problems)
    theta, _, W = refine(batch, closed_form_alignment(batch)[0])
    for b, one in enumerate(problems):
        theta_ref, w_ref = reference_minimum(one)
        assert W[b] == pytest.approx(w_ref, rel=1e-9, abs=1e-12)
        assert angle_between(theta[b], theta_ref) < 1e-5


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_refinement_of_adversarial_maps_ends_at_a_stationary_point_never_above_the_seed(seed):
    # W*(θ) of such maps can have several minima (and flat inflections); like any local method
    # started from the closed form, the refinement may end in another one than the lowest.
    rng = np.random.default_rng(seed)
    problems = [problem(rng, adversarial=True) for _ in range(4)]
    batch = stack(problems)
    seed_theta = closed_form_alignment(batch)[0]
    theta, T, W = refine(batch, seed_theta)
    seed_w = profiled_error(batch, seed_theta)[0]
    for b, one in enumerate(problems):
        _, w_ref = reference_minimum(one)
        scale = max(1.0, w_ref)
        assert w_ref - 1e-9 * scale <= W[b] <= seed_w[b] + 1e-12
        h = 1e-5
        w_minus, w_at, w_plus = profiled_error(one.take(np.zeros(3, dtype=int)), theta[b] + np.array([-h, 0.0, h]))[0]
        slope, curvature = (w_plus - w_minus) / (2 * h), (w_plus - 2 * w_at + w_minus) / h**2
        assert curvature > -1e-3 * scale  # not a maximum
        # No descent left beyond the refinement's tolerance: the decrease a Newton step from here
        # would still bring, slope² / (2 · curvature), is a few times _W_TOLERANCE of W at most
        # (the last term: the finite difference's own rounding, 1e-15 of W over h).
        assert slope**2 <= 4.0 * _W_TOLERANCE * W[b] * max(curvature, 0.0) + (1e-15 * scale / h) ** 2
        # T is the optimal translation at θ, and W its error (up to the rounding of the padding).
        w_one, T_one = profiled_error(one, theta[b:b + 1])
        assert W[b] == pytest.approx(w_one[0], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(T[b], T_one[0], rtol=1e-9, atol=1e-9)


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_a_problem_refines_the_same_alone_and_in_a_batch(seed):
    rng = np.random.default_rng(seed)
    problems = [problem(rng, adversarial=bool(rng.random() < 0.5)) for _ in range(5)]
    batch = stack(problems)
    together = refine(batch, closed_form_alignment(batch)[0])
    for b, one in enumerate(problems):
        alone = refine(one, closed_form_alignment(one)[0])
        assert angle_between(together[0][b], alone[0][0]) < 1e-6
        assert together[2][b] == pytest.approx(alone[2][0], rel=1e-9, abs=1e-12)


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_the_closed_form_derivatives_of_the_profiled_error_match_its_differences(seed):
    # The Newton steps read dW*/dθ and d²W*/dθ² from one evaluation (envelope theorem, with T*
    # moving with θ); fourth-order central differences of W* itself are the reference.
    rng = np.random.default_rng(seed)
    batch = stack([problem(rng, adversarial=bool(rng.random() < 0.5)) for _ in range(4)])
    theta = rng.uniform(-np.pi, np.pi, 4)
    W, T, grad, curv = _Profile.of(batch).newton_terms(np.exp(1j * theta))
    h = 1e-3
    steps = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:, None] * h
    w_m2, w_m1, w_0, w_p1, w_p2 = (profiled_error(batch, theta + step)[0] for step in steps)
    scale = np.maximum(np.abs(w_0), 1.0)
    np.testing.assert_allclose(W, w_0, rtol=1e-12)
    np.testing.assert_allclose(T, profiled_error(batch, theta)[1] @ np.array([1.0, 1j]), rtol=1e-9, atol=1e-12)
    reference_grad = (w_m2 - 8.0 * w_m1 + 8.0 * w_p1 - w_p2) / (12.0 * h)
    reference_curv = (-w_m2 + 16.0 * w_m1 - 30.0 * w_0 + 16.0 * w_p1 - w_p2) / (12.0 * h * h)
    assert np.all(np.abs(grad - reference_grad) <= 1e-5 * (np.abs(reference_grad) + scale))
    assert np.all(np.abs(curv - reference_curv) <= 1e-4 * (np.abs(reference_curv) + scale))
