"""Laws of map matching (paper eq. 1–11) on random maps under random rigid transforms."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.method.matching import (
    PairBatch,
    _Profile,
    batch_from_maps,
    closed_form_alignment,
    combined_log_det,
    cov_triples,
    error_lower_bound,
    mahalanobis_error,
    match_maps,
    pair_fit,
    pair_mahalanobis2,
    profiled_error,
    weighted_procrustes,
)
from agent.models.landmark_map import LandmarkMap
from tests.map_generators import random_covs, transformed

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)


@st.composite
def map_pairs(draw, noise: bool):
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(3, 12))
    rng = np.random.default_rng(seed)
    ids = [f"L{i}" for i in range(n)]
    means = rng.uniform(-5, 5, size=(n, 2))
    current = LandmarkMap(ids, means, random_covs(rng, n))
    theta = draw(st.floats(-np.pi + 1e-6, np.pi - 1e-6))
    t_m = rng.uniform(-20, 20, size=2)
    stored = transformed(current, theta, t_m)
    if noise:
        stored = LandmarkMap(ids, stored.means_m + rng.normal(scale=0.2, size=(n, 2)), random_covs(rng, n))
    return current, stored, theta, t_m, rng


@PROPERTY
@given(map_pairs(noise=False))
def test_closed_form_recovers_the_transform_without_noise(case):
    current, stored, theta, t_m, _ = case
    for method in ("closed-form", "mahalanobis"):
        r = match_maps(current, stored, method)
        assert abs(np.angle(np.exp(1j * (r.theta_rad - theta)))) < 1e-9
        np.testing.assert_allclose(r.T_m, t_m, atol=1e-9)
        assert 0.0 <= r.score < 1e-9
        assert r.residual_m < 1e-9
        assert not r.degenerate


@PROPERTY
@given(map_pairs(noise=True))
def test_refined_error_never_above_the_closed_form_seed(case):
    current, stored, *_ = case
    batch, _ = batch_from_maps(current, stored)
    theta0, t0, _ = closed_form_alignment(batch)
    seed_w = mahalanobis_error(batch, theta0, t0)[0]
    refined = match_maps(current, stored, "mahalanobis")
    assert refined.score <= seed_w + 1e-12
    # The lower bound used to screen a database really is below the minimum.
    assert error_lower_bound(batch)[0] <= refined.score + 1e-9


@PROPERTY
@given(map_pairs(noise=True))
def test_error_does_not_depend_on_landmark_order(case):
    current, stored, _, _, rng = case
    perm = rng.permutation(len(current))
    shuffled = LandmarkMap([current.ids[i] for i in perm], current.means_m[perm], current.covs_m2[perm])
    for method in ("closed-form", "mahalanobis"):
        a, b = match_maps(current, stored, method), match_maps(shuffled, stored, method)
        assert b.score == pytest.approx(a.score, rel=1e-7, abs=1e-10)
        assert b.theta_rad == pytest.approx(a.theta_rad, abs=1e-6)


@PROPERTY
@given(map_pairs(noise=True))
def test_a_map_against_itself_has_zero_error(case):
    current = case[0]
    for method in ("closed-form", "mahalanobis"):
        r = match_maps(current, current, method)
        assert r.score == pytest.approx(0.0, abs=1e-12)
        assert r.theta_rad == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(r.T_m, 0.0, atol=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_minimiser_is_global_against_a_dense_grid(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    ids = [f"L{i}" for i in range(n)]
    current = LandmarkMap(ids, rng.uniform(-3, 3, (n, 2)), random_covs(rng, n, 0.3))
    stored = transformed(current, rng.uniform(-np.pi, np.pi), rng.uniform(-5, 5, 2))
    stored = LandmarkMap(ids, stored.means_m + rng.normal(scale=0.4, size=(n, 2)), random_covs(rng, n, 0.3))
    batch, _ = batch_from_maps(current, stored)
    grid = np.linspace(-np.pi, np.pi, 100_001)
    # For each θ of the grid, profiled_error uses the optimal T (closed form in T for fixed θ).
    w_grid, _ = profiled_error(batch.take(np.zeros(grid.size, dtype=int)), grid)
    refined = match_maps(current, stored, "mahalanobis")
    assert refined.score <= w_grid.min() + 1e-7
    assert refined.score >= w_grid.min() - 1e-3 * max(1.0, w_grid.min())


def test_profiled_error_matches_a_direct_minimisation_over_translation():
    rng = np.random.default_rng(3)
    ids = ["A", "B", "C", "D"]
    current = LandmarkMap(ids, rng.uniform(-2, 2, (4, 2)), random_covs(rng, 4))
    stored = LandmarkMap(ids, rng.uniform(-2, 2, (4, 2)), random_covs(rng, 4))
    batch, _ = batch_from_maps(current, stored)
    theta = np.array([0.4])
    w_star, t_star = profiled_error(batch, theta)
    assert mahalanobis_error(batch, theta, t_star)[0] == pytest.approx(w_star[0], rel=1e-12)
    for d in rng.normal(scale=0.05, size=(20, 2)):
        assert mahalanobis_error(batch, theta, t_star + d)[0] > w_star[0]


def test_too_few_pairs_is_no_match_and_unshared_ids_are_ignored():
    a = LandmarkMap.isotropic(["A", "B", "X"], [[0, 0], [1, 0], [5, 5]], 0.1)
    b = LandmarkMap.isotropic(["A", "Y"], [[0, 0], [1, 1]], 0.1)
    assert match_maps(a, b, n_min=2) is None
    c = LandmarkMap.isotropic(["B", "A", "Z"], [[1, 0], [0, 0], [9, 9]], 0.1)
    r = match_maps(a, c)
    assert r.n_pairs == 2 and set(r.pair_ids) == {"A", "B"}
    assert r.score == pytest.approx(0.0, abs=1e-12)


def test_coincident_points_give_a_defined_angle_and_a_flag():
    a = LandmarkMap.isotropic(["A", "B", "C"], [[1, 1], [1, 1], [1, 1]], 0.1)
    b = LandmarkMap.isotropic(["A", "B", "C"], [[3, 2], [3, 2], [3, 2]], 0.1)
    for method in ("closed-form", "mahalanobis"):
        r = match_maps(a, b, method)
        assert r.degenerate
        assert np.isfinite(r.theta_rad) and np.all(np.isfinite(r.T_m))
        assert r.score == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(r.residuals_m, 0.0, atol=1e-12)


def test_per_landmark_residuals_point_at_the_moved_landmark():
    ids = ["A", "B", "C", "D", "E"]
    pos = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 3]], float)
    a = LandmarkMap.isotropic(ids, pos, 0.05)
    moved = pos.copy()
    moved[2] += [0.5, 0.0]
    r = match_maps(a, LandmarkMap.isotropic(ids, moved, 0.05), "mahalanobis")
    assert r.pair_ids[int(np.argmax(r.residuals_m))] == "C"
    assert r.mahalanobis2.shape == (5,)
    assert r.mahalanobis2.sum() / 5 == pytest.approx(r.score, rel=1e-9)


def _random_batch(rng: np.random.Generator, b: int, k: int) -> PairBatch:
    """b problems of up to k pairs (some padded), noisy rotated copies with random covariances."""
    current = rng.uniform(-4, 4, (b, k, 2))
    turn = rng.uniform(-np.pi, np.pi, b)
    c, s = np.cos(turn)[:, None], np.sin(turn)[:, None]
    stored = np.stack([c * current[..., 0] - s * current[..., 1], s * current[..., 0] + c * current[..., 1]], -1)
    stored += rng.uniform(-20, 20, (b, 1, 2)) + rng.normal(scale=0.3, size=(b, k, 2))
    mask = rng.random((b, k)) < 0.85
    mask[:, :3] = True
    cov_l, cov_lp = (cov_triples(random_covs(rng, b * k)).reshape(b, k, 3) * mask[..., None] for _ in range(2))
    return PairBatch(current * mask[..., None], stored * mask[..., None], cov_l, cov_lp, mask)


def test_pair_fit_agrees_with_the_complex_form_of_the_profile():
    rng = np.random.default_rng(4)
    batch = _random_batch(rng, 30, 8)
    theta = rng.uniform(-np.pi, np.pi, 30)
    T = rng.normal(size=(30, 2))
    d2, log_det = pair_fit(batch, theta, T)
    # The profile keeps points and covariances as complex numbers: an independent computation.
    profile = _Profile.of(batch)
    shift = T[:, 0] + 1j * T[:, 1]
    _, profile_d2, profile_log_det = profile.fit(theta, shift)
    np.testing.assert_allclose(d2, profile_d2.T, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(log_det, profile_log_det.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(d2, pair_mahalanobis2(batch, theta, T))
    np.testing.assert_array_equal(log_det, combined_log_det(batch, theta))
    assert np.all(d2[~batch.mask] == 0) and np.all(log_det[~batch.mask] == 0)


def test_weighted_procrustes_gives_the_same_fit_with_pairs_first_or_last():
    rng = np.random.default_rng(5)
    w = rng.random((9, 50)) * (rng.random((9, 50)) < 0.8)
    lx, ly = rng.uniform(-4, 4, (9, 1)), rng.uniform(-4, 4, (9, 1))
    lpx, lpy = rng.uniform(-4, 4, (9, 50)) + 1e3, rng.uniform(-4, 4, (9, 50))
    first = weighted_procrustes(w, lx, ly, lpx, lpy, axis=0)
    last = weighted_procrustes(w.T, lx.T, ly.T, lpx.T, lpy.T, axis=-1)
    for a, b in zip(first, last, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="axis"):
        weighted_procrustes(w[None], lx[None], ly[None], lpx[None], lpy[None], axis=1)
