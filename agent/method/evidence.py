"""How strongly the current map says "I am stored environment j" rather than "I am a new place".

W of eq. 1 averages the associated pairs only, so it cannot tell a map that explains all the
current landmarks from one that explains a few of them, and its absolute threshold is a number
per site. Here each candidate gets a log-likelihood ratio against a new place, from a generative
model of what a visit of environment j looks like (Bayesian model comparison: MacKay,
"Information Theory, Inference, and Learning Algorithms", 2003, ch. 28):

- An associated pair either still agrees with the stored landmark (probability 1 − ε): its
  aligned residual x_i is Gaussian, N(0, Σ_i) of eq. 3; or the landmark has changed since it was
  mapped (moved, exchanged; probability ε): it lies anywhere in room j, density 1/A_j. Under a
  new place every landmark lies anywhere in it: 1/A₀. Each pair adds
      log[(1 − ε) N(x_i; 0, Σ_i) + ε / A_j] + log A₀
  — a robust, mixture score (a moved landmark costs log ε + log(A₀/A_j), never more), so a room
  that differs by a few landmarks is still recognised, and named as changed.
- A current landmark whose id the stored map lacks was added since (ε / A_j against 1 / A₀).
- A stored landmark that the robot should have seen — in its camera's view during the visit
  (agent/method/views.py: given by the caller, in the current map's frame) — but did not, was
  taken down (ε) or missed all visit long (1 − ε) · p_miss: log[ε + (1 − ε) p_miss]. Without
  views this term is left out (a map file identified offline).
A_j is the area of stored map j's bounding box, A₀ that of the current map's, each grown by
`area_margin_m` on every side. A₀ is one number for every candidate: the ratios of all
candidates share their reference, so that the posterior compares like with like (a stored room
does not gain by being large: matching the same pairs in a larger room is no less a coincidence
under the new place).

Rooms that are twins. A new place is not always unlike every stored one: a site may have rooms
laid out alike (the same beacon plan, a copied layout), and one visit cannot tell "stored room j,
changed since" from "another room laid out like j". So a new place has two forms: unlike every
stored map (landmarks anywhere, the reference of the ratios), or a twin of stored map j — the
same model with a larger difference rate δ (twins differ in a good share of their landmarks,
a room changes in few), with prior weight ρ_j relative to a place unlike any. How much j's
twins differ is a distribution over δ, its twin forms (δ_c, w_c): the twin's likelihood is the
mixture Σ_c w_c p(visit | δ_c), since the rooms that resemble j may be a near-copy beside
rooms that share part of its layout by chance. Both are per map from `envid calibrate` (a room
that another room of the site resembles gets a larger ρ_j), else `twin_prior` shared evenly by
the stored maps and one form, `twin_difference`.
A visit that matches j in every landmark favours j over its twin by log((1 − ε)/(1 − δ)) per
landmark; each differing landmark favours the twin by log(δ/ε). A twin is another room: it
differs from j in at least one of j's landmarks, so its likelihood is the per-landmark model's
conditioned on that (`differs_somewhere`); a visit that saw every landmark of j where j has it
then leaves the twin almost nothing, where the unconditioned model gave it (1 − δ)^n of its
weight — with a near-copy's δ of 1/8 and eight landmarks, a third, enough to keep a stored room
from being accepted on a perfect visit. A current landmark that j lacks is a difference seen, and
leaves "none differs" nothing: where landmarks look alike, a near-copy's moved landmark shows only
so (it pairs with no stored instance), and without this a held-out near-copy whose old place was
never in view was taken for its room (three classes, 40 rooms: 10 % false accepts). (A room that no
landmark tells from j is j as far as any visit can tell: such maps are one place,
`agent.offline.calibration.same_places`.)

The posterior over {stored maps} ∪ {new place (unlike, or any twin)} uses the prior
`new_place_prior` for a new place, shared by the stored maps otherwise; `temperature` τ scales
the log-likelihood ratios (temperature scaling, Guo et al., "On calibration of modern neural
networks", ICML 2017): below 1 where the landmarks of one map are less independent than the
model treats them (they share the robot's pose errors), above 1 where the visits decide more
sharply than its priors of change (ε) and of twins (ρ, δ) let them. `envid calibrate` estimates
ρ and δ from the database itself (leave-one-out visits show how alike its rooms are), then τ and
the acceptance posterior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_LOG_2PI = math.log(2.0 * math.pi)
_LOG_DENSITY_AREA_CAP = 700.0  # below log of the largest float64 (709.8)
_TINY = float(np.finfo(float).tiny)


@dataclass(frozen=True)
class EvidenceParams:
    """The parts of the visit model these functions read (module docstring). change_probability:
    ε; miss_probability: p_miss of a landmark in view for a whole visit; new_place_prior: prior of
    a new place; temperature: τ on the log-likelihood ratios. (The twin priors ρ_j and differences
    δ_j are per map: identify.per_map; the view range and the margin of A are the caller's.)"""

    change_probability: float = 0.05
    miss_probability: float = 0.1
    new_place_prior: float = 0.5
    temperature: float = 1.0


def pair_log_density(d2: np.ndarray, log_det: np.ndarray, facing: np.ndarray | None = None) -> np.ndarray:
    """log N(x; 0, Σ) of 2-D residuals from their d² = xᵀ Σ⁻¹ x and log det Σ (same shapes).

    facing: (same shape) True where the pair's residual is 3-D, (x, e_φ) with the facing error
    e_φ: d² and log det then hold e_φ² / v_φ and log v_φ too (matching.pair_fit), and the density
    is that of (x, e_φ) relative to a facing uniform on the circle (1 / 2π), the facing density that
    a changed landmark and a new place give it: so the areas A of the module docstring stay the
    references of every pair. None (the default): every pair is 2-D.
    """
    density = -0.5 * d2 - 0.5 * log_det - _LOG_2PI
    if facing is None:
        return density
    # log N(e_φ; 0, v_φ) + log 2π = −e_φ²/(2v_φ) − ½ log v_φ + ½ log 2π; the first two are in d², log det.
    with_facing: np.ndarray = density + np.where(facing, 0.5 * _LOG_2PI, 0.0)
    return with_facing


def log_area_m2(extent_m: np.ndarray, margin_m: float) -> np.ndarray:
    """log A (m²) for bounding-box extents (B, 2) (width, height in m) grown by margin_m each side."""
    grown = np.maximum(extent_m + 2.0 * margin_m, 1e-3)
    area: np.ndarray = np.log(grown[:, 0]) + np.log(grown[:, 1])
    return area


def pair_terms(log_density: np.ndarray, log_area: np.ndarray, log_area_new: float,
               difference: float | np.ndarray) -> np.ndarray:
    """(..., B, k) each pair's share of the log-likelihood ratio: log[(1 − d) N(x_i) + d / A_j] + log A₀,
    from log N(x_i) (B, k), log A_j (B,) and the difference rate d (a number, one per candidate (B,),
    or several rates per candidate (..., B) at once)."""
    d = _rates(difference, log_area)[..., None]
    # (1 − d) N(x_i) A_j + d in the linear domain: one exp per pair serves every rate. Above e^700,
    # N(x_i) A_j is taken out as a factor (of no other term's size: d is nothing beside it), so it
    # never overflows; a pair of no density (log N = −∞) has none to take out.
    fit = log_density + log_area[:, None]
    excess = np.maximum(fit - _LOG_DENSITY_AREA_CAP, 0.0)
    fit -= excess
    np.exp(fit, out=fit)
    # Against room j's own changed-landmark density ε / A_j, referred to the new place's 1 / A₀.
    terms: np.ndarray = np.log((1.0 - d) * fit + d)
    excess += (log_area_new - log_area)[:, None]
    terms += excess
    return terms


def _rates(difference: float | np.ndarray, log_area: np.ndarray) -> np.ndarray:
    """The difference rate(s) broadcast to (..., B) against the candidates' log A_j (B,)."""
    d = np.asarray(difference, dtype=float)
    if d.shape[-1:] == log_area.shape:  # already one per candidate (the common case: no broadcast to make)
        return d
    return np.broadcast_to(d, np.broadcast_shapes(d.shape, log_area.shape))


def log_likelihood_ratio(log_density: np.ndarray, mask: np.ndarray, log_area: np.ndarray,
                         log_area_new: float, n_added: np.ndarray, n_unseen: np.ndarray,
                         difference: float | np.ndarray, miss_probability: float) -> np.ndarray:
    """log p(current map | stored map b, landmarks differing at rate `difference`) − log p(current
    map | a place unlike every stored one), per candidate (B,) (or (..., B) for several rates).

    log_density, mask: (B, k) per pair log N(x_i; 0, Σ_i) at the alignment, and where a pair
    exists; log_area: (B,) log A_j; log_area_new: log A₀; n_added: (B,) current landmarks the
    stored map lacks; n_unseen: (B,) stored landmarks in the camera's view that the current map
    lacks. `difference` is ε for the room itself, δ_b for its twin (a number, or one per
    candidate (B,), or several per candidate (..., B): the ratios of each at once).
    """
    d = _rates(difference, log_area)
    # np.add.reduce rather than .sum: a Python call less, on arrays this small.
    pairs = np.add.reduce(np.where(mask, pair_terms(log_density, log_area, log_area_new, d), 0.0), axis=-1)
    unseen = np.log(d + (1.0 - d) * miss_probability)
    llr: np.ndarray = pairs + n_added * (np.log(d) + log_area_new - log_area) + n_unseen * unseen
    return llr


def differs_somewhere(log_density: np.ndarray, mask: np.ndarray, log_area: np.ndarray, n_added: np.ndarray,
                      n_unseen: np.ndarray, n_stored: np.ndarray, difference: np.ndarray, miss_probability: float
                      ) -> np.ndarray:
    """What conditioning a twin on differing in at least one of its room's landmarks adds to its
    log-likelihood ratio (`log_likelihood_ratio` at rate δ = `difference`), per candidate (B,) or
    (..., B) for several rates: log P(some landmark differs | the visit) − log P(some landmark
    differs) under the per-landmark model (module docstring, "Rooms that are twins").

    Each of room j's n_stored landmarks differs in the twin with probability δ; the visit's
    likelihood is a product of one factor per landmark, (1 − δ)·a + δ·c (agrees: a, differs: c).
    The part of it where none differs is the product of (1 − δ)·a alone, so the share of the
    likelihood where one does is 1 − Π q_i, q_i = (1 − δ) a_i / ((1 − δ) a_i + δ c_i): for a pair
    a/c = N(x_i)·A_j, for a landmark in view but unseen p_miss/1, for one never in view 1/1; and
    P(some landmark differs) = 1 − (1 − δ)^n_stored. All in logs: a pair that fits costs little,
    a pair that fits nowhere (N = 0) makes its q 0 and the correction nothing. A current landmark
    that room j lacks (n_added (B,) > 0) is a difference seen: where landmarks look alike, a moved
    one shows as such (it pairs with no stored instance), so "none differs" has no share of the
    likelihood there and the correction is the whole −log P(some landmark differs).
    """
    d = _rates(difference, log_area)
    # log q_i = −log(1 + δ/(1 − δ) · e^(−log N(x_i) A_j)), e^(−…) capped at e^700: there a pair's q
    # is 0 to double precision either way (it fits nowhere: it differs, surely).
    inverse_fit = np.exp(np.minimum(-(log_density + log_area[:, None]), 700.0))  # (B, k)
    log_q = -np.log1p((d / (1.0 - d))[..., None] * inverse_fit)
    log_agree = np.log1p(-d)
    log_none = (np.add.reduce(np.where(mask, log_q, 0.0), axis=-1)
                + n_unseen * (log_agree + math.log(miss_probability) - np.log(d + (1.0 - d) * miss_probability))
                + (n_stored - np.add.reduce(mask, axis=-1) - n_unseen) * log_agree)
    log_none = np.where(n_added > 0, -np.inf, log_none)
    # Every landmark agreeing beyond double precision leaves the twin the smallest positive share.
    correction: np.ndarray = (np.log(np.maximum(-np.expm1(log_none), _TINY))
                              - np.log(-np.expm1(n_stored * log_agree)))
    return correction


def changed_pairs(log_density: np.ndarray, mask: np.ndarray, log_area: np.ndarray,
                  params: EvidenceParams) -> np.ndarray:
    """(B, k) pairs more likely changed than agreeing: ε > (1 − ε) N(x_i) A."""
    eps = params.change_probability
    agree = math.log1p(-eps) + log_density + log_area[:, None]
    changed: np.ndarray = mask & (agree < math.log(eps))
    return changed


def posteriors(llr: np.ndarray, llr_twin: np.ndarray, rho: np.ndarray, rho_total: float, n_stored: int,
               params: EvidenceParams) -> tuple[np.ndarray, float]:
    """Posterior of each candidate map (m,) and of a new place (unlike any, or a twin), from the
    candidates' log-likelihood ratios (m,) as themselves and as twins, and their twin priors ρ_j
    (m,) with ρ_total the sum over all stored maps: given a new place, it is a twin of j with
    probability ρ_j / (1 + ρ_total) and unlike any with 1 / (1 + ρ_total).

    The maps' prior is shared by all `n_stored` maps of the database; the maps that are not
    candidates share too few landmarks to carry weight (their likelihood holds ε per landmark)
    and are left out of the sums. No candidate: ((), 1.0).
    """
    if llr.size == 0:
        return np.zeros(0), 1.0
    tau, prior = params.temperature, params.new_place_prior
    log_prior_map = math.log1p(-prior) - math.log(max(n_stored, llr.size))
    log_new = math.log(prior) - math.log1p(rho_total)
    # log 0 = −inf: a map without a twin gives that form no weight.
    log_prior_twin = log_new + np.log(rho, out=np.full(rho.shape, -np.inf), where=rho > 0)
    logits = np.concatenate([tau * llr + log_prior_map, tau * llr_twin + log_prior_twin, [log_new]])
    weights = np.exp(logits - np.maximum.reduce(logits))
    weights /= np.add.reduce(weights)
    m = llr.size
    return weights[:m], float(np.add.reduce(weights[m:]))
