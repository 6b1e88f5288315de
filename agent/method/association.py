"""Data association of ambiguous observations: which mapped landmark of its class each observation
of one frame is, or none (a new landmark).

An observation of a repeated class (Observation.class_id non-empty) says what was seen, not which
instance. Given the m observations of one frame, z_i (range_m, bearing_rad) with covariance R_i
(2, 2), and n mapped landmarks predicted as measurements h_c (2,) with Jacobians H_c (2, K) over
a state of covariance P (K, K) (the robot pose and those landmarks), each observation is paired
with one landmark of its class or with none:

1. Individual compatibility (Bar-Shalom & Fortmann, "Tracking and Data Association", 1988):
   ν_ic = z_i − h_c (bearing wrapped), S_ic = H_c P H_cᵀ + R_i, D²_ic = ν_icᵀ S_ic⁻¹ ν_ic;
   observation i and landmark c are compatible when their classes agree and D²_ic is within
   the χ²(2) gate at `gate_probability` = p (the map's gate, MappingParams.gate_chi2). An
   observation compatible with none is new only if it lies beyond the χ²(2) gate at
   1 − (1 − p)² (twice the threshold) of every landmark of its class; otherwise it is DOUBTFUL,
   neither applied nor new. One right sighting in 1 / (1 − p) (a thousand at the default)
   falls beyond the gate and would found a duplicate of its landmark; beyond the wider gate one
   in 1 / (1 − p)² does. A new landmark that first shows up that near a mapped one of its class
   is founded once it is seen clear of it. (Widening by the pose inflation the map's update
   allows, `max_inflation`, was tried: at β = 15, 4 pose σ, a room with landmarks of one class
   1.2 m apart kept a quarter of its landmarks doubtful for the whole run.)
2. Gated nearest neighbour where it is unambiguous: when every observation of the frame has at
   most one compatible landmark and no landmark is compatible with two observations, each is
   paired with its landmark, or is new (or doubtful) when it has none. A pairing must also be
   likelier than a landmark not yet mapped: a gate cannot tell "this landmark seen through a
   vague pose" (S large, so a sighting far from h_c still passes) from "another landmark of its
   class, not mapped yet". The pairing's likelihood is N(ν_ic; 0, S_ic) (per m·rad); a landmark
   not yet mapped that is seen at range r lies anywhere within r of the robot, uniform over the
   disc of area π r², whose density in (range, bearing) at range r is r / (π r²) = 1 / (π r).
   With the two hypotheses equally likely before the sighting, the pairing stands when
   D²_ic < −2 ln(2π √det S_ic / (π r)) = −2 ln(2 √det S_ic / r); otherwise the observation is
   DOUBTFUL (neither applied nor new: it may well be its landmark). A camera sees a sector
   narrower than the whole disc, so its density of a new landmark is higher: the disc is the
   most lenient view, needs no camera model, and already refuses the pairing of a sighting
   3 m away 0.33 m (3 σ) off a landmark's predicted bearing through a heading σ of 6°, where
   the unmapped landmark it was lay 1.35 m from the mapped one. A well-localised sighting near
   its landmark (√det S ≪ r) keeps nearly all of the gate: at r = 1 m, σ 5 cm and 2°, the
   likelihood test cuts D² at 11.3 against the gate's 13.8.
3. Otherwise joint compatibility branch and bound (JCBB; Neira & Tardós, "Data association in
   stochastic mapping using the joint compatibility test", IEEE Trans. Robotics and Automation
   17(6), 2001) over the frame's observations that have a compatible landmark. A hypothesis
   pairs each of the first k of them with a landmark (each landmark at most once) or with
   nothing; it is jointly compatible when the joint Mahalanobis distance of its p pairings,
   D²_H = ν_Hᵀ C_H⁻¹ ν_H, ν_H (2p,) the stacked innovations, C_H = H_H P H_Hᵀ + R_H (2p, 2p), is
   within the χ²(2p) quantile at `gate_probability`. C_H's off-diagonal blocks carry what the
   pairings share — the robot pose's error above all — so a set of individually plausible
   pairings that a single pose error cannot explain together is refused: where nearest
   neighbour pairs by each observation's own distance, JCBB pairs by the frame's geometry.
   The search goes depth first, a pairing (in order of D²_ic) before leaving an observation
   unpaired, and keeps the best complete hypothesis: the most pairings, then the smallest D²_H.
   D²_H never decreases as pairings are added, so a branch is cut as soon as even pairing every
   observation left could not beat the best. Each pairing extends the inverse Cholesky factor
   of C_H and its whitened innovation by one block row (O(p²) per hypothesis, no refactoring).
   The search is bounded by `node_budget` hypotheses examined; when the budget runs out the best
   hypothesis found so far wins (one cut short counts with its undecided observations unpaired)
   and `Association.budget_exhausted` says so.
   An observation left unpaired by JCBB although it is compatible with a landmark is neither
   applied nor new (`UNPAIRED`): a new landmark inside the gate of a mapped one of its class
   could not be told from it later.

The χ² quantiles of even degrees of freedom are exact (the survival function of χ²(2p) is a
Poisson sum, inverted by bisection) and cached per p.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Decision for an observation with no compatible landmark: a new landmark.
NEW = -1
#: Decision for an observation JCBB left unpaired although a landmark of its class is compatible.
UNPAIRED = -2
#: Decision for an observation compatible with no landmark but within the wider gate of one.
DOUBTFUL = -3


@dataclass(frozen=True)
class Association:
    """The decision for one frame.

    landmark: per observation (m,), the index of its landmark among the n given, NEW, UNPAIRED or
    DOUBTFUL (module docstring).
    joint: True when JCBB decided (the frame was ambiguous), False for nearest neighbour.
    nodes: hypotheses JCBB examined (0 for nearest neighbour). budget_exhausted: the search stopped
    at `node_budget` and the best hypothesis found so far was taken.
    joint_d2: the joint Mahalanobis distance of the chosen pairings (dimensionless, 2p dof).
    """

    landmark: tuple[int, ...]
    joint: bool
    nodes: int = 0
    budget_exhausted: bool = False
    joint_d2: float = 0.0


@dataclass
class AssociationCounters:
    """What association decided since the map was started (observations, except where said).

    ambiguous: observations with a class (associated here); nearest_neighbour: paired by gated
    nearest neighbour; joint: paired by JCBB; new: no compatible landmark (a new one); unpaired:
    compatible, but left out by the joint test; doubtful: compatible with none, but within the
    wider gate of one (neither applied nor new); invalid: not associated (impossible values);
    joint_frames: frames JCBB decided; budget_exhausted: frames whose search hit the node budget;
    nodes: hypotheses examined by JCBB in all.
    """

    ambiguous: int = 0
    nearest_neighbour: int = 0
    joint: int = 0
    new: int = 0
    unpaired: int = 0
    doubtful: int = 0
    invalid: int = 0
    joint_frames: int = 0
    budget_exhausted: int = 0
    nodes: int = 0

    def count(self, decision: Association) -> None:
        """Add one frame's decision."""
        paired = sum(c >= 0 for c in decision.landmark)
        self.ambiguous += len(decision.landmark)
        if decision.joint:
            self.joint += paired
            self.joint_frames += 1
        else:
            self.nearest_neighbour += paired
        self.new += sum(c == NEW for c in decision.landmark)
        self.unpaired += sum(c == UNPAIRED for c in decision.landmark)
        self.doubtful += sum(c == DOUBTFUL for c in decision.landmark)
        self.budget_exhausted += decision.budget_exhausted
        self.nodes += decision.nodes


def associate(z: np.ndarray, R: np.ndarray, classes: Sequence[str], h: np.ndarray, H: np.ndarray,
              P: np.ndarray, landmark_classes: Sequence[str], gate_probability: float,
              node_budget: int) -> Association:
    """Pair the m observations of one frame with the n landmarks (module docstring).

    z (m, 2): observed (range_m, bearing_rad); R (m, 2, 2): their covariances (m², m·rad, rad²);
    classes (m,): their classes. h (n, 2): the landmarks' predicted measurements; H (n, 2, K):
    their Jacobians over the state whose covariance is P (K, K); landmark_classes (n,).
    A landmark whose prediction is not finite (the robot stands on it) is never paired.
    """
    m, n = len(classes), len(landmark_classes)
    if n == 0:
        return Association((NEW,) * m, False)
    A = H.reshape(2 * n, -1)
    G = (A @ P @ A.T).reshape(n, 2, n, 2).transpose(0, 2, 1, 3)  # (n, n, 2, 2): H_c P H_dᵀ
    nu = z[:, None, :] - h[None, :, :]  # (m, n, 2)
    nu[..., 1] = (nu[..., 1] + math.pi) % (2.0 * math.pi) - math.pi
    gate = chi2_even_quantile(1, gate_probability)
    HPH = G[np.arange(n), np.arange(n)]
    d2 = individual_d2(nu, HPH, R)
    same_class = np.array(classes, dtype=object)[:, None] == np.array(landmark_classes, dtype=object)[None, :]
    compatible = same_class & (d2 <= gate)  # NaN: never
    # The decision for an observation compatible with none (the χ²(2) quantile at 1 − (1 − p)² is 2 × gate).
    alone = np.where((same_class & (d2 <= 2.0 * gate)).any(axis=1), DOUBTFUL, NEW)
    # Each observation's compatible landmarks, nearest first: one sort of all rows, then each row's
    # compatible entries in that order.
    by_d2 = np.argsort(d2, axis=1, kind="stable")
    candidates: list[list[int]] = [row[compatible[i, row]].tolist() for i, row in enumerate(by_d2)]
    if all(len(c) <= 1 for c in candidates) and compatible.sum(axis=0).max() <= 1:
        likelier = d2 < new_landmark_d2(z[:, 0][:, None], HPH[None, :, :, :] + R[:, None, :, :])
        return Association(tuple((c[0] if likelier[i, c[0]] else DOUBTFUL) if c else int(alone[i])
                                 for i, c in enumerate(candidates)), False)
    return _JointSearch(nu, G, R, candidates, alone, gate_probability, node_budget).run()


def new_landmark_d2(range_m: np.ndarray, S: np.ndarray) -> np.ndarray:
    """The D² below which a pairing with innovation covariance S (..., 2, 2) (m², m·rad, rad²)
    is likelier than a landmark not yet mapped seen at range_m (broadcast against S's leading
    shape): −2 ln(2 √det S / r) (module docstring, 2); −inf where det S or r is not positive."""
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = 2.0 * np.sqrt(det) / range_m
        return np.where((det > 0.0) & (range_m > 0.0), -2.0 * np.log(ratio), -np.inf)


def individual_d2(nu: np.ndarray, HPH: np.ndarray, R: np.ndarray) -> np.ndarray:
    """D²_ic = ν_icᵀ (H_c P H_cᵀ + R_i)⁻¹ ν_ic, (m, n), for innovations nu (m, n, 2), the
    landmarks' predicted covariances HPH (n, 2, 2) and the observations' R (m, 2, 2); inf where
    S is not positive definite."""
    S = HPH[None, :, :, :] + R[:, None, :, :]  # (m, n, 2, 2)
    s00, s01, s11 = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    det = s00 * s11 - s01 * s01
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (s11 * nu[..., 0] ** 2 - 2.0 * s01 * nu[..., 0] * nu[..., 1] + s00 * nu[..., 1] ** 2) / det
    return np.where((s00 > 0.0) & (det > 0.0), d2, np.inf)


class _JointSearch:
    """JCBB over the observations with a compatible landmark (module docstring, 3)."""

    def __init__(self, nu: np.ndarray, G: np.ndarray, R: np.ndarray, candidates: list[list[int]],
                 alone: np.ndarray, gate_probability: float, node_budget: int):
        """alone (m,): the decision (NEW or DOUBTFUL) for an observation with no candidate."""
        self.nu, self.G, self.R = nu, G, R
        self.candidates, self.alone = candidates, alone
        # Fewest candidates first: the search meets the hypotheses that decide most early.
        self.order = sorted((i for i in range(len(candidates)) if candidates[i]),
                            key=lambda i: (len(candidates[i]), i))
        self.gates = [chi2_even_quantile(p, gate_probability) if p else 0.0 for p in range(len(self.order) + 1)]
        self.budget = node_budget
        self.nodes = 0
        self.exhausted = False
        self.best: tuple[int, ...] = ()  # landmark per observation in `order`, −1 for none
        self.best_pairs, self.best_d2 = -1, math.inf

    def run(self) -> Association:
        self._extend(0, (), [], [], np.zeros((0, 0)), np.zeros(0), 0.0)
        decision = [UNPAIRED if c else int(self.alone[i]) for i, c in enumerate(self.candidates)]
        for i, c in zip(self.order, self.best, strict=True):
            if c >= 0:
                decision[i] = c
        return Association(tuple(decision), True, self.nodes, self.exhausted, self.best_d2)

    def _extend(self, depth: int, chosen: tuple[int, ...], pairs_obs: list[int], pairs_lm: list[int],
                Linv: np.ndarray, w: np.ndarray, d2: float) -> None:
        """Decide observation order[depth] given the hypothesis `chosen` so far, whose pairings
        (observations pairs_obs, landmarks pairs_lm) have C_H = L Lᵀ, Linv = L⁻¹ and w = L⁻¹ ν_H."""
        p = len(pairs_obs)
        left = len(self.order) - depth
        if not self._worth(p, left, d2):
            return
        if left == 0:
            self._keep(chosen, p, d2)
            return
        i = self.order[depth]
        for c in self.candidates[i]:
            if c in pairs_lm:
                continue
            if not self._spend():
                self._keep(chosen, p, d2)  # cut here: this hypothesis, the rest left unpaired
                return
            grown = self._with_pairing(i, c, pairs_lm, Linv, w)
            if grown is not None and d2 + grown[2] <= self.gates[p + 1]:
                self._extend(depth + 1, (*chosen, c), [*pairs_obs, i], [*pairs_lm, c], grown[0], grown[1],
                             d2 + grown[2])
        if self._worth(p, left - 1, d2):
            if self._spend():
                self._extend(depth + 1, (*chosen, -1), pairs_obs, pairs_lm, Linv, w, d2)
            else:
                self._keep(chosen, p, d2)

    def _keep(self, chosen: tuple[int, ...], pairs: int, d2: float) -> None:
        """Take `chosen` (the observations after it unpaired) as the best if it beats it."""
        if pairs > self.best_pairs or (pairs == self.best_pairs and d2 < self.best_d2):
            self.best = chosen + (-1,) * (len(self.order) - len(chosen))
            self.best_pairs, self.best_d2 = pairs, d2

    def _worth(self, pairs: int, left: int, d2: float) -> bool:
        """Whether a hypothesis of `pairs` pairings at distance d2, with `left` observations still
        to decide, could beat the best: D² only grows, so not when pairing all left would not."""
        return pairs + left > self.best_pairs or (pairs + left == self.best_pairs and d2 < self.best_d2)

    def _spend(self) -> bool:
        """Take one hypothesis from the budget; False (and the search is cut) when none is left."""
        if self.nodes >= self.budget:
            self.exhausted = True
            return False
        self.nodes += 1
        return True

    def _with_pairing(self, i: int, c: int, pairs_lm: list[int], Linv: np.ndarray,
                      w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(Linv, w) grown by the pairing (i, c), and the D² it adds; None if C_H would not be
        positive definite. With B = C_H's new block column (2p, 2) and X = L⁻¹ B, the Schur
        complement E = C_cc + R_i − Xᵀ X = M Mᵀ gives L' = [[L, 0], [Xᵀ, M]], so
        L'⁻¹ = [[L⁻¹, 0], [−M⁻¹ Xᵀ L⁻¹, M⁻¹]] and w' = (w, M⁻¹ (ν_ic − Xᵀ w))."""
        E = self.G[c, c] + self.R[i]
        nu = self.nu[i, c]
        p = len(pairs_lm)
        if p:
            B = self.G[pairs_lm, c].reshape(2 * p, 2)  # rows: the pairings so far; cols: (i, c)
            X = Linv @ B  # (2p, 2)
            E = E - X.T @ X
            nu = nu - X.T @ w
        factors = inverse_cholesky2(float(E[0, 0]), 0.5 * float(E[0, 1] + E[1, 0]), float(E[1, 1]))
        minv = None if factors is None else np.array([[factors[0], 0.0], [factors[1], factors[2]]])
        if minv is None:
            return None
        grown = np.zeros((2 * p + 2, 2 * p + 2))
        grown[: 2 * p, : 2 * p] = Linv
        grown[2 * p :, 2 * p :] = minv
        if p:
            grown[2 * p :, : 2 * p] = -(minv @ X.T) @ Linv
        wc = minv @ nu
        return grown, np.concatenate([w, wc]), float(wc @ wc)


def inverse_cholesky2(s00: float, s01: float, s11: float) -> tuple[float, float, float] | None:
    """(C⁻¹₀₀, C⁻¹₁₀, C⁻¹₁₁) of the lower triangular C⁻¹ with S = C Cᵀ = [[s00, s01], [s01, s11]];
    None if S is not positive definite."""
    if not s00 > 0.0:
        return None
    c00 = math.sqrt(s00)
    c10 = s01 / c00
    d = s11 - c10 * c10
    if not d > 0.0:
        return None
    c11 = math.sqrt(d)
    i10 = -c10 / (c00 * c11)
    return (1.0 / c00, i10, 1.0 / c11) if math.isfinite(i10) else None


@functools.lru_cache(maxsize=256)
def chi2_even_quantile(half_dof: int, probability: float) -> float:
    """The χ²(2 half_dof) quantile at `probability`: x with P(χ² ≤ x) = probability.

    The survival function of χ²(2k) is e^(−t) Σ_{j<k} t^j / j! at t = x / 2 (a Poisson sum);
    for k = 1 this is −2 ln(1 − p), the map's 2-dof gate. Bisection on t to full precision.
    """
    if half_dof < 1 or not 0.0 < probability < 1.0:
        raise ValueError(f"χ² quantile: need half_dof >= 1 and 0 < p < 1, got {half_dof}, {probability}")
    tail = math.log1p(-probability)
    if half_dof == 1:
        return -2.0 * tail

    def log_survival(t: float) -> float:
        term, total = 1.0, 1.0
        for j in range(1, half_dof):
            term *= t / j
            total += term
        return math.log(total) - t

    lo, hi = 0.0, float(half_dof)
    while log_survival(hi) > tail:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if log_survival(mid) > tail else (lo, mid)
    return 2.0 * hi
