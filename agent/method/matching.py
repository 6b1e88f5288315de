"""Matching two landmark maps (paper §4): association, closed-form alignment, true Mahalanobis error.

Everything here works on a batch of B matching problems at once, so that one current map is
compared with a whole database in a few numpy passes (and a single match is a batch of one).

A batch holds, for each problem b, up to k associated pairs (l_i in the current map, l'_i in the
stored map), padded to a rectangle and marked by `mask`. Covariances are stored compactly as
(xx, xy, yy) triples, which makes rotating them (eq. 3) and inverting them cheap.

The error W(θ, T) of eq. 1–3 is minimised in two steps: for a fixed θ the optimal T is a
weighted least-squares solution in closed form, so W is "profiled" down to a function of θ
alone, W*(θ) = min_T W(θ, T); W* is then minimised by safeguarded Newton steps seeded with the
closed-form θ of eq. 6, its derivatives in closed form too (_Profile.newton_terms). Every accepted
step lowers W*, so the result is never worse than the seed.

Where both maps know a pair's facing φ (the direction its face points), the pair's d² gains
e_φ² / v_φ with e_φ = wrap(φ_l + θ − φ'_l) and v_φ the sum of both variances (facing_columns): the
alignment turns the facing too, so a map that fits by positions only after a half turn (landmarks
nearly on a line, spaced alike in both directions) does not fit by its facings. T does not enter
that term. Where no pair knows a facing, it is left out: not a single operation more.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agent.models.landmark_map import LandmarkMap

_DEGENERATE_SPREAD_M2 = 1e-12  # below this Σ|p_i|², the points coincide and θ is not observable
_NEWTON_MAX_STEP_RAD = 0.5
_NEWTON_TOL_RAD = 1e-10
# Refinement stops where a Newton step promises to lower W* by less than this share of it: W* to
# twelve digits, a thousand times finer than any result is compared (1e-9) and far finer than a
# decision reads it. One evaluation's rounding is about 1e-15 of W* (measured near the optimum of
# near-duplicate and random maps), so a promise above the tolerance can still be confirmed by
# comparing values. (At 1e-14 the last few maps of a batch took one more evaluation for the last
# two digits: a fifth of the refinement's time on the near-duplicate benchmark.)
_W_TOLERANCE = 1e-12
_NEWTON_MAX_PROBES = 40  # Newton converges in a handful; a rejected step is halved to below _NEWTON_TOL_RAD in 33


@dataclass(frozen=True)
class PairBatch:
    """B matching problems with up to k associated landmark pairs each.

    l_m, lp_m: (B, k, 2) positions in the current map and in the stored map (m).
    cov_l, cov_lp: (B, k, 3) their covariances as (xx, xy, yy) (m²).
    mask: (B, k) True where a pair exists. Padded entries hold zeros.
    facing_gap_rad, facing_var_rad2: (B, k) φ_l − φ'_l, the facing in the current map less that in
    the stored map (rad), and the sum of their variances (rad²), NaN where either map does not know
    the facing (and on padding); None (the default): no pair knows it (see facing_columns).
    """

    l_m: np.ndarray
    lp_m: np.ndarray
    cov_l: np.ndarray
    cov_lp: np.ndarray
    mask: np.ndarray
    facing_gap_rad: np.ndarray | None = None
    facing_var_rad2: np.ndarray | None = None

    @property
    def n_pairs(self) -> np.ndarray:
        """(B,) number of associated pairs per problem."""
        n: np.ndarray = self.mask.sum(axis=1)
        return n

    def take(self, rows: np.ndarray) -> PairBatch:
        """The sub-batch of problems `rows`."""
        gap, var = self.facing_gap_rad, self.facing_var_rad2
        return PairBatch(self.l_m[rows], self.lp_m[rows], self.cov_l[rows], self.cov_lp[rows],
                         self.mask[rows], None if gap is None else gap[rows], None if var is None else var[rows])


@dataclass(frozen=True)
class MatchResult:
    """The alignment of the current map onto one stored map and how well it fits.

    theta_rad, T_m: rotation and translation taking current-map coordinates into the stored
    map's frame (eq. 2). score: W of eq. 1 (dimensionless mean squared Mahalanobis distance).
    residual_m: mean Euclidean distance of the aligned pairs. pair_ids: the associated landmark
    ids; residuals_m and mahalanobis2: per pair. degenerate: θ was not observable (coincident
    points) and was set to 0.
    """

    theta_rad: float
    T_m: np.ndarray
    score: float
    residual_m: float
    n_pairs: int
    pair_ids: tuple[str, ...]
    residuals_m: np.ndarray
    mahalanobis2: np.ndarray
    degenerate: bool
    method: str


_TRIPLE_ENTRIES = np.array([0, 1, 3])  # xx, xy, yy of a 2×2 matrix read row by row


def cov_triples(covs_m2: np.ndarray) -> np.ndarray:
    """(..., 2, 2) covariances → (..., 3) triples (xx, xy, yy) (a new array)."""
    covs = np.asarray(covs_m2)
    # Each matrix as (xx, xy, yx, yy), of which one gather takes three: no stack of three views.
    triples: np.ndarray = covs.reshape(*covs.shape[:-2], 4).take(_TRIPLE_ENTRIES, axis=-1)
    return triples


def rotation(theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos θ and sin θ with a trailing axis, ready to broadcast over pairs."""
    theta = np.asarray(theta_rad, dtype=float)[..., None]
    return np.cos(theta), np.sin(theta)


def rotate_points(points_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """R(θ) p for (B, k, 2) points and (B,) angles."""
    c, s = rotation(theta_rad)
    x, y = points_m[..., 0], points_m[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def rotate_covs(cov: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """R(θ) Σ R(θ)ᵀ for (B, k, 3) triples, via the double-angle form of a 2×2 rotation."""
    c2, s2 = rotation(2.0 * np.asarray(theta_rad, dtype=float))
    a, b, d = cov[..., 0], cov[..., 1], cov[..., 2]
    mean, half = 0.5 * (a + d), 0.5 * (a - d)
    xx = mean + half * c2 - b * s2
    xy = half * s2 + b * c2
    return np.stack([xx, xy, 2.0 * mean - xx], axis=-1)


# einsum subscripts of a sum over the pairs of a product of n factors (n = 1 to 3), per pairs axis
# (weighted_procrustes): made once, not joined again on every call.
_PAIR_SUM_SUBSCRIPTS = {axis: {n: ",".join([term] * n) + "->..." for n in (1, 2, 3)}
                        for axis, term in ((0, "k..."), (-1, "...k"))}


def weighted_procrustes(w: np.ndarray, lx: np.ndarray, ly: np.ndarray, lpx: np.ndarray, lpy: np.ndarray,
                        axis: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Minimiser of Σ w_i |R(θ) l_i + T − l'_i|² (eq. 6–11; the paper's case is w_i = 1).

    Pairs run along `axis` (0: pairs first, or −1: pairs last) of every array: w (weights, zero
    on padded entries), lx, ly (current-map coordinates, m; size 1 on the problem axis when all
    problems share them) and lpx, lpy (stored-map coordinates, m). For a database screen,
    pairs-first (k, B) arrays with axis=0 are the fast layout: each sum then runs over k
    contiguous rows.
    Returns θ (B,), T (B, 2), the minimum value (B,) in m² × weight, and a (B,) flag that is
    True where the points coincide, θ is unobservable and is set to 0.
    """
    # Each sum of products over the pairs in one einsum: no temporary per product, which at
    # 100 000 stored maps costs more than the arithmetic (memory traffic, not flops).
    if axis not in (0, -1):
        raise ValueError(f"weighted_procrustes: pairs run along axis 0 or -1, not {axis}")
    subscripts = _PAIR_SUM_SUBSCRIPTS[axis]

    def total(*factors: np.ndarray) -> np.ndarray:
        summed: np.ndarray = np.einsum(subscripts[len(factors)], *factors)
        return summed

    def spread(a: np.ndarray) -> np.ndarray:
        return a[None] if axis == 0 else a[..., None]

    scale = np.maximum(total(w), 1e-300)
    l_bar = (total(w, lx) / scale, total(w, ly) / scale)  # eq. 9
    lp_bar = (total(w, lpx) / scale, total(w, lpy) / scale)
    # Centre first (eq. 10): sums of products of raw coordinates would cancel badly far from 0.
    px, py = lx - spread(l_bar[0]), ly - spread(l_bar[1])
    qx, qy = lpx - spread(lp_bar[0]), lpy - spread(lp_bar[1])
    along = total(w, px, qx) + total(w, py, qy)  # eq. 8, 11
    across = total(w, px, qy) - total(w, py, qx)
    spread_p = total(w, px, px) + total(w, py, py)
    spread_q = total(w, qx, qx) + total(w, qy, qy)
    degenerate = np.minimum(spread_p, spread_q) <= _DEGENERATE_SPREAD_M2 * scale
    theta = np.where(degenerate, 0.0, np.arctan2(across, along))  # eq. 6
    c, s = np.cos(theta), np.sin(theta)
    T = np.empty((*theta.shape, 2))
    T[..., 0] = lp_bar[0] - (c * l_bar[0] - s * l_bar[1])  # eq. 7
    T[..., 1] = lp_bar[1] - (s * l_bar[0] + c * l_bar[1])
    minimum = np.maximum(spread_p + spread_q - 2.0 * (c * along + s * across), 0.0)
    return theta, T, minimum, degenerate


def batch_procrustes(batch: PairBatch, weights: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`weighted_procrustes` over the pairs of a (problem-first) PairBatch."""
    cur, lp = batch.l_m, batch.lp_m
    return weighted_procrustes(weights, cur[..., 0], cur[..., 1], lp[..., 0], lp[..., 1])


def closed_form_alignment(batch: PairBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's closed form (eq. 6–7): unweighted least squares, exact without noise.

    Returns θ, T and the degenerate flag (coincident points)."""
    theta, T, _, degenerate = batch_procrustes(batch, batch.mask.astype(float))
    return theta, T, degenerate


def _combined_covs(batch: PairBatch, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Σ_i = R Σ_li Rᵀ + Σ'_li (eq. 3) as (B, k, 3) triples, and det Σ_i (B, k)."""
    cov = rotate_covs(batch.cov_l, theta_rad) + batch.cov_lp
    xx, xy, yy = cov[..., 0], cov[..., 1], cov[..., 2]
    det: np.ndarray = xx * yy - xy * xy
    return cov, det


def _inverse(cov: np.ndarray, det: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Λ_i = Σ_i⁻¹ of (B, k, 3) triples with their determinants, as (B, k, 3); zero on padding."""
    inv_det = np.divide(mask, det, out=np.zeros_like(det), where=mask)
    return np.stack([cov[..., 2] * inv_det, -cov[..., 1] * inv_det, cov[..., 0] * inv_det], axis=-1)


def _quad(lam: np.ndarray, x: np.ndarray) -> np.ndarray:
    """xᵀ Λ x per pair, for (…, 3) triples Λ and (…, 2) vectors x."""
    x0, x1 = x[..., 0], x[..., 1]
    d2: np.ndarray = lam[..., 0] * x0 * x0 + 2.0 * lam[..., 1] * x0 * x1 + lam[..., 2] * x1 * x1
    return d2


def pair_mahalanobis2(batch: PairBatch, theta_rad: np.ndarray, T_m: np.ndarray) -> np.ndarray:
    """x_iᵀ Σ_i⁻¹ x_i per pair (B, k), with x_i of eq. 2; zero on padding."""
    return pair_fit(batch, theta_rad, T_m)[0]


def combined_log_det(batch: PairBatch, theta_rad: np.ndarray) -> np.ndarray:
    """log det Σ_i (m⁴) of eq. 3 per pair (B, k); zero on padding."""
    log_det: np.ndarray = np.log(np.where(batch.mask, _combined_covs(batch, theta_rad)[1], 1.0))
    return log_det


def pair_fit(batch: PairBatch, theta_rad: np.ndarray, T_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x_iᵀ Σ_i⁻¹ x_i (x_i of eq. 2) and log det Σ_i (m⁴) per pair (B, k) at θ (B,), T (B, 2), from
    one rotation of the covariances; both zero on padding. Where both maps know a pair's facing,
    its e_φ² / v_φ is added to d² and log v_φ to log det (see facing_columns)."""
    cov, det = _combined_covs(batch, theta_rad)
    x = rotate_points(batch.l_m, theta_rad) + T_m[:, None, :] - batch.lp_m
    log_det: np.ndarray = np.log(np.where(batch.mask, det, 1.0))
    d2 = _quad(_inverse(cov, det, batch.mask), x)
    if batch.facing_gap_rad is not None and batch.facing_var_rad2 is not None:
        turn, weight = facing_columns(batch.facing_gap_rad, batch.facing_var_rad2)
        if turn is not None and weight is not None:
            d2 = d2 + facing_d2(turn, weight, np.exp(1j * np.asarray(theta_rad, dtype=float))[:, None])
            log_det = log_det + facing_log_var(weight)
    return d2, log_det


def facing_columns(gap_rad: np.ndarray, var_rad2: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The facing term of W for pairs whose facing both maps know, from the gaps φ_l − φ'_l (rad) and
    the summed variances v_φ (rad², NaN where unknown), any shape: (e^{i(φ_l − φ'_l)}, 1 / v_φ), and
    (1, 0) where unknown, so that the facing error of a pair at rotation z = e^{iθ} is
    e_φ = arg(z · e^{i(φ_l − φ'_l)}) = wrap(φ_l + θ − φ'_l) (the alignment turns the facing too) and its
    term in n·W is e_φ² / v_φ. (None, None) where no pair knows a facing: the term is left out."""
    known = np.isfinite(var_rad2)
    if not known.any():
        return None, None
    turn: np.ndarray = np.where(known, np.exp(1j * np.where(known, gap_rad, 0.0)), 1.0)
    weight: np.ndarray = np.divide(1.0, var_rad2, out=np.zeros(known.shape), where=known)
    return turn, weight


def facing_errors(turn: np.ndarray, z: np.ndarray) -> np.ndarray:
    """e_φ = wrap(φ_l + θ − φ'_l) (rad) in (−π, π] at rotations z = e^{iθ} (see facing_columns)."""
    e: np.ndarray = np.angle(z * turn)
    return e


def facing_d2(turn: np.ndarray, weight: np.ndarray, z: np.ndarray) -> np.ndarray:
    """e_φ² / v_φ per pair at rotations z = e^{iθ}; 0 where the facing is unknown."""
    e = facing_errors(turn, z)
    d2: np.ndarray = weight * e * e
    return d2


def facing_log_var(weight: np.ndarray) -> np.ndarray:
    """log v_φ (rad²) where the facing is known (weight 1 / v_φ > 0), else 0."""
    log_var: np.ndarray = -np.log(weight, out=np.zeros(weight.shape), where=weight > 0)
    return log_var


def mahalanobis_error(batch: PairBatch, theta_rad: np.ndarray, T_m: np.ndarray) -> np.ndarray:
    """W(θ, T) of eq. 1, per problem (B,)."""
    W: np.ndarray = pair_mahalanobis2(batch, theta_rad, T_m).sum(axis=1) / np.maximum(batch.n_pairs, 1)
    return W


def complex_covs(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) covariance triples (xx, xy, yy) → their mean variance m (...) and anisotropy
    a = α + iβ (...), complex (m²): the 2×2 matrix m·I + [[α, β], [β, −α]] (see _Profile)."""
    xx, xy, yy = cov[..., 0], cov[..., 1], cov[..., 2]
    return 0.5 * (xx + yy), 0.5 * (xx - yy) + 1j * xy


@dataclass(frozen=True)
class PairColumns:
    """B matching problems with up to k pairs each, pairs first (k, B), in the complex form the
    refinement computes with (see _Profile): the layout a database gathers its candidates in.

    cur_m, sto_m: positions in the current and in the stored map as x + iy (m); var_m2: the mean
    variance of Σ_l + Σ' (m²); aniso_l, aniso_lp: the anisotropies of Σ_l and of Σ' (m², complex);
    mask: True where a pair exists. Every other array is zero where mask is not.
    facing_turn, facing_weight: the facing term's columns (facing_columns: 1 and 0 where the facing
    is unknown and off the pairs); None (the default): no pair knows a facing.
    """

    cur_m: np.ndarray
    sto_m: np.ndarray
    var_m2: np.ndarray
    aniso_l: np.ndarray
    aniso_lp: np.ndarray
    mask: np.ndarray
    facing_turn: np.ndarray | None = None
    facing_weight: np.ndarray | None = None

    @classmethod
    def of(cls, batch: PairBatch) -> PairColumns:
        """The columns of a (problem-first) PairBatch."""
        mask = batch.mask.T
        var_l, aniso_l = complex_covs(batch.cov_l.swapaxes(0, 1))
        var_lp, aniso_lp = complex_covs(batch.cov_lp.swapaxes(0, 1))
        cur, sto = batch.l_m.swapaxes(0, 1), batch.lp_m.swapaxes(0, 1)
        cur_m, sto_m, var_m2, a_l, a_lp = (np.where(mask, a, 0.0) for a in (
            cur[..., 0] + 1j * cur[..., 1], sto[..., 0] + 1j * sto[..., 1], var_l + var_lp, aniso_l, aniso_lp))
        turn = weight = None
        if batch.facing_gap_rad is not None and batch.facing_var_rad2 is not None:
            var_phi = np.where(mask, batch.facing_var_rad2.T, np.nan)
            turn, weight = facing_columns(batch.facing_gap_rad.T, var_phi)
        return cls(cur_m, sto_m, var_m2, a_l, a_lp, np.ascontiguousarray(mask),
                   None if turn is None else np.ascontiguousarray(turn),
                   None if weight is None else np.ascontiguousarray(weight))

    @functools.cached_property
    def n_pairs(self) -> np.ndarray:
        """(B,) number of associated pairs per problem (counted at the first use: the profile, the
        refinement and its outlier budget all read it)."""
        n: np.ndarray = np.add.reduce(self.mask, axis=0)  # count_nonzero along an axis costs several calls
        return n

    def take(self, rows: np.ndarray) -> PairColumns:
        """The problems `rows` (indices), in C order as the profile wants them (a[:, rows] is not)."""
        def pick(a: np.ndarray) -> np.ndarray:
            return a.take(rows, axis=1)  # the method: np.take is a Python wrapper around it

        turn, weight = self.facing_turn, self.facing_weight
        return PairColumns(pick(self.cur_m), pick(self.sto_m), pick(self.var_m2), pick(self.aniso_l),
                           pick(self.aniso_lp), pick(self.mask), None if turn is None else pick(turn),
                           None if weight is None else pick(weight))

    def with_mask(self, mask: np.ndarray) -> PairColumns:
        """The same problems with only the pairs of `mask` (k, B), a subset of this mask."""
        cur_m, sto_m, var_m2, a_l, a_lp = (np.where(mask, a, 0.0) for a in (
            self.cur_m, self.sto_m, self.var_m2, self.aniso_l, self.aniso_lp))
        weight = None if self.facing_weight is None else np.where(mask, self.facing_weight, 0.0)
        return PairColumns(cur_m, sto_m, var_m2, a_l, a_lp, mask, self.facing_turn, weight)


class _Optimum(NamedTuple):
    """W*(θ) (..., B) and T* (..., B) (m, as x + iy) at some rotations z = e^{iθ}, and what they were
    computed from (see _Profile._optimum): t the centred translation (..., B); per pair (..., k, B)
    zp = z p_i (m), u = u_i (m), turned = z² a_l (m², the anisotropy of R Σ_l Rᵀ), m_w and a_w the mean and
    anisotropy parts of Λ_i (m⁻²), lam_u = Λ_i u_i (m⁻¹); h, b (..., B) those of H = Σ Λ_i and inv_h_det
    1 / det H; facing_we, facing_d2 (..., k, B) e_φ / v_φ and e_φ² / v_φ per pair (rad⁻¹, 1), None where no
    pair knows a facing. (This and _Profile are named tuples: built on every Newton evaluation, they build in a
    third of the time a frozen dataclass takes.)"""

    W: np.ndarray
    T: np.ndarray
    t: np.ndarray
    zp: np.ndarray
    u: np.ndarray
    turned: np.ndarray
    m_w: np.ndarray
    a_w: np.ndarray
    lam_u: np.ndarray
    h: np.ndarray
    b: np.ndarray
    inv_h_det: np.ndarray
    facing_we: np.ndarray | None
    facing_d2: np.ndarray | None

    def lam_x(self) -> np.ndarray:
        """Λ_i x_i (m⁻¹) per pair at the optimal translation, x_i = u_i + t."""
        lam_x: np.ndarray = self.m_w * self.t
        lam_x -= self.a_w * self.t.conj()
        lam_x += self.lam_u
        return lam_x

    def pair_mahalanobis2(self) -> np.ndarray:
        """x_iᵀ Λ_i x_i (with e_φ² / v_φ where the facing is known) per pair at the optimal translation;
        zero off the pairs."""
        d2: np.ndarray = ((self.u + self.t).conj() * self.lam_x()).real
        if self.facing_d2 is not None:
            d2 += self.facing_d2
        return d2


class _Profile(NamedTuple):
    """W*(θ) of B problems with its θ-free parts computed once; arrays pairs-first (k, B) unless noted.

    Points are complex numbers x + iy, so that R(θ) p = e^{iθ} p. A 2×2 covariance is
    m·I + [[α, β], [β, −α]]: its mean variance m does not rotate, its anisotropy a = α + iβ
    turns by 2θ (R Σ Rᵀ has anisotropy e^{2iθ} a); its determinant is m² − |a|², its inverse
    (m·I − [[α, β], [β, −α]]) / (m² − |a|²), and the anisotropic part maps a vector v to a·v̄.
    Σ_i = R Σ_l Rᵀ + Σ' has anisotropy z² a_l + a_lp (z = e^{iθ}) and so the determinant
    det_fixed + Re(z² cross), with det_fixed = m² − |a_l|² − |a_lp|² and cross = −2 a_l ā_lp: one
    complex product per pair and angle.

    p, q: current-map and stored-map positions centred on their means over the pairs, l_bar and
    lp_bar (B,); W* does not change when every u_i = R l_i − l'_i moves by the same vector (T
    absorbs it), and centring keeps its large sums from cancelling far from the origin.
    m: mean variance of Σ_i; a_l, a_lp: anisotropies of Σ_l and Σ'. Off the pairs everything is 0
    but det_fixed, which is 1, so that padding needs no guard (it weighs m / det Σ_i = 0).
    n: (B,) pairs, at least 1.
    facing_turn, facing_weight: the facing term (PairColumns), None where no pair knows a facing.
    Pairs first, because every evaluation sums over the pairs: a sum over k contiguous rows of B
    is a few vector additions, where a sum along a short last axis costs a loop step per problem.
    """

    p: np.ndarray
    q: np.ndarray
    m: np.ndarray
    a_l: np.ndarray
    a_lp: np.ndarray
    det_fixed: np.ndarray
    cross: np.ndarray
    l_bar: np.ndarray
    lp_bar: np.ndarray
    n: np.ndarray
    facing_turn: np.ndarray | None
    facing_weight: np.ndarray | None

    @classmethod
    def of(cls, batch: PairBatch) -> _Profile:
        return cls.of_columns(PairColumns.of(batch))

    @classmethod
    def of_columns(cls, c: PairColumns) -> _Profile:
        total = np.add.reduce
        n = np.maximum(c.n_pairs, 1.0)
        l_bar, lp_bar = total(c.cur_m, axis=0) / n, total(c.sto_m, axis=0) / n
        a_l, a_lp = c.aniso_l, c.aniso_lp
        det_fixed = c.var_m2 * c.var_m2 - _abs2(a_l) - _abs2(a_lp)
        return cls(np.where(c.mask, c.cur_m - l_bar, 0.0), np.where(c.mask, c.sto_m - lp_bar, 0.0), c.var_m2,
                   a_l, a_lp, np.where(c.mask, det_fixed, 1.0), -2.0 * a_l * a_lp.conj(), l_bar, lp_bar, n,
                   c.facing_turn, c.facing_weight)

    def take(self, rows: np.ndarray) -> _Profile:
        """The problems `rows` (indices), per pair in C order (a[:, rows] is not: every later op would stride)."""
        per_problem = {"l_bar", "lp_bar", "n"}
        return _Profile._make(value if value is None else value[rows] if name in per_problem
                              else value.take(rows, axis=1) for name, value in zip(self._fields, self, strict=True))

    def closed_form_theta(self) -> np.ndarray:
        """(B,) θ of the paper's closed form (eq. 6), arg Σ p̄_i q_i; 0 where the points coincide."""
        total = np.add.reduce
        spread = np.minimum(total(_abs2(self.p), axis=0), total(_abs2(self.q), axis=0))
        theta: np.ndarray = np.where(spread <= _DEGENERATE_SPREAD_M2 * self.n, 0.0,
                                     np.angle(total(self.p.conj() * self.q, axis=0)))
        return theta

    def error(self, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """W*(θ) and the minimising T (m, as x + iy) for angles θ of shape (..., B), both (..., B) (see _optimum)."""
        return self.error_at(np.exp(1j * np.asarray(theta_rad, dtype=float)))

    def error_at(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`error` at the rotations z = e^{iθ} (..., B)."""
        optimum = self._optimum(z[..., None, :])
        return optimum.W, optimum.T

    def newton_terms(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """W*(θ), the minimising T (m, as x + iy), dW*/dθ (rad⁻¹) and d²W*/dθ² (rad⁻²), each (B,), at the
        rotations z = e^{iθ} (B,): one evaluation, where differences would need three.

        With F(θ, t) = n·W(θ, t), x_i = u_i + t, y_i = Λ_i x_i and Σ'_i = dΣ_i/dθ (anisotropy
        A'_i = 2i s_i, s_i = z² a_l the turned anisotropy of Σ_l; the mean variance does not turn):
        envelope theorem: n·dW*/dθ = ∂F/∂θ at t* = Σ 2 y_iᵀ v_i − y_iᵀ Σ'_i y_i, v_i = dx_i/dθ = i z p_i;
        n·d²W*/dθ² = ∂²F/∂θ² − 2 cᵀ H⁻¹ c (t* moves with θ: dt*/dθ = −H⁻¹ c), where
        ∂²F/∂θ² = Σ 2 w_iᵀ Λ_i w_i − 2 y_iᵀ z p_i − y_iᵀ Σ''_i y_i with w_i = v_i − Σ'_i y_i, Σ''_i of
        anisotropy −4 s_i, and c = Σ Λ_i w_i = d(Σ Λ_i x_i)/dθ at fixed t.
        The facing term Σ e_φ² / v_φ (e_φ = wrap(φ_l + θ − φ'_l)) does not depend on t: it adds
        Σ 2 e_φ / v_φ to n·dW*/dθ and Σ 2 / v_φ to n·d²W*/dθ².
        """
        total = np.add.reduce
        o = self._optimum(z[None])
        y_conj = o.lam_x()
        np.conjugate(y_conj, out=y_conj)
        sy = o.turned * y_conj  # Σ'_i y_i = 2i·sy
        sy_y = sy * y_conj  # y_iᵀ Σ'_i y_i = −2 Im(sy_y), y_iᵀ Σ''_i y_i = −4 Re(sy_y)
        # w_i = i·r_i with r_i = z p_i − 2 sy_i: w_iᵀ Λ_i w_i = r_iᵀ Λ̃_i r_i and Λ_i w_i = i·Λ̃_i r_i, where
        # Λ̃_i is Λ_i with its anisotropy negated (a quarter turn flips the sign of an anisotropy).
        r = sy * -2.0
        r += o.zp
        r_conj = r.conj()
        flipped_r = o.m_w * r
        flipped_r += o.a_w * r_conj
        # Per pair: y_iᵀ v_i = −Im(yz), y_iᵀ z p_i = Re(yz) with yz = ȳ_i z p_i; slope = sy_y − yz holds
        # in Im the terms of dF/dθ and in Re two of those of ∂²F/∂θ².
        yz = np.multiply(y_conj, o.zp, out=y_conj)  # in ȳ's memory: ȳ is not needed after
        slope = np.subtract(sy_y, yz, out=yz)
        grad = total(slope.imag, axis=0)
        r_conj *= flipped_r
        r_conj += sy_y
        r_conj += slope
        f_thth = total(r_conj.real, axis=0)
        c = total(flipped_r, axis=0)  # Σ Λ_i w_i = i·c; cᵀ H⁻¹ c below has the i's cancelled
        c_conj = c.conj()
        c_h_c = (o.h * (c * c_conj).real - (o.b * c_conj * c_conj).real) * o.inv_h_det
        if o.facing_we is not None and self.facing_weight is not None:
            grad += total(o.facing_we, axis=0)
            f_thth += total(self.facing_weight, axis=0)
        two_over_n = 2.0 / self.n
        return o.W, o.T, grad * two_over_n, (f_thth - c_h_c) * two_over_n

    def optimum(self, theta_rad: np.ndarray) -> _Optimum:
        """W*, T* and their per-pair terms at angles θ (B,) (see _optimum)."""
        return self._optimum(np.exp(1j * np.asarray(theta_rad, dtype=float))[None])

    def _optimum(self, z: np.ndarray) -> _Optimum:
        """W* and T* at the rotations z = e^{iθ} (..., 1 or k, B), with the per-pair terms they came from.

        n·W(θ, T) = Σ (u_i + t)ᵀ Λ_i (u_i + t) (u_i centred, t the centred translation) is
        quadratic in t; its minimum is at t* = −H⁻¹ g with H = Σ Λ_i and g = Σ Λ_i u_i, where
        n·W* = Σ u_iᵀ Λ_i u_i + gᵀ t*, plus the facing term Σ e_φ² / v_φ where facings are known.
        """
        # np.add.reduce rather than .sum: these arrays are small, and every call's overhead counts.
        total = np.add.reduce
        z_sq = z * z
        turned = z_sq * self.a_l
        # Multiplying by 1 / det rather than dividing: a complex array divided by a real one is slow.
        # In-place steps where a temporary is used once: at these sizes each new array costs as much
        # as the arithmetic.
        inv_det = np.add(self.det_fixed, (z_sq * self.cross).real)
        np.reciprocal(inv_det, out=inv_det)
        m_w = self.m * inv_det  # Λ_i = (m·I − A_i) / det Σ_i, A_i v = a_i v̄
        a_w = turned + self.a_lp
        a_w *= inv_det
        zp = z * self.p
        u = zp - self.q
        u_conj = u.conj()
        lam_u = m_w * u
        lam_u -= a_w * u_conj
        g, h, b, inv_h_det, t = best_translation(lam_u, m_w, a_w)
        g_conj = g.conj()
        u_conj *= lam_u
        n_w = total(u_conj.real, axis=-2) + (g_conj * t).real
        facing_we = facing_pair_d2 = None
        if self.facing_turn is not None and self.facing_weight is not None:
            e = facing_errors(self.facing_turn, z)
            facing_we = self.facing_weight * e
            facing_pair_d2 = facing_we * e
            n_w += total(facing_pair_d2, axis=-2)
        # The translation of the uncentred problem: R l_i + T − l'_i = u_i + (T + R l̄ − l̄').
        z_problem = z[..., 0, :]
        T = t - z_problem * self.l_bar + self.lp_bar
        return _Optimum(np.maximum(n_w, 0.0) / self.n, T, t, zp, u, turned, m_w, a_w, lam_u, h, b, inv_h_det,
                        facing_we, facing_pair_d2)

    def fit(self, theta_rad: np.ndarray, T_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per pair, pairs-first (k, B), at θ (B,) and T (B,) (m, as x + iy): the residual x_i of
        eq. 2 (m, as x + iy), x_iᵀ Σ_i⁻¹ x_i and log det Σ_i (m⁴); the last two zero off the pairs.
        Where the facing is known, d² has e_φ² / v_φ added and log det log v_φ (rad²)."""
        z = np.exp(1j * np.asarray(theta_rad, dtype=float))
        aniso, det = self._combined(z)
        x = self.residuals(z, T_m)
        log_det: np.ndarray = np.log(det)  # off the pairs det = 1: log det 0
        d2 = self._mahalanobis2(x, aniso, det)
        if self.facing_turn is not None and self.facing_weight is not None:
            d2 += facing_d2(self.facing_turn, self.facing_weight, z)
            log_det += facing_log_var(self.facing_weight)
        return x, d2, log_det

    def residuals(self, z: np.ndarray, T_m: np.ndarray) -> np.ndarray:
        """x_i = R l_i + T − l'_i (k, B) for e^{iθ} z (B,) and T (B,), from the centred points."""
        x: np.ndarray = z * self.p - self.q + (T_m + z * self.l_bar - self.lp_bar)
        return x

    def _mahalanobis2(self, x: np.ndarray, aniso: np.ndarray, det: np.ndarray) -> np.ndarray:
        return complex_mahalanobis2(x, self.m, aniso, det)

    def _combined(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The anisotropy and the determinant of Σ_i = R Σ_l Rᵀ + Σ' (1 off the pairs), for
        e^{iθ} z broadcasting to (..., k, B)."""
        z_sq = z * z
        aniso = z_sq * self.a_l + self.a_lp
        det: np.ndarray = self.det_fixed + (z_sq * self.cross).real
        return aniso, det


def best_translation(lam_u: np.ndarray, m_w: np.ndarray, a_w: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The translation t* = −H⁻¹ g that minimises Σ (u_i + t)ᵀ Λ_i (u_i + t), from the pairs' Λ_i u_i
    (lam_u, m⁻¹, as x + iy) and Λ_i = m_w·I − A_i (A_i v = a_w v̄; m⁻²), pairs along axis −2 (zero
    off the pairs): (g = Σ Λ_i u_i, h and b of H = Σ Λ_i, 1 / det H, t*), reduced along that axis.

    H = h·I − [[Re b, Im b], [Im b, −Re b]], so H⁻¹ = (h·I + that) / (h² − |b|²)."""
    total = np.add.reduce  # rather than .sum: these arrays are small, and every call's overhead counts
    g, h, b = total(lam_u, axis=-2), total(m_w, axis=-2), total(a_w, axis=-2)
    inv_h_det = 1.0 / (h * h - (b.real**2 + b.imag**2))
    t = -(h * g + b * g.conj()) * inv_h_det
    return g, h, b, inv_h_det, t


def complex_mahalanobis2(x: np.ndarray, m: np.ndarray, aniso: np.ndarray, det: np.ndarray) -> np.ndarray:
    """xᵀ Σ⁻¹ x of residuals x (m, as x + iy) under Σ = m·I + [[α, β], [β, −α]] of mean variance m,
    anisotropy α + iβ and determinant det (m², m², m⁴; see _Profile), elementwise."""
    x_conj = x.conj()
    d2: np.ndarray = (x_conj * (m * x - aniso * x_conj)).real / det
    return d2


def _abs2(z: np.ndarray) -> np.ndarray:
    """|z|² of complex z as x² + y²: no square root, as np.abs(z) ** 2 would take."""
    sq: np.ndarray = z.real**2 + z.imag**2
    return sq


def profiled_error(batch: PairBatch, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """W*(θ) = min_T W(θ, T) and the minimising T (B, 2), per problem (see _Profile.error)."""
    W, T = _Profile.of(batch).error(theta_rad)
    return W, _xy(T)


def _xy(z: np.ndarray) -> np.ndarray:
    """Complex x + iy as (..., 2) real (a view of the same numbers: complex128 is two float64)."""
    xy: np.ndarray = np.ascontiguousarray(z, dtype=complex).view(np.float64).reshape(*np.shape(z), 2)
    return xy


def error_lower_bound(batch: PairBatch) -> np.ndarray:
    """A lower bound of min over (θ, T) of W, per problem, at the cost of one closed form.

    λ_max(R Σ_l Rᵀ + Σ') ≤ λ_max(Σ_l) + λ_max(Σ') for every θ, so with w_i = 1 / that bound,
    x_iᵀ Σ_i⁻¹ x_i ≥ w_i |x_i|², and the weighted closed form minimises the right-hand side.
    Used to skip refining stored maps that cannot be among the best two.
    """
    w = bound_weights(batch.mask, largest_eigenvalue(batch.cov_l), largest_eigenvalue(batch.cov_lp))
    bound: np.ndarray = batch_procrustes(batch, w)[2] / np.maximum(batch.n_pairs, 1)
    return bound


def bound_weights(mask: np.ndarray, lam_l: np.ndarray, lam_lp: np.ndarray) -> np.ndarray:
    """w_i = 1 / (λ_max(Σ_li) + λ_max(Σ'_li)) on real pairs, 0 on padding (see error_lower_bound)."""
    w: np.ndarray = np.divide(mask, lam_l + lam_lp, out=np.zeros(mask.shape), where=mask)
    return w


def largest_eigenvalue(cov: np.ndarray) -> np.ndarray:
    """λ_max of (..., 3) covariance triples."""
    xx, xy, yy = cov[..., 0], cov[..., 1], cov[..., 2]
    lam: np.ndarray = 0.5 * (xx + yy) + np.sqrt((0.5 * (xx - yy)) ** 2 + xy * xy)
    return lam


def refine(batch: PairBatch, theta0_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise W*(θ) from θ0 by safeguarded Newton steps; returns θ, T, W (per problem).

    All problems still moving take their step together, one evaluation of W* per step (the
    value at the new θ and the derivatives for the next step, `_newton_probe`). A step is kept
    only where it lowers W*, else it is halved, so the result is never above W*(θ0) ≤ W(θ0, T0)
    for any T0. A problem stops when its next step is below _NEWTON_TOL_RAD (halved so far
    without lowering W*, or promising a decrease below _W_TOLERANCE of W*); every problem stops
    after _NEWTON_MAX_PROBES evaluations.
    """
    theta, T, W = _refine(_Profile.of(batch), theta0_rad)
    return theta, _xy(T), W


def _refine(problems: _Profile, theta0_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    theta = np.array(theta0_rad, dtype=float)
    f, T, step = _newton_probe(problems, theta)
    # The problems still moving are `rows` of the result; their θ, W* and T* are kept packed beside
    # the profile (at, f_at, T_at) and written back at a re-pack and at the end: a step costs no scatter.
    rows, at, f_at, T_at = np.arange(theta.size), theta, f, T
    for _ in range(_NEWTON_MAX_PROBES):
        live = np.abs(step) >= _NEWTON_TOL_RAD
        n_live = np.count_nonzero(live)
        if n_live == 0:
            break
        if 2 * n_live <= live.size:
            # Re-pack once at most half still move: the copy costs less than the half of a step it saves.
            theta[rows], f[rows], T[rows] = at, f_at, T_at
            moving = live.nonzero()[0]
            problems = problems.take(moving)
            rows, at, f_at, T_at, step, live = (rows[moving], at[moving], f_at[moving], T_at[moving], step[moving],
                                                live[moving])
        elif n_live < live.size:
            step = step * live  # the stopped ones stand still until the next re-pack
        trial = at + step
        f_trial, T_trial, step_trial = _newton_probe(problems, trial)
        better = f_trial < f_at
        if better.all():  # the common case, every problem one Newton step further: no selection
            at, f_at, T_at, step = trial, f_trial, T_trial, step_trial
        else:
            at, f_at = np.where(better, trial, at), np.where(better, f_trial, f_at)
            T_at = np.where(better, T_trial, T_at)
            step = np.where(better, step_trial, 0.5 * step)
    theta[rows], f[rows], T[rows] = at, f_at, T_at
    return theta, T, f


def _newton_probe(problems: _Profile, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """W*(θ), T* and the next Newton step (rad) at θ (B,), from one evaluation of W* and its derivatives.

    Where W* is not convex the step goes downhill by the largest step allowed; where the Newton
    step promises less than _W_TOLERANCE of W*, it is 0.
    """
    most = _NEWTON_MAX_STEP_RAD
    f, T, grad, curv = problems.newton_terms(np.exp(1j * theta_rad))
    convex = curv > 0
    newton = -grad / np.where(convex, curv, 1.0)
    newton = np.where(-0.5 * grad * newton > _W_TOLERANCE * f, np.minimum(np.maximum(newton, -most), most), 0.0)
    return f, T, np.where(convex, newton, -np.sign(grad) * most)


@dataclass(frozen=True)
class RobustFit:
    """What `robust_refine` found per problem: θ (B,), T (B, 2), W (B,), dropped (B, k) the pairs
    left out; and at that alignment, over every pair (dropped or not), d2 (B, k) x_iᵀ Σ_i⁻¹ x_i and
    log_det (B, k) log det Σ_i (m⁴), both zero on padding, and residual_m (B,) the mean Euclidean
    residual (m) of the pairs kept."""

    theta: np.ndarray
    T: np.ndarray
    W: np.ndarray
    dropped: np.ndarray
    d2: np.ndarray
    log_det: np.ndarray
    residual_m: np.ndarray


def robust_refine(pairs: PairBatch | PairColumns, outlier_d2: float, max_fraction: float, min_inliers: int,
                  theta0_rad: np.ndarray | None = None) -> RobustFit:
    """`refine`, then drop the worst pair while its Mahalanobis distance d² exceeds outlier_d2.

    A stored map may disagree with the world in a landmark or two (moved since, or surveyed
    wrong); one such pair would dominate W and reject the right map. Up to max_fraction of the
    pairs (keeping min_inliers) are dropped, one per round, each round re-aligned without them.
    The score is the truncated quadratic W = (Σ_inliers d² + n_dropped · outlier_d2) / n, so a
    dropped pair still costs as much as the worst acceptable one: a map that differs by a moved
    landmark never fits as well as the map without the difference.
    outlier_d2 <= 0 drops nothing. theta0_rad: the starting θ (B,); None: the closed form (eq. 6).
    The fit per pair comes from the same pass (a caller judging the evidence needs no other).
    """
    columns = pairs if isinstance(pairs, PairColumns) else PairColumns.of(pairs)
    problems = _Profile.of_columns(columns)
    theta, T, _ = _refine(problems, problems.closed_form_theta() if theta0_rad is None else theta0_rad)
    # Pairs first (k, B) from here on, as the profile keeps them.
    x, d2, log_det = problems.fit(theta, T)
    n = columns.n_pairs
    # d² of the pairs kept (0 where dropped), the pairs kept and how many were dropped, per problem.
    inlier_d2, kept, n_dropped = d2, columns.mask, np.zeros_like(n)
    if outlier_d2 > 0 and (d2 > outlier_d2).any():  # else there is nothing to drop
        inlier_d2, kept, n_dropped = _drop_outliers(columns, theta, T, d2, outlier_d2,
                                                    _outlier_budget(n, max_fraction, min_inliers))
    W = (np.add.reduce(inlier_d2, axis=0) + n_dropped * max(outlier_d2, 0.0)) / np.maximum(n, 1)
    moved = n_dropped.nonzero()[0]
    if moved.size:  # re-aligned without their dropped pairs: every pair's fit at the new alignment
        x[:, moved], d2[:, moved], log_det[:, moved] = problems.take(moved).fit(theta[moved], T[moved])
    residual_m = np.add.reduce(np.abs(x) * kept, axis=0) / np.maximum(n - n_dropped, 1)
    return RobustFit(theta, _xy(T), W, (columns.mask != kept).T, d2.T, log_det.T, residual_m)


def _drop_outliers(columns: PairColumns, theta: np.ndarray, T: np.ndarray, d2: np.ndarray, outlier_d2: float,
                   budget: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """robust_refine's rounds: drop each problem's worst pair while its d² exceeds outlier_d2 > 0 and
    its budget (B,) allows, re-aligning θ (B,) and T (B,) in place without it. From the fit d2 (k, B)
    of every pair, returns the d² of the pairs kept (0 where dropped), the pairs kept (k, B) and
    the number dropped (B,)."""
    inlier_d2, kept, n_dropped = d2.copy(), columns.mask.copy(), np.zeros_like(budget)
    problem_ids = np.arange(budget.size)
    for _ in range(int(budget.max(initial=0))):
        # d² ≥ 0, and 0 on padding and on the pairs dropped: those never exceed outlier_d2 > 0.
        worst = inlier_d2.argmax(axis=0)
        rows = ((inlier_d2[worst, problem_ids] > outlier_d2) & (n_dropped < budget)).nonzero()[0]
        if rows.size == 0:
            break
        kept[worst[rows], rows] = False
        n_dropped[rows] += 1
        sub = _Profile.of_columns(columns.take(rows).with_mask(kept[:, rows]))
        theta[rows], T[rows], _ = _refine(sub, theta[rows])
        inlier_d2[:, rows] = sub.fit(theta[rows], T[rows])[1]
    return inlier_d2, kept, n_dropped


def mean_residuals_m(pairs: PairColumns, theta_rad: np.ndarray, T_m: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """(B,) the mean Euclidean residual |x_i| (m) of the pairs `kept` (k, B) at θ (B,) and T (B, 2); where θ is
    NaN, at the paper's closed form (eq. 6–7), as the residual of a map that was never refined is reported."""
    problems = _Profile.of_columns(pairs)
    missing = np.isnan(theta_rad)
    z = np.exp(1j * np.where(missing, problems.closed_form_theta(), theta_rad))
    # The closed form's T (eq. 7) takes the mean of l_i onto that of l'_i.
    T = np.where(missing, problems.lp_bar - z * problems.l_bar, T_m[:, 0] + 1j * T_m[:, 1])
    mean_m: np.ndarray = np.add.reduce(np.abs(problems.residuals(z, T)) * kept, axis=0) / np.maximum(
        np.add.reduce(kept, axis=0), 1)
    return mean_m


def _outlier_budget(n_pairs: np.ndarray, max_fraction: float, min_inliers: int) -> np.ndarray:
    """(B,) how many pairs robust_refine may leave out: max_fraction of them, keeping min_inliers."""
    budget: np.ndarray = np.minimum(np.floor(n_pairs * max_fraction), np.maximum(n_pairs - min_inliers, 0)).astype(int)
    return budget


def batch_from_maps(current: LandmarkMap, stored: LandmarkMap) -> tuple[PairBatch, tuple[str, ...]]:
    """Associate by id (zero or one partner each) and pack the pairs as a batch of one."""
    stored_index = {lid: j for j, lid in enumerate(stored.ids)}
    pairs = [(i, stored_index[lid]) for i, lid in enumerate(current.ids) if lid in stored_index]
    i_cur = np.array([i for i, _ in pairs], dtype=int)
    i_sto = np.array([j for _, j in pairs], dtype=int)
    gap = var = None
    if current.has_facing.any() and stored.has_facing.any():  # NaN wherever either map lacks the facing
        gap = (current.facing_rad[i_cur] - stored.facing_rad[i_sto])[None]
        var = (current.facing_var_rad2[i_cur] + stored.facing_var_rad2[i_sto])[None]
    batch = PairBatch(
        current.means_m[i_cur][None], stored.means_m[i_sto][None],
        cov_triples(current.covs_m2[i_cur])[None], cov_triples(stored.covs_m2[i_sto])[None],
        np.ones((1, len(pairs)), dtype=bool), gap, var,
    )
    return batch, tuple(current.ids[i] for i in i_cur)


def isotropic(batch: PairBatch, sigma_m: float) -> PairBatch:
    """The same pairs with Σ_i = σ² I split evenly over both maps (the paper's eq. 5 model)."""
    cov = np.zeros_like(batch.cov_l)
    cov[..., 0] = cov[..., 2] = 0.5 * sigma_m**2
    cov *= batch.mask[..., None]
    return PairBatch(batch.l_m, batch.lp_m, cov, cov, batch.mask)


def solve(batch: PairBatch, method: str, sigma_m: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Align every problem of the batch; returns θ, T, W and the degenerate flags.

    method "closed-form": the paper's closed form, W of eq. 1 under Σ_i = σ² I (i.e. eq. 5 / σ²).
    method "mahalanobis": the true W of eq. 1–3, minimised from the closed-form seed.
    """
    theta, T, degenerate = closed_form_alignment(batch)
    if method == "closed-form":
        return theta, T, mahalanobis_error(isotropic(batch, sigma_m), theta, T), degenerate
    if method == "mahalanobis":
        theta, T, W = refine(batch, theta)
        return theta, T, W, degenerate
    raise ValueError(f"unknown matching method {method!r}; expected closed-form or mahalanobis")


def match_maps(current: LandmarkMap, stored: LandmarkMap, method: str = "mahalanobis",
               n_min: int = 2, sigma_m: float = 0.1) -> MatchResult | None:
    """Match two maps (paper §4). None when fewer than n_min landmarks are associated."""
    batch, pair_ids = batch_from_maps(current, stored)
    if len(pair_ids) < max(n_min, 1):
        return None
    theta, T, W, degenerate = solve(batch, method, sigma_m)
    model = isotropic(batch, sigma_m) if method == "closed-form" else batch
    x = rotate_points(batch.l_m, theta) + T[:, None, :] - batch.lp_m
    residuals = np.hypot(x[0, :, 0], x[0, :, 1])
    return MatchResult(
        float(theta[0]), T[0].copy(), float(W[0]), float(residuals.mean()), len(pair_ids), pair_ids,
        residuals, pair_mahalanobis2(model, theta, T)[0], bool(degenerate[0]), method,
    )
