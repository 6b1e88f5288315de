"""Environment identification (paper §3, §5): compare the current map with every stored map.

`MapIndex` packs the stored maps for vectorised matching, with an index by landmark id so that
maps sharing fewer than n_min ids are never touched. `identify` ranks the candidates and decides.

Decision (agent/method/evidence.py gives the model):
- `undefined`: no stored map shares at least `min_landmarks` associated landmarks (or the
  database is empty): no answer yet; confidence 0.
- Otherwise every candidate map gets its log-likelihood ratio against "a new place" — the
  associated pairs (a robust mixture: agreeing or changed), the current landmarks the map lacks,
  and the stored landmarks the robot should have seen and did not — and the posterior over
  {new place} ∪ {stored maps} follows.
- `identified`: the most likely map's posterior is at least `accept_posterior`; the confidence is
  that posterior: the probability that the environment named is the one the robot is in.
- `unknown`: otherwise; the reason says where the doubt lies (`poor-fit`: a new place is at least
  as likely as the best map; `ambiguous`: another stored map; `changed`: the best map fits but
  for some landmarks — a changed room, or a twin of it; `uncertain`: too little evidence yet).
  The confidence is the posterior of a new place: the probability that the place is not in the
  database.
`max_score` (an absolute ceiling on W) and `min_ratio` (second-best W over best W) remain as
optional extra guards; their defaults (null, 1) leave them off. The acceptance posterior and the
temperature of the evidence are chosen per database by `envid calibrate` for a target false-accept
rate.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.method.evidence import (
    EvidenceParams,
    changed_pairs,
    differs_somewhere,
    log_area_m2,
    log_likelihood_ratio,
    pair_log_density,
    pair_terms,
    posteriors,
)
from agent.method.matching import (
    PairBatch,
    PairColumns,
    best_translation,
    bound_weights,
    complex_covs,
    complex_mahalanobis2,
    cov_triples,
    facing_columns,
    isotropic,
    largest_eigenvalue,
    mean_residuals_m,
    pair_fit,
    robust_refine,
    weighted_procrustes,
)
from agent.method.patterns import FULL_PATTERNS, Landmarks, TriangleIndex, assignment_log_count, side_tolerance_sigmas
from agent.method.views import CameraViews
from agent.models.landmark_map import LandmarkMap
from agent.models.packed_maps import PackedMaps
from agent.types import EnvEstimate, EnvState, MatchScore

#: A map's twin forms: (δ, weight) pairs, weights summing to 1 (IdentifyParams.twin_forms).
TwinForms = tuple[tuple[float, float], ...]

METHODS = ("closed-form", "mahalanobis")
# Landmarks per CameraViews.in_view call: bounds its temporaries (landmarks × path points).
_IN_VIEW_BLOCK = 1024


@dataclass(frozen=True)
class IdentifyParams:
    """Thresholds of the decision (configs/agent.yaml, section `identify`).

    n_min: pairs needed to match a stored map at all (paper: 2).
    min_landmarks: associated landmarks needed for a decision (paper advises 3).
    max_score: largest W (eq. 1, dimensionless) of an acceptable fit (None: no ceiling).
    min_ratio: the second-best W must be at least this many times the best (1: no such guard).
    closed_form_sigma_m: σ of the paper's isotropic model (eq. 5), closed-form method only.
    model_sigma_m: unmodelled error of a landmark position (mounting, calibration, a filter that
    is a little overconfident): σ² I is added to every combined covariance Σ_i of eq. 3.
    outlier_chi2, max_outlier_fraction: pairs whose d² exceeds outlier_chi2 (χ²(2) at 0.999 by
    default) are left out, up to that fraction, and cost outlier_chi2 each (matching.robust_refine);
    0 turns it off. A map keeps at least outlier_min_inliers agreeing pairs (the three that fix an
    alignment); what a left-out pair means for the decision is the evidence's business (a changed
    landmark costs log ε). Mahalanobis method only, and only on the maps refined exactly: the screen's
    lower bound is of the untrimmed W (above exact_below candidates, a map whose trimmed score
    would beat its untrimmed bound can be screened out).
    exact_below: with at most this many candidates every score is refined; above it, maps whose
    lower bound shows they cannot be among the best two report that bound (MatchScore.exact).
    ranking_size: how many of the best candidates the estimate lists.
    change_probability, twin_difference, twin_prior, miss_probability, view_range_m,
    area_margin_m, new_place_prior, temperature: the visit model of agent/method/evidence.py (EvidenceParams).
    twin_priors, twin_forms: (env_id, ρ_j) and (env_id, twin forms) of the maps `envid calibrate`
    gave them (the others share twin_prior and have one form, twin_difference); a map's twin
    forms are (δ, weight) pairs, weights summing to 1: its twins differ from it in a share δ of
    their landmarks with that probability (agent/method/evidence.py).
    accept_posterior: smallest posterior of the best map to answer `identified`.
    """

    method: str = "mahalanobis"
    n_min: int = 2
    min_landmarks: int = 3
    max_score: float | None = None
    min_ratio: float = 1.0
    closed_form_sigma_m: float = 0.1
    model_sigma_m: float = 0.05
    outlier_chi2: float = 13.8
    max_outlier_fraction: float = 0.25
    outlier_min_inliers: int = 3
    exact_below: int = 8
    ranking_size: int = 16
    change_probability: float = 0.05
    twin_difference: float = 0.3
    twin_prior: float = 0.1
    twin_priors: tuple[tuple[int, float], ...] = ()
    twin_forms: tuple[tuple[int, TwinForms], ...] = ()
    miss_probability: float = 0.1
    view_range_m: float = 1.5
    area_margin_m: float = 1.0
    new_place_prior: float = 0.5
    temperature: float = 1.0
    accept_posterior: float = 0.95

    @functools.cached_property
    def evidence(self) -> EvidenceParams:
        """The visit model's parameters, made at the first use (the fields are frozen)."""
        return EvidenceParams(self.change_probability, self.miss_probability, self.new_place_prior,
                              self.temperature)

    @functools.cached_property
    def twin_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """twin_forms as arrays, made at the first use: the env ids (K,) in increasing order,
        and their forms' δ (C, K) and log weights (C, K), C the most forms of any; a map with fewer
        forms has weight 0 (log −inf) in the rows beyond them, where δ repeats its first form's."""
        table = dict(self.twin_forms)  # a repeated env_id: its last forms count
        keys = np.array(sorted(table), dtype=np.int64)
        rows = max((len(table[k]) for k in table), default=1)
        deltas = np.full((rows, keys.size), self.twin_difference)
        log_weights = np.full((rows, keys.size), -np.inf)
        for column, key in enumerate(keys.tolist()):
            forms = np.array(table[key], dtype=float).reshape(-1, 2)
            deltas[:, column] = forms[0, 0]
            deltas[:len(forms), column] = forms[:, 0]
            log_weights[:len(forms), column] = np.log(forms[:, 1])
        return keys, deltas, log_weights


class MapIndex:
    """The stored maps packed for matching, with postings by landmark id.

    Built from PackedMaps with array operations only (from_maps packs LandmarkMaps first).
    Landmark rows of all maps are concatenated, followed by one all-zero sentinel row that
    padded slots (index −1) point at: x_m, y_m (N+1,) m, and pos_m (N+1,) the same as x + iy (m);
    the covariances as the refinement models them (matching.complex_covs), var_m2 (N+1,) their
    mean variances and aniso_m2 (N+1,) their anisotropies (complex), m²; and lam_max (N+1,) their
    largest eigenvalues; facing_rad, facing_var_rad2 (N+1,) each landmark's facing (rad) and its
    variance (rad²), NaN where unknown (and on the sentinel), or both None where no stored
    landmark knows its facing.
    postings[id] = (map rows, landmark rows).
    Map b owns landmark rows starts[b]:starts[b + 1]; extent_m (M, 2) is the width and height (m)
    of its landmarks' bounding box.
    """

    def __init__(self, stored: PackedMaps):
        self.env_ids = stored.env_ids
        self.names = stored.names
        # Contiguous columns: the screen gathers each over every candidate's pairs.
        # Positions held once, as x + iy (the refinement's form: one gather per pair, not two); x_m
        # and y_m are views of its parts, for the screen's real arithmetic.
        self.pos_m = np.append(stored.means_m[:, 0] + 1j * stored.means_m[:, 1], 0.0)
        self.x_m, self.y_m = self.pos_m.real, self.pos_m.imag
        self.var_m2, self.aniso_m2 = complex_covs(np.concatenate([stored.cov_triples_m2, np.zeros((1, 3))]))
        self.lam_max = self.var_m2 + np.abs(self.aniso_m2)
        self.facing_rad: np.ndarray | None = None
        self.facing_var_rad2: np.ndarray | None = None
        if stored.facings is not None:
            facings = np.concatenate([stored.facings, np.full((1, 2), np.nan)])
            self.facing_rad, self.facing_var_rad2 = facings[:, 0].copy(), facings[:, 1].copy()
        self.starts = stored.starts
        self.sizes = stored.sizes  # (M,) landmarks per map
        self.extent_m = stored.extents_m()
        owner = np.repeat(np.arange(len(stored)), self.sizes)
        # Landmark rows grouped by id with one stable sort: a Python step per distinct id, not per row.
        by_code = np.argsort(stored.codes, kind="stable")
        bounds = np.searchsorted(stored.codes[by_code], np.arange(len(stored.vocabulary) + 1))
        rows_of = [by_code[lo:hi] for lo, hi in itertools.pairwise(bounds.tolist())]
        self.postings = {
            lid: (owner[rows], rows) for lid, rows in zip(stored.vocabulary, rows_of, strict=True) if rows.size
        }
        self.vocabulary = stored.vocabulary
        # Classes (agent/method/patterns.py): a map is matched by its classes where any landmark's
        # class is not its id (then classes may repeat); every other map by its ids, as ever.
        self.class_codes = np.append(stored.classes, -1)
        self.repeated = np.zeros(len(stored), dtype=bool)
        self.repeated[owner[stored.classes != stored.codes]] = True
        self._patterns: dict[bool, TriangleIndex] = {}  # made at the first query that needs them
        self._codes: dict[str, int] | None = None
        self._multiplicity: np.ndarray | None = None

    @classmethod
    def from_maps(cls, entries: Sequence[tuple[int, LandmarkMap]]) -> MapIndex:
        return cls(PackedMaps.from_maps(entries))

    def __len__(self) -> int:
        return len(self.env_ids)

    def candidate_slots(self, current: LandmarkMap, n_min: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the maps sharing at least n_min ids with `current`, and the (k, B) landmark rows
        of the partner of each current landmark in each of them (−1: none, the zero sentinel)."""
        slots = np.full((len(current), len(self)), -1, dtype=np.int64)
        for j, lid in enumerate(current.ids):
            posting = self.postings.get(lid)
            if posting is not None:
                slots[j, posting[0]] = posting[1]
        rows = (np.add.reduce(slots >= 0, axis=0) >= max(n_min, 1)).nonzero()[0]
        # Every map a candidate (a site whose rooms share their landmark ids): no copy to make.
        return rows, slots if rows.size == len(self) else np.ascontiguousarray(slots[:, rows])

    def pattern_slots(self, current: LandmarkMap, var_l: np.ndarray, aniso_l: np.ndarray, gate_d2: float
                      ) -> tuple[np.ndarray, np.ndarray]:
        """`candidate_slots` by classes and geometry (agent/method/patterns.py): the maps a triangle
        pattern of `current` matches and each one's best correspondence. var_l, aniso_l: the current
        map's covariances as matching models them (with the unmodelled error). A current map whose
        classes are its ids (unique) is matched so against the maps with repeated classes only."""
        patterns = self.patterns(current.classes != current.ids, gate_d2)
        code_of = self._code_of()
        classes = np.array([code_of.get(c, -1) for c in current.classes], dtype=np.int64)
        means = current.means_m
        found = patterns.propose(Landmarks(means[:, 0] + 1j * means[:, 1], var_l, aniso_l, classes), gate_d2)
        return found.maps, found.slots

    def patterns(self, every_map: bool, gate_d2: float) -> TriangleIndex:
        """The triangle index of every map (every_map) or of the maps with repeated classes; built at
        the first call, then kept (gate_d2, χ²(2), sizes its bins at the tolerance of a map of many
        landmarks: a later gate, or a map of few, finds the same hits)."""
        patterns = self._patterns.get(every_map)
        if patterns is None:
            maps = np.arange(len(self)) if every_map else np.flatnonzero(self.repeated)
            stored = Landmarks(self.pos_m[:-1], self.var_m2[:-1], self.aniso_m2[:-1],
                               self.class_codes[:-1])
            patterns = self._patterns[every_map] = TriangleIndex(stored, self.starts, maps,
                                                                 side_tolerance_sigmas(gate_d2, FULL_PATTERNS))
        return patterns

    def _code_of(self) -> dict[str, int]:
        """Vocabulary index of each landmark id or class (made at the first class-based query)."""
        if self._codes is None:
            self._codes = {name: code for code, name in enumerate(self.vocabulary)}
        return self._codes

    def class_multiplicity(self) -> np.ndarray:
        """(N + 1,) how many landmarks of its map share each landmark row's class (0 on the sentinel)."""
        if self._multiplicity is None:
            owner = np.repeat(np.arange(len(self)), np.diff(self.starts))
            _, group, counts = np.unique(np.stack([owner, self.class_codes[:-1]]), axis=1, return_inverse=True,
                                         return_counts=True)
            self._multiplicity = np.append(counts[group.reshape(-1)], 0)
        return self._multiplicity

    def classes_repeat(self, rows: np.ndarray) -> bool:
        """Whether any of the maps `rows` is matched by its classes."""
        return bool(self.repeated[rows].any())


@dataclass(frozen=True)
class _Candidates:
    """The candidate maps of one query, pairs-first (k, B) as the vectorised screen wants them.

    cov_l: (k, 3) the current map's covariance triples (m²) as matching models them (with the
    unmodelled error of IdentifyParams.model_sigma_m); cur_m (k,) its positions as x + iy (m),
    var_l (k,) and aniso_l (k,) those covariances' mean variances and anisotropies (m²)."""

    current: LandmarkMap
    cov_l: np.ndarray
    index: MapIndex
    rows: np.ndarray  # (B,) map rows
    slots: np.ndarray  # (k, B) partner landmark rows, −1 where none
    cur_m: np.ndarray
    var_l: np.ndarray
    aniso_l: np.ndarray

    @classmethod
    def of(cls, current: LandmarkMap, cov_l: np.ndarray, index: MapIndex, rows: np.ndarray, slots: np.ndarray
           ) -> _Candidates:
        var_l, aniso_l = complex_covs(cov_l)
        return cls(current, cov_l, index, rows, slots, current.means_m[:, 0] + 1j * current.means_m[:, 1], var_l,
                   aniso_l)

    def pair_columns(self, sub: np.ndarray) -> PairColumns:
        """The pairs of candidates `sub`, pairs-first as the refinement takes them (the sentinel row
        of the index is zero, so a stored map's side needs no masking)."""
        slots = self.slots.take(sub, axis=1)  # C order, so is every gather by it (slots[:, sub] is not)
        keep = slots >= 0
        index = self.index
        gaps = self.facing_gaps(slots)
        turn, weight = (None, None) if gaps is None else facing_columns(*gaps)
        return PairColumns(np.where(keep, self.cur_m[:, None], 0.0), index.pos_m[slots],
                           np.where(keep, self.var_l[:, None] + index.var_m2[slots], 0.0),
                           np.where(keep, self.aniso_l[:, None], 0.0), index.aniso_m2[slots], keep, turn, weight)

    def screen_ceiling(self, sub: np.ndarray, theta_rad: np.ndarray, outlier_d2: float) -> float:
        """The largest, over candidates `sub`, of their W at the rotation θ (J,) and its best
        translation, each pair's d² capped at outlier_d2: an estimate of their robust score from
        above where no more pairs disagree than it may leave out (re-aligning only lowers it),
        without the facing term; for scheduling, not for answers. Straight from the slots: for the
        two maps it is made for, their PairColumns and profile would cost twice as much."""
        slots = self.slots.take(sub, axis=1)
        keep = slots >= 0
        index = self.index
        z = np.exp(1j * theta_rad)
        u = np.where(keep, z * self.cur_m[:, None] - index.pos_m[slots], 0.0)
        aniso = np.where(keep, (z * z) * self.aniso_l[:, None] + index.aniso_m2[slots], 0.0)
        var = np.where(keep, self.var_l[:, None] + index.var_m2[slots], 0.0)
        det = np.where(keep, var * var - (aniso.real**2 + aniso.imag**2), 1.0)
        # The best translation for this rotation (as in matching._Profile); Λ_i zero off the pairs.
        lam_m, lam_a = var / det, aniso / det
        x = u + best_translation(lam_m * u - lam_a * u.conj(), lam_m, lam_a)[4]
        d2 = np.minimum(complex_mahalanobis2(x, var, aniso, det), outlier_d2)
        return float((np.add.reduce(d2, axis=0) / np.maximum(np.add.reduce(keep, axis=0), 1)).max(initial=-np.inf))

    def facing_gaps(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """φ_l − φ'_l (rad) and v_φ = var φ_l + var φ'_l (rad²) of the pairs `slots` (k, J), NaN where
        either map does not know the facing (the sentinel row knows none); None where the index or
        the current map knows no facing at all."""
        index, current = self.index, self.current
        if index.facing_rad is None or index.facing_var_rad2 is None or not current.has_facing.any():
            return None
        return (current.facing_rad[:, None] - index.facing_rad[slots],
                current.facing_var_rad2[:, None] + index.facing_var_rad2[slots])

    def facing_pairs(self, sub: np.ndarray) -> np.ndarray | None:
        """(k, J) True where both maps know the facing of a pair of candidates `sub`; None where none does."""
        gaps = self.facing_gaps(self.slots[:, sub])
        known = None if gaps is None else np.isfinite(gaps[1])
        return known if known is not None and known.any() else None

    def pair_batch(self, sub: np.ndarray) -> PairBatch:
        """The PairBatch of candidates `sub`, for exact refinement: problem-first (J, k) arrays
        that are views of pairs-first memory, gathered the way the slots lie; the refinement
        works pairs-first, so it needs no copy to turn them."""
        slots = self.slots[:, sub]
        keep = slots >= 0
        lp_m = np.stack([self.index.x_m[slots], self.index.y_m[slots]], axis=-1)
        l_m = np.where(keep[..., None], self.current.means_m[:, None, :], 0.0)
        cov_l = np.where(keep[..., None], self.cov_l[:, None, :], 0.0)
        var, aniso = self.index.var_m2[slots], self.index.aniso_m2[slots]
        cov_lp = np.stack([var + aniso.real, aniso.imag, var - aniso.real], axis=-1)
        batch = PairBatch(*(a.swapaxes(0, 1) for a in (l_m, lp_m, cov_l, cov_lp, keep)))
        gaps = self.facing_gaps(slots)
        if gaps is None:
            return batch
        return dataclasses.replace(batch, facing_gap_rad=gaps[0].swapaxes(0, 1), facing_var_rad2=gaps[1].swapaxes(0, 1))


@dataclass(frozen=True)
class Scores:
    """How every candidate map fits: per candidate b (all arrays (B,) except T (B, 2)).

    rows: map rows in the index; W: error of eq. 1 (exact=False: a lower bound, the map was
    screened out); n: associated pairs; theta, T: the alignment (NaN where not computed);
    outliers: (B, k) pairs left out as disagreeing (k = landmarks of the current map).
    Of the maps refined (mahalanobis method; NaN elsewhere), from the refinement's own pass:
    d2, log_det (k, B), pairs first as the refinement leaves them (the evidence sums over the
    pairs), each pair's x_iᵀ Σ_i⁻¹ x_i and log det Σ_i (m⁴) at the alignment, and residual_m (B,)
    the mean Euclidean residual (m) of the pairs kept.
    """

    candidates: _Candidates
    W: np.ndarray
    n: np.ndarray
    exact: np.ndarray
    theta: np.ndarray
    T: np.ndarray
    outliers: np.ndarray
    d2: np.ndarray
    log_det: np.ndarray
    residual_m: np.ndarray

    @classmethod
    def unrefined(cls, candidates: _Candidates, W: np.ndarray, n: np.ndarray, exact: np.ndarray,
                  theta: np.ndarray, T: np.ndarray) -> Scores:
        """Scores with no pair left out and no refinement's fit yet."""
        b, k = candidates.slots.shape[1], candidates.slots.shape[0]
        return cls(candidates, W, n, exact, theta, T, np.zeros((b, k), dtype=bool), np.full((k, b), np.nan),
                   np.full((k, b), np.nan), np.full(b, np.nan))

    def outlier_ids(self, b: int) -> tuple[str, ...]:
        """Ids of the current map's landmarks that disagree with candidate b."""
        return _ids(self.candidates.current, self.outliers[b])

    def residuals_m(self, sub: np.ndarray) -> np.ndarray:
        """Mean Euclidean residual (m) of candidates `sub` at their alignment (closed form if none)."""
        mean_m: np.ndarray = self.residual_m[sub]
        todo = np.isnan(mean_m)
        if todo.any():
            mean_m[todo] = self._mean_residuals_m(sub[todo])
        return mean_m

    def _mean_residuals_m(self, sub: np.ndarray) -> np.ndarray:
        """residuals_m of candidates the refinement did not report (screened out, or closed form)."""
        columns = self.candidates.pair_columns(sub)
        return mean_residuals_m(columns, self.theta[sub], self.T[sub], columns.mask & ~self.outliers[sub].T)


def score_candidates(current: LandmarkMap, index: MapIndex, params: IdentifyParams) -> Scores:
    """Score every stored map sharing at least n_min landmark ids with `current`.

    closed-form: one vectorised pass of eq. 6–7 over all candidates. mahalanobis: one vectorised
    pass of a lower bound of each map's minimum W (matching.error_lower_bound), then branch and
    bound: the two eligible maps of lowest bound are refined exactly, then every eligible map whose
    bound does not exceed the second of their exact W (the maps that can still be among the best two);
    all are refined when there are at most `exact_below`.
    """
    cov_l = cov_triples(current.covs_m2)
    if params.model_sigma_m > 0:
        # R (Σ_l + σ²I) Rᵀ + Σ' = R Σ_l Rᵀ + Σ' + σ²I: inflating one side inflates every Σ_i.
        cov_l[:, ::2] += params.model_sigma_m**2  # xx and yy, in place: cov_triples made a new array
    rows, slots = _candidate_slots(current, cov_l, index, params)
    cand = _Candidates.of(current, cov_l, index, rows, slots)
    mask = slots >= 0
    n = np.add.reduce(mask, axis=0)
    lx, ly = current.means_m[:, :1], current.means_m[:, 1:]
    lpx, lpy = index.x_m[slots], index.y_m[slots]
    if params.method == "closed-form":
        theta, T, minimum, _ = weighted_procrustes(mask.astype(float), lx, ly, lpx, lpy, axis=0)
        # W of eq. 1 under Σ_i = σ² I, i.e. the paper's least-squares error (eq. 5) over σ².
        W = minimum / (n * params.closed_form_sigma_m**2)
        return Scores.unrefined(cand, W, n, np.ones(rows.size, dtype=bool), theta, T)
    lam_cur = largest_eigenvalue(cov_l)[:, None]
    weights = bound_weights(mask, lam_cur, index.lam_max[slots])
    screen_theta, _, minimum, _ = weighted_procrustes(weights, lx, ly, lpx, lpy, axis=0)
    W = minimum / n
    theta, T = np.full(rows.size, np.nan), np.full((rows.size, 2), np.nan)
    scores = Scores.unrefined(cand, W, n, np.zeros(rows.size, dtype=bool), theta, T)
    exact, outliers = scores.exact, scores.outliers
    if rows.size <= params.exact_below:
        refine(scores, np.arange(rows.size), params)
        return scores
    eligible = n >= params.min_landmarks
    bound = W.copy()
    first = _lowest(bound, eligible, 2)
    # One round refines the first two with the maps whose bound is below an estimate of the
    # cutoff (the score of the first two at the screen's rotation, which is near their optimum,
    # each pair's d² capped as the robust score caps it): nearly always all that are needed, so a
    # second round is rare. The estimate only schedules: maps refined but not needed are reported
    # as if never refined, and a second round refines whatever the exact cutoff adds, so the
    # answer is the same either way.
    ceiling = cand.screen_ceiling(first, screen_theta[first], params.outlier_chi2)
    first_round = eligible & (bound <= ceiling)
    first_round[first] = True
    refine(scores, first_round.nonzero()[0], params)
    best_two = np.sort(W[first])
    cutoff = best_two[1] if best_two.size == 2 else np.inf
    needed = eligible & (bound <= cutoff)
    needed[first] = True
    if np.any(needed & ~exact):
        refine(scores, (needed & ~exact).nonzero()[0], params)
    spare = (exact & ~needed).nonzero()[0]
    if spare.size:
        W[spare], theta[spare], T[spare], outliers[spare], exact[spare] = bound[spare], np.nan, np.nan, False, False
        scores.d2[:, spare], scores.log_det[:, spare], scores.residual_m[spare] = np.nan, np.nan, np.nan
    return scores


def _candidate_slots(current: LandmarkMap, cov_l: np.ndarray, index: MapIndex, params: IdentifyParams
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The candidate maps (rows, increasing) and the partner of each current landmark in each (k, B):
    by id (MapIndex.candidate_slots), and by classes and geometry for the maps or the current map
    whose classes repeat (MapIndex.pattern_slots)."""
    ambiguous = current.classes != current.ids
    if not ambiguous and not index.repeated.any():
        return index.candidate_slots(current, params.n_min)  # unique ids everywhere: as ever
    var_l, aniso_l = complex_covs(cov_l)
    rows, slots = index.pattern_slots(current, var_l, aniso_l, params.outlier_chi2)
    if not ambiguous:  # the maps of unique ids still pair by id
        by_id, id_slots = index.candidate_slots(current, params.n_min)
        unique = ~index.repeated[by_id]
        rows, slots = np.concatenate([rows, by_id[unique]]), np.concatenate([slots, id_slots[:, unique]], axis=1)
    order = np.argsort(rows, kind="stable")
    return rows[order], np.ascontiguousarray(slots[:, order])


def refine(s: Scores, todo: np.ndarray, params: IdentifyParams) -> None:
    """Refine candidates `todo` of `s` exactly (robust W minimisation), in place."""
    fit = robust_refine(s.candidates.pair_columns(todo), params.outlier_chi2, params.max_outlier_fraction,
                        _min_inliers(params))
    s.theta[todo], s.T[todo], s.W[todo], s.outliers[todo] = fit.theta, fit.T, fit.W, fit.dropped
    s.d2[:, todo], s.log_det[:, todo], s.residual_m[todo] = fit.d2.T, fit.log_det.T, fit.residual_m
    s.exact[todo] = True


def _min_inliers(params: IdentifyParams) -> int:
    """The agreeing pairs a refined map keeps: enough to fix an alignment and to decide."""
    return max(params.min_landmarks, params.outlier_min_inliers)


def _lowest(values: np.ndarray, where: np.ndarray, count: int) -> np.ndarray:
    """Indices of the `count` lowest values where `where` holds."""
    among = where.nonzero()[0]
    return among[np.argsort(values[among])[:count]]


def identify(current: LandmarkMap, index: MapIndex, params: IdentifyParams | None = None,
             views: CameraViews | None = None) -> EnvEstimate:
    """Rank every stored map against `current` and decide (see the module docstring).

    views: where the camera looked during the visit, in the current map's frame
    (agent/method/views.py), for the evidence of stored landmarks it should have seen; None leaves
    that evidence out (a map file identified offline). The ranking
    lists the best `ranking_size` candidates (most likely first) and always the best two judged.
    """
    params = params or IdentifyParams()
    s = score_candidates(current, index, params)
    eligible = s.n >= params.min_landmarks
    llr, llr_twin = np.full((2, s.W.size), -np.inf)
    changed = np.zeros((s.W.size, len(current)), dtype=bool)
    todo = (eligible & s.exact).nonzero()[0]
    # The screen bounds W, but the decision reads the evidence: a map screened out for its W that
    # pairs more landmarks than the best judged one (a larger room explaining more of them less
    # tightly, which a mean ranks down) is refined too when the bound of its evidence says it
    # could matter. A map with no more pairs and a higher bound of W is taken not to.
    while todo.size:
        llr[todo], llr_twin[todo], changed[todo] = _evidence(s, todo, params, views)
        either_lr = np.maximum(llr, llr_twin)
        best_pairs = s.n[int(np.argmax(either_lr))]
        # W averages the pairs: a map it ranks down may explain more landmarks than the best judged.
        todo = _could_matter(s, (eligible & ~s.exact & (s.n > best_pairs)).nonzero()[0], either_lr, params)
        if todo.size:
            refine(s, todo, params)
    order = np.lexsort((-s.n, s.W, -llr))
    ranked = order[np.isfinite(llr[order])]
    shown = np.concatenate([order[: params.ranking_size], ranked[:2]])
    shown = np.fromiter(dict.fromkeys(shown.tolist()), dtype=np.int64)  # each once, in order
    residuals = s.residuals_m(shown) if shown.size else np.zeros(0)
    rows = s.candidates.rows
    rho, rho_total = _twin_priors(index, rows[ranked], params)
    post, p_new = posteriors(llr[ranked], llr_twin[ranked], rho, rho_total, len(index), params.evidence)
    posterior = np.zeros(s.W.size)
    posterior[ranked] = post
    # The rows shown as Python numbers in one conversion per column, not one per number.
    maps, changed_shown = rows[shown], changed[shown]
    outliers = [_ids(current, flags) if any_changed else () for flags, any_changed in
                zip(changed_shown, changed_shown.any(axis=1).tolist(), strict=True)]
    ranking = tuple(
        MatchScore(env_id, index.names[row], score, residual, n_matched, exact, ids, log_lr, log_lr_twin, p)
        for row, env_id, score, residual, n_matched, exact, ids, log_lr, log_lr_twin, p in zip(
            maps.tolist(), index.env_ids[maps].tolist(), s.W[shown].tolist(), residuals.tolist(),
            s.n[shown].tolist(), s.exact[shown].tolist(), outliers, llr[shown].tolist(),
            llr_twin[shown].tolist(), posterior[shown].tolist(), strict=True)
    )
    by_index = dict(zip(shown.tolist(), ranking, strict=True))
    if not ranked.size:
        reason = "empty-database" if len(index) == 0 else "too-few-landmarks"
        return _estimate("undefined", 0.0, ranking[0] if ranking else None, None, len(current), reason,
                         ranking, p_new)
    best = by_index[int(ranked[0])]
    second = by_index[int(ranked[1])] if ranked.size > 1 else None
    ratio_guard = params.min_ratio > 1.0 and second is not None and second.score <= params.min_ratio * best.score
    too_poor = params.max_score is not None and best.score > params.max_score
    if best.posterior < params.accept_posterior or too_poor or ratio_guard:
        return _estimate("unknown", p_new, best, second, len(current), _doubt(best, second, p_new), ranking,
                         p_new)
    return _estimate("identified", best.posterior, best, second, len(current), "match", ranking, p_new)


def per_map(table: Sequence[tuple[int, float]], env_ids: Sequence[int] | np.ndarray, default: float
            ) -> np.ndarray:
    """The value of each map `env_ids` in a calibrated (env_id, value) table, `default` where it has none."""
    ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
    values = np.full(ids.shape, float(default))
    known = dict(table)  # a repeated env_id: its last value counts
    if known:
        keys = np.fromiter(known, dtype=np.int64, count=len(known))
        order = np.argsort(keys)
        keys, table_values = keys[order], np.fromiter(known.values(), dtype=float, count=len(known))[order]
        at, hit = _find(keys, ids)
        values[hit] = table_values[at[hit]]
    return values


def _find(keys: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each of `ids` (B,) is among the increasing, non-empty `keys` (K,): (positions (B,),
    whether it is there (B,)); a position is valid only where it is."""
    at = np.minimum(np.searchsorted(keys, ids), keys.size - 1)
    return at, keys[at] == ids


def twin_forms(params: IdentifyParams, env_ids: Sequence[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The twin forms of maps `env_ids` (B,): δ (C, B) and log weights (C, B) (IdentifyParams.twin_table);
    a map without calibrated forms has one, twin_difference, of weight 1."""
    ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
    keys, table_deltas, table_log_weights = params.twin_table
    deltas = np.full((table_deltas.shape[0], ids.size), params.twin_difference)
    log_weights = np.full(deltas.shape, -np.inf)
    log_weights[0] = 0.0
    if keys.size:
        at, hit = _find(keys, ids)
        deltas[:, hit] = table_deltas[:, at[hit]]
        log_weights[:, hit] = table_log_weights[:, at[hit]]
    return deltas, log_weights


def twin_prior_of(env_ids: Sequence[int] | np.ndarray, params: IdentifyParams) -> np.ndarray:
    """ρ_j of the stored maps `env_ids` (the whole database): per map from params.twin_priors,
    else twin_prior shared evenly."""
    return per_map(params.twin_priors, env_ids, params.twin_prior / max(len(env_ids), 1))


def _twin_priors(index: MapIndex, maps: np.ndarray, params: IdentifyParams) -> tuple[np.ndarray, float]:
    """ρ_j of the maps `maps` (rows of the index) and their sum over the whole index."""
    every = twin_prior_of(index.env_ids, params)
    return every[maps], float(np.add.reduce(every))


def _doubt(best: MatchScore, second: MatchScore | None, p_new: float) -> str:
    """Why the best map is not answered: a new place is as likely (`poor-fit`), another stored map
    takes more of the doubt than a new place (`ambiguous`), the best map fits but for landmarks
    that changed — or a twin room (`changed`), or the evidence is not yet strong enough (`uncertain`)."""
    if p_new >= best.posterior:
        return "poor-fit"
    if second is not None and second.posterior >= p_new:
        return "ambiguous"
    return "changed" if best.outliers else "uncertain"


def _evidence(s: Scores, judged: np.ndarray, params: IdentifyParams, views: CameraViews | None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Log-likelihood ratios against a place unlike any stored one (J,), as the room itself and as
    its twin, and the changed pairs (J, k), of candidates `judged`."""
    cand = s.candidates
    theta, T = s.theta[judged], s.T[judged]
    if params.method == "closed-form":
        batch = isotropic(cand.pair_batch(judged), params.closed_form_sigma_m)
        log_density, mask = pair_log_density(*pair_fit(batch, theta, T)), batch.mask
    else:  # every map judged was refined, and its refinement left the fit per pair
        # (J, k) views of pairs-first memory: the sums over the pairs run as vector additions.
        log_density = pair_log_density(s.d2[:, judged], s.log_det[:, judged], cand.facing_pairs(judged)).T
        mask = (cand.slots[:, judged] >= 0).T
    log_area, log_area_new = _log_areas(cand, judged, params)
    n_added = len(cand.current) - s.n[judged]
    if views is None:
        n_unseen = np.zeros(judged.size)
    else:
        n_unseen = _unseen_in_view(cand, judged, theta, T, views, views.view_range_m(params.view_range_m))
    ev = params.evidence
    # The room itself (ε) and each form of its twin (δ_j) in one pass: (1 + C, J) rates; the twin's
    # ratio is the mixture of its forms'.
    twin_deltas, twin_log_weights = twin_forms(params, cand.index.env_ids[cand.rows[judged]])
    rates = np.vstack([np.full((1, judged.size), ev.change_probability), twin_deltas])
    ratios = log_likelihood_ratio(log_density, mask, log_area, log_area_new, n_added, n_unseen, rates,
                                  ev.miss_probability)
    n_stored = cand.index.sizes[cand.rows[judged]]
    twin_ratios = ratios[1:] + differs_somewhere(log_density, mask, log_area, n_added, n_unseen, n_stored, twin_deltas,
                                                 ev.miss_probability)
    llr, llr_twin = ratios[0], np.logaddexp.reduce(twin_ratios + twin_log_weights, axis=0)
    if cand.index.classes_repeat(cand.rows[judged]):
        # The correspondence was searched among each class's instances: a random layout matches
        # that many pairs so well that many times more often (agent/method/patterns.py).
        choices = assignment_log_count(cand.slots[:, judged], cand.index.class_codes, cand.index.class_multiplicity())
        llr, llr_twin = llr - choices, llr_twin - choices
    return llr, llr_twin, changed_pairs(log_density, mask, log_area, ev)


def _log_areas(cand: _Candidates, sub: np.ndarray, params: IdentifyParams) -> tuple[np.ndarray, float]:
    """log A_j of candidates `sub` (B,) and log A₀ of the current map (agent/method/evidence.py)."""
    means = cand.current.means_m
    current_extent = means.max(axis=0) - means.min(axis=0) if len(means) else np.zeros(2)
    # Both in one pass: the current map's extent as one more row.
    log_area = log_area_m2(np.vstack([cand.index.extent_m[cand.rows[sub]], current_extent]), params.area_margin_m)
    return log_area[:-1], float(log_area[-1])


def _could_matter(s: Scores, screened: np.ndarray, judged_lr: np.ndarray, params: IdentifyParams) -> np.ndarray:
    """The maps among `screened` (not refined) whose weight in the posterior could come within
    e⁻¹⁴ / len(screened) of the best judged one's, as themselves or as twins (judged_lr: the larger
    of the two ratios, −inf where not judged), so that those left out hold at most 10⁻⁶ of it.

    The bound: each pair's term is convex and falling in its d², and the screen's W bounds the
    pairs' total d² from below at every alignment (Σ d² ≥ n·W); a convex sum under that constraint
    is largest with all of it on one pair. So every pair at d² = 0 but the one that loses least
    with all of it, each covariance at the smallest determinant any rotation gives (Minkowski:
    √det(A + B) ≥ √det A + √det B), and without the (never positive) unseen-landmark term.
    """
    if screened.size == 0:
        return np.zeros(0, dtype=np.int64)
    best_lr = judged_lr[np.isfinite(judged_lr)].max(initial=-np.inf)
    if not np.isfinite(best_lr):
        return np.zeros(0, dtype=np.int64)
    cand = s.candidates
    batch = cand.pair_batch(screened)

    def root_det(c: np.ndarray) -> np.ndarray:
        root: np.ndarray = np.sqrt(np.maximum(c[..., 0] * c[..., 2] - c[..., 1] ** 2, 0.0))
        return root

    smallest = np.where(batch.mask, 2.0 * np.log(np.maximum(root_det(batch.cov_l) + root_det(batch.cov_lp),
                                                            1e-300)), 0.0)
    facing = None
    if batch.facing_var_rad2 is not None and np.isfinite(batch.facing_var_rad2).any():
        # A facing does not turn: its variance adds log v_φ to every rotation's log det.
        facing = np.isfinite(batch.facing_var_rad2)
        smallest = smallest + np.log(batch.facing_var_rad2, out=np.zeros(smallest.shape), where=facing)
    total_d2 = (s.n[screened] * s.W[screened])[:, None] * np.ones_like(smallest)
    log_area, log_area_new = _log_areas(cand, screened, params)
    n_added = len(cand.current) - s.n[screened]
    ev = params.evidence
    twin_deltas, twin_log_weights = twin_forms(params, cand.index.env_ids[cand.rows[screened]])

    def bound(difference: float | np.ndarray) -> np.ndarray:
        best = pair_terms(pair_log_density(np.zeros_like(smallest), smallest, facing), log_area, log_area_new,
                          difference)
        worst = pair_terms(pair_log_density(total_d2, smallest, facing), log_area, log_area_new, difference)
        loss = np.where(batch.mask, best - worst, np.inf).min(axis=1)
        d = np.broadcast_to(np.asarray(difference, dtype=float), log_area.shape)
        ub: np.ndarray = (np.where(batch.mask, best, 0.0).sum(axis=1) - loss
                          + n_added * (np.log(d) + log_area_new - log_area))
        return ub

    # A mixture of the twin's forms is at most its best form, and the condition that a twin differs
    # somewhere adds at most −log P(some landmark differs) to a form (evidence.differs_somewhere).
    n_stored = cand.index.sizes[cand.rows[screened]]
    upper = bound(ev.change_probability)
    for deltas, log_weights in zip(twin_deltas, twin_log_weights, strict=True):
        differs = -np.log(-np.expm1(n_stored * np.log1p(-deltas)))
        upper = np.maximum(upper, np.where(np.isfinite(log_weights), bound(deltas) + differs, -np.inf))
    # Left out, each has at most e⁻¹⁴ / len(screened) of the best's weight: together 10⁻⁶ of it.
    margin = 14.0 + float(np.log(screened.size))
    could: np.ndarray = screened[ev.temperature * upper >= ev.temperature * best_lr - margin]
    return could


def _unseen_in_view(cand: _Candidates, judged: np.ndarray, theta: np.ndarray, T: np.ndarray,
                    views: CameraViews, view_range_m: float) -> np.ndarray:
    """Per candidate (J,): how many of its landmarks the current map lacks and the camera never
    sighted it had in view within view_range_m, once brought into the current map's frame
    (l = R(θ)ᵀ (l' − T))."""
    index = cand.index
    maps = cand.rows[judged]
    sizes = index.sizes[maps]
    owner = np.repeat(np.arange(judged.size), sizes)  # the candidate of each landmark row below
    rows = np.arange(owner.size) + np.repeat(index.starts[maps] - (np.cumsum(sizes) - sizes), sizes)
    # Each landmark row belongs to one map, so one table marks the paired rows of every candidate
    # (slot −1 marks the sentinel row, which no map owns). Landmarks sighted but not (yet) in the
    # current map were seen: never missing.
    paired = np.zeros(index.x_m.size, dtype=bool)
    paired[cand.slots[:, judged]] = True
    for lid in views.sighted:
        if lid in index.postings:
            paired[index.postings[lid][1]] = True
    missing = ~paired[rows]
    rows, owner = rows[missing], owner[missing]
    c, s = np.cos(theta)[owner], np.sin(theta)[owner]
    dx, dy = index.x_m[rows] - T[owner, 0], index.y_m[rows] - T[owner, 1]
    local = np.column_stack([c * dx + s * dy, -s * dx + c * dy])
    seen = np.concatenate([views.in_view(local[lo:lo + _IN_VIEW_BLOCK], view_range_m)
                           for lo in range(0, len(local), _IN_VIEW_BLOCK)] or [np.zeros(0, dtype=bool)])
    counts: np.ndarray = np.bincount(owner[seen], minlength=judged.size).astype(float)
    return counts


def _ids(current: LandmarkMap, flags: np.ndarray) -> tuple[str, ...]:
    """The ids of `current` where `flags` (k,) holds."""
    return tuple(itertools.compress(current.ids, flags.tolist())) if flags.any() else ()


def _estimate(state: EnvState, confidence: float, best: MatchScore | None, second: MatchScore | None,
              n_landmarks: int, reason: str, ranking: tuple[MatchScore, ...], p_new: float) -> EnvEstimate:
    answer = best if state == "identified" else None
    return EnvEstimate(
        state=state,
        env_id=answer.env_id if answer else None,
        env_name=answer.env_name if answer else None,
        confidence=_probability(confidence),
        score=best.score if best else float("inf"),
        second_env_id=second.env_id if second else None,
        second_env_name=second.env_name if second else None,
        second_score=second.score if second else float("inf"),
        n_matched=best.n_matched if best else 0,
        n_landmarks=n_landmarks,
        reason=reason,
        ranking=ranking,
        p_new=_probability(p_new),
        # The answer fits except for the pairs its score left out: the room changed there.
        changed_landmarks=answer.outliers if answer else (),
    )


def _probability(p: float) -> float:
    """p clipped to [0, 1] (rounding can leave a sum of weights a hair above 1)."""
    return min(max(float(p), 0.0), 1.0)


def estimate_summary(estimate: EnvEstimate) -> str:
    """What the estimate says, for a person: the answer and the probability that it is right.

    e.g. `sdr4x-e (probability 0.98)`, `sdr4x-e, changed: CMB (probability 0.97)`,
    `unknown: a new place (probability 0.96)`, `unknown: sdr4x-a or sdr4x-b (ambiguous; new
    place 0.01)`, `unknown: like sdr4x-e but CMB (changed room or a twin; new place 0.41)`,
    `undefined: too few landmarks yet`.
    """
    e = estimate
    if e.state == "identified":
        changed = f", changed: {' '.join(e.changed_landmarks)}" if e.changed_landmarks else ""
        return f"{e.env_name}{changed} (probability {e.confidence:.2f})"
    if e.state == "undefined":
        return "undefined: " + ("no stored environments" if e.reason == "empty-database" else "too few landmarks yet")
    best = e.ranking[0] if e.ranking else None
    if e.reason == "ambiguous" and e.second_env_name:
        return f"unknown: {best.env_name if best else '?'} or {e.second_env_name} (ambiguous; new place {e.p_new:.2f})"
    if e.reason == "changed" and best is not None:
        return (f"unknown: like {best.env_name} but {' '.join(best.outliers)} (changed room or a twin; "
                f"new place {e.p_new:.2f})")
    if e.reason == "uncertain" and best is not None:
        return f"unknown: perhaps {best.env_name} (not sure yet; new place {e.p_new:.2f})"
    return f"unknown: a new place (probability {e.p_new:.2f})"


def estimate_as_dict(estimate: EnvEstimate) -> dict[str, Any]:
    """The estimate as JSON-ready data (infinite scores become null): the one source of the
    estimate's keys in every output (docs/schema/estimate.json). `changed`, `n_changed` and
    `changed_landmarks` say where the identified environment differs from its stored map;
    `map_time_us` is the robot time of the map answered (null offline)."""

    def finite(x: float) -> float | None:
        return x if np.isfinite(x) else None

    return {
        "state": estimate.state,
        "env_id": estimate.env_id,
        "env": estimate.env_name,
        "confidence": estimate.confidence,
        "score": finite(estimate.score),
        "second_env_id": estimate.second_env_id,
        "second_env": estimate.second_env_name,
        "second_score": finite(estimate.second_score),
        "n_matched": estimate.n_matched,
        "n_landmarks": estimate.n_landmarks,
        "reason": estimate.reason,
        "p_new": estimate.p_new,
        "summary": estimate_summary(estimate),
        "changed": estimate.changed,
        "n_changed": len(estimate.changed_landmarks),
        "changed_landmarks": list(estimate.changed_landmarks),
        "map_time_us": estimate.map_time_us,
        "ranking": [
            {"env_id": r.env_id, "env": r.env_name, "score": r.score, "residual_m": r.residual_m,
             "n_matched": r.n_matched, "exact": r.exact, "outliers": list(r.outliers),
             "log_lr": r.log_lr if np.isfinite(r.log_lr) else None, "posterior": r.posterior}
            for r in estimate.ranking
        ],
    }
