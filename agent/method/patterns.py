"""Correspondences without unique ids: landmark triangles indexed over every stored map at once.

When landmarks share a class (a fleet's one kind of beacon, a palette of few colours, lamps that
all look alike), the pairs of eq. 1 are not given by the ids, and trying every assignment grows
exponentially with the landmarks (the paper's first open problem). Star trackers solve the same
"all stars look alike" problem with a catalogue of small star patterns built offline (the
triangle method, Liebe, IEEE AES Magazine 1992; geometric hashing, Lamdan & Wolfson, ICCV 1988;
the open tetra3 solver's pattern catalogue), then verify the alignment a pattern proposes. Here:

- Index, once per database: every triangle of every stored map, keyed by what a rigid motion
  keeps — its sides sorted (s0 ≤ s1 ≤ s2, the vertices named by the side opposite them), their
  vertices' classes in that order, and its turn sense (a rotation keeps it, a mirror image does
  not) — sorted by (key, s2), so that all lookups are two binary searches each.
- Query: every triangle of the current map, in each vertex order its sides allow within their
  tolerance (a near-isosceles triangle can sort either way), looks up the stored triangles of the
  same key whose three sides agree within z·σ, σ² the variance of the difference of the two side
  lengths (each side's variance along its direction, from both landmarks' covariances and the
  unmodelled error σ_model), z such that a stored map sharing all but one of the current
  landmarks goes unproposed with at most the Mahalanobis gate's tail probability (χ²(2) >
  gate_d2; `side_tolerance_sigmas`). Each hit proposes three pairs and so an alignment.
- Verification, all proposals in one vectorised pass: every current landmark is moved into the
  proposal's stored map and paired with the nearest stored landmark of its class inside the gate
  (d² of eq. 3 ≤ gate_d2), one current landmark per stored one (the nearer wins). Each stored map
  keeps its proposal with the most pairs (then the least summed d²), re-pairs once at the
  least-squares alignment of those pairs, and that correspondence is scored as an id-based one
  is (agent/method/identify.py: W refined exactly, then the evidence).

Unique ids are the special case with one landmark per class: the only proposal of a stored map is
the id-based correspondence. Identification uses this search only where classes repeat (module
identify), so unique-id databases keep today's code and results.

Costs: every triangle of a map of up to `_NEIGHBOURS` + 1 landmarks (120 for a 10-landmark map);
in a larger map only each landmark's triangles with two of its `_NEIGHBOURS` nearest — local
patterns, as star trackers use a star's near neighbours — so the index grows with the landmarks,
not their cube (a map of 10 000 landmarks, the largest the limits admit, holds at most 360 000);
each triangle holds three rows, three sides, three side variances and a key (≈ 64 B). A query of k
landmarks makes up to 6 lookups per triangle and verifies its hits in passes of at most
`_VERIFY_ENTRIES` (proposal, current landmark, stored landmark) entries, so temporaries stay
bounded however many stored triangles agree (an all-alike database of many similar rooms).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from agent.method.matching import weighted_procrustes

# (proposal, current landmark, stored landmark) entries per verification pass: bounds temporaries.
_VERIFY_ENTRIES = 1 << 22
# A landmark's triangles are with two of this many nearest neighbours (all triangles of a map of
# up to _NEIGHBOURS + 1 landmarks: every room of the suites and the paper).
_NEIGHBOURS = 9
# Maps of up to this many landmarks have every triangle indexed.
FULL_PATTERNS = _NEIGHBOURS + 1
# Maps that could pair this many fewer landmarks than the best verified one are verified too.
_SLACK_PAIRS = 2
# Bins of the longest side, in typical tolerances: a lookup spans two or three (speed only).
_BIN_TOLERANCES = 2.0
# The six vertex orders of a triangle, as index triples into its three vertices.
_ORDERS = np.array(list(itertools.permutations(range(3))), dtype=np.int64)


def side_tolerance_sigmas(gate_d2: float, landmarks: int) -> float:
    """z of the side test for a current map of `landmarks` landmarks: a stored map that shares all
    but one of them (m = landmarks − 1, at least 3 and counted as at most 4) has every one of its
    triangles missed with at most the probability that a 2-D Mahalanobis distance exceeds the gate,
    tail = P(χ²(2) > gate_d2) = exp(−gate_d2 / 2); each side falls outside z·σ independently, with
    q = P(|N(0, 1)| > z).

    - m = 3: one triangle, missed when any of its three sides is: 1 − (1 − q)³ = tail.
    - m ≥ 4: every triangle of m landmarks is missed only when the sides outside their tolerance
      leave none whole. Among 4 landmarks that takes two disjoint sides at least (each of the 4
      triangles holds one of them: 3 pairs of sides), so 3q² = tail to leading order; more
      landmarks need more sides out (5 need 4 of their 10), which is rarer still.

    All but one: a room in which one landmark changed, or a current map holding one landmark the
    stored map lacks, is still proposed. A stored map that pairs fewer (2 or more landmarks it does
    not explain) pays several nats for each (agent/method/evidence.py), and its share of the
    posterior with it. At the default gate z is 3.59 for 3 or 4 landmarks and 2.36 from 5 on. The
    tolerance sets how many chance matches are verified (they grow as z³): a 10-landmark room not
    stored, among 1000 rooms of 2 classes, meets 4 000 stored triangles by chance, where each side
    at the gate's own tail (3.29, the rule before) met 10 300.
    """
    tail = math.exp(-0.5 * gate_d2)
    # m = 3 up to 4 landmarks: 1 − (1 − q)³ = tail; m ≥ 4 from 5 on: 3q² = tail.
    side_miss = -math.expm1(math.log1p(-tail) / 3.0) if landmarks <= 4 else math.sqrt(tail / 3.0)
    return NormalDist().inv_cdf(1.0 - 0.5 * side_miss)


@dataclass(frozen=True)
class Landmarks:
    """Landmarks of one or many maps in the form the search needs.

    xy: (N,) positions as x + iy (m); var_m2: (N,) mean variance of each covariance and aniso_m2
    (N,) its anisotropy (complex, matching.complex_covs), m²; classes: (N,) int64 class codes."""

    xy: np.ndarray
    var_m2: np.ndarray
    aniso_m2: np.ndarray
    classes: np.ndarray

    def side_variances(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lengths (m) and length variances (m²) of the sides between rows a and b (same shapes):
        uᵀ (Σ_a + Σ_b) u along the unit direction u of the side."""
        d = self.xy[b] - self.xy[a]
        length = np.abs(d)
        u2 = np.where(length > 0, d / np.where(length > 0, length, 1.0), 1.0) ** 2  # e^{2iφ}
        aniso = self.aniso_m2[a] + self.aniso_m2[b]
        # uᵀ (m I + [[α, β], [β, −α]]) u = m + Re(ā·u²) for u = e^{iφ}.
        return length, self.var_m2[a] + self.var_m2[b] + (aniso.conj() * u2).real


@functools.cache
def _triangles_of(n: int) -> np.ndarray:
    """(C(n, 3), 3) every vertex triple of n points, as indices."""
    return np.array(list(itertools.combinations(range(n), 3)), dtype=np.int64).reshape(-1, 3)


@functools.cache
def _pairs_of(n: int) -> np.ndarray:
    """(C(n, 2), 2) every pair of n points, as indices."""
    return np.array(list(itertools.combinations(range(n), 2)), dtype=np.int64).reshape(-1, 2)


def patterns_of(xy: np.ndarray) -> np.ndarray:
    """(T, 3) the vertex triples (indices, increasing) of the points xy (n,) (x + iy) that are
    indexed: every one for n ≤ FULL_PATTERNS, else each point with two of its _NEIGHBOURS nearest."""
    n = len(xy)
    if n <= FULL_PATTERNS:
        return _triangles_of(n)
    near = np.empty((n, _NEIGHBOURS), dtype=np.int64)
    rows = max(1, _VERIFY_ENTRIES // n)
    for lo in range(0, n, rows):
        d = np.abs(xy[lo:lo + rows, None] - xy[None, :])
        d[np.arange(d.shape[0]), np.arange(lo, lo + d.shape[0])] = np.inf  # not its own neighbour
        near[lo:lo + rows] = np.argpartition(d, _NEIGHBOURS - 1, axis=1)[:, :_NEIGHBOURS]
    two = _pairs_of(_NEIGHBOURS)
    tri = np.concatenate([np.repeat(np.arange(n), len(two))[:, None], near[:, two].reshape(-1, 2)], axis=1)
    tri.sort(axis=1)
    return np.unique(tri, axis=0)


def _canonical(marks: Landmarks, tri: np.ndarray, orders: np.ndarray) -> tuple[np.ndarray, ...]:
    """Triangles `tri` (T, 3) (landmark rows) put in the vertex orders `orders` (T, 3) (indices into
    each triangle's vertices): the rows in that order, the sides opposite each vertex and their
    variances (T, 3), and the turn sense (T,) (True: counter-clockwise)."""
    rows = np.take_along_axis(tri, orders, axis=1)
    a, b, c = rows[:, 0], rows[:, 1], rows[:, 2]
    lengths, variances = zip(*(marks.side_variances(p, q) for p, q in ((b, c), (a, c), (a, b))), strict=True)
    turn = ((marks.xy[b] - marks.xy[a]).conj() * (marks.xy[c] - marks.xy[a])).imag > 0
    return rows, np.stack(lengths, axis=1), np.stack(variances, axis=1), turn


def _keys(classes: np.ndarray, turn: np.ndarray, n_classes: int) -> np.ndarray:
    """(T,) int64 key of triangles with vertex classes (T, 3) (dense codes < n_classes) and turn sense."""
    c = classes.astype(np.int64)
    key: np.ndarray = ((c[:, 0] * n_classes + c[:, 1]) * n_classes + c[:, 2]) * 2 + turn
    return key


@dataclass(frozen=True)
class Proposals:
    """Candidate correspondences, one per stored map that any pattern matched.

    maps: (B,) map rows (increasing); slots: (k, B) the stored landmark row paired with each
    current landmark in each map (−1: none)."""

    maps: np.ndarray
    slots: np.ndarray


class TriangleIndex:
    """The triangles of M stored maps (module docstring), built with array operations per map size.

    marks: the stored landmarks (N rows); starts: (M + 1,) map b owns rows starts[b]:starts[b + 1];
    maps: the map rows indexed (the others are never proposed); z: the side tolerance in σ
    (side_tolerance_sigmas), which sizes the bins of the longest side (speed only: every lookup
    checks all three sides exactly).
    A query's landmarks carry the unmodelled error σ_model² in their covariances (as the current
    map's do in identify), so that every side and pair counts it once per landmark pair.
    """

    def __init__(self, marks: Landmarks, starts: np.ndarray, maps: np.ndarray, z: float):
        self.marks = marks
        self.starts = starts
        # Classes as dense codes, so that a key of three classes and a turn fits an int64.
        self.class_values, dense = np.unique(marks.classes, return_inverse=True)
        self.dense_classes = dense.astype(np.int64)
        sizes = starts[maps + 1] - starts[maps]
        parts = []
        small = (sizes >= 3) & (sizes <= FULL_PATTERNS)
        for n in np.unique(sizes[small]).tolist():
            of_size = maps[sizes == n]
            parts.append((starts[of_size][:, None, None] + _triangles_of(n)[None]).reshape(-1, 3))
        # A larger map's local patterns, one map at a time (they are few, and each is large).
        self.local = np.zeros(len(starts) - 1, dtype=bool)
        self.local[maps[sizes > FULL_PATTERNS]] = True
        for b in np.flatnonzero(self.local).tolist():
            parts.append(starts[b] + patterns_of(marks.xy[starts[b]:starts[b + 1]]))
        tri = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)
        # The canonical order: vertices by the side opposite them, shortest first.
        first = np.argsort(np.stack([np.abs(marks.xy[tri[:, 1]] - marks.xy[tri[:, 2]]),
                                     np.abs(marks.xy[tri[:, 0]] - marks.xy[tri[:, 2]]),
                                     np.abs(marks.xy[tri[:, 0]] - marks.xy[tri[:, 1]])], axis=1), axis=1,
                           kind="stable")
        rows, sides, variances, turn = _canonical(marks, tri, first)
        self.n_classes = max(len(self.class_values), 1)
        keys = _keys(self.dense_classes[rows], turn, self.n_classes)
        # One sorted axis: key, bin of the longest side, then the middle side, so that a lookup
        # is two binary searches per bin its longest side's tolerance reaches (two or three).
        self.key_values, key_rank = np.unique(keys, return_inverse=True)
        typical_sd = math.sqrt(2.0 * float(np.median(variances))) if len(variances) else 0.1
        self.bin_m = max(_BIN_TOLERANCES * z * typical_sd, 1e-3)
        bins = np.floor(sides[:, 2] / self.bin_m).astype(np.int64)
        self.n_bins = int(bins.max(initial=0)) + 2
        self.span_m = float(sides[:, 1].max(initial=0.0)) * 2.0 + 1.0
        order = np.lexsort((sides[:, 1], bins, key_rank))
        self.sorted_axis = (key_rank[order] * self.n_bins + bins[order]) * self.span_m + sides[order, 1]
        self.rows, self.sides_m, self.side_vars_m2 = rows[order], sides[order], variances[order]
        self.max_side_var_m2 = float(variances.max(initial=0.0))
        self.owner = np.searchsorted(starts, self.rows[:, 0], side="right") - 1
        # Per stored landmark, what the pairing's pre-test reads (`_pair`): the largest eigenvalue of
        # its covariance and its squared distance from the origin; a last entry for "no landmark"
        # (row −1), which no current landmark comes near.
        self._reach_m2 = np.append(marks.var_m2 + np.abs(marks.aniso_m2), -np.inf)
        self._radius2_m2 = np.append(np.abs(marks.xy) ** 2, 0.0)

    def __len__(self) -> int:
        return len(self.rows)

    def dense(self, classes: np.ndarray) -> np.ndarray:
        """Class codes as this index's dense codes; −1 for a class no stored landmark has."""
        at = np.minimum(np.searchsorted(self.class_values, classes), max(len(self.class_values) - 1, 0))
        found = self.class_values[at] == classes if len(self.class_values) else np.zeros(classes.shape, bool)
        return np.where(found, at, -1)

    def lookup(self, current: Landmarks, z: float) -> tuple[np.ndarray, np.ndarray]:
        """Every (current triangle order, stored triangle) whose key and sides agree: the current
        landmark rows in the stored triangle's vertex order (H, 3) and the stored triangles (H,)."""
        k = len(current.xy)
        if k < 3 or len(self) == 0:
            return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
        tri = patterns_of(current.xy)
        # Each triangle in all six orders; an order is asked for where its sides could sort so.
        t = len(tri)
        orders = np.tile(_ORDERS, (t, 1))
        rows, sides, variances, turn = _canonical(current, np.repeat(tri, 6, axis=0), orders)
        tolerance = z * np.sqrt(variances + self.max_side_var_m2)
        could = (sides[:, 0] <= sides[:, 1] + tolerance[:, 0] + tolerance[:, 1]) & (
            sides[:, 1] <= sides[:, 2] + tolerance[:, 1] + tolerance[:, 2])
        dense = self.dense(current.classes)[rows]
        could &= (dense >= 0).all(axis=1)
        rows, sides, variances, turn, dense, tolerance = (a[could] for a in (rows, sides, variances, turn, dense,
                                                                               tolerance))
        keys = _keys(dense, turn, self.n_classes)
        at = np.minimum(np.searchsorted(self.key_values, keys), max(len(self.key_values) - 1, 0))
        known = self.key_values[at] == keys
        first_bin = np.floor(np.maximum(sides[:, 2] - tolerance[:, 2], 0.0) / self.bin_m).astype(np.int64)
        last_bin = np.minimum(np.floor((sides[:, 2] + tolerance[:, 2]) / self.bin_m).astype(np.int64), self.n_bins - 1)
        n_bins = np.where(known, np.maximum(last_bin - first_bin + 1, 0), 0)
        by_bin = np.repeat(np.arange(len(keys)), n_bins)
        bin_of = first_bin[by_bin] + np.arange(by_bin.size) - np.repeat(np.cumsum(n_bins) - n_bins, n_bins)
        base = (at[by_bin] * self.n_bins + bin_of) * self.span_m + sides[by_bin, 1]
        lo = np.searchsorted(self.sorted_axis, base - tolerance[by_bin, 1], side="left")
        hi = np.searchsorted(self.sorted_axis, base + tolerance[by_bin, 1], side="right")
        counts = hi - lo
        query = np.repeat(by_bin, counts)
        stored = np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))
        # The shortest side is not in the sort, and most of the range fails on it: tested first at
        # the widest tolerance any stored triangle allows (one column, its rows read in order), then all
        # three sides exactly on what is left.
        short = np.abs(sides[query, 0] - self.sides_m[stored, 0]) <= tolerance[query, 0]
        query, stored = query[short], stored[short]
        agree = (np.abs(sides[query] - self.sides_m[stored])
                 <= z * np.sqrt(variances[query] + self.side_vars_m2[stored])).all(axis=1)
        return rows[query[agree]], stored[agree]

    def propose(self, current: Landmarks, gate_d2: float) -> Proposals:
        """The best correspondence of each stored map that some pattern of `current` matches and
        that could come within `_SLACK_PAIRS` pairs of the best one found.

        m landmarks paired with a map give C(m, 3) triangles, each missed only when a side falls
        outside its tolerance (below 1 % at the usual gates), so a map with h hits pairs at most
        the m with C(m, 3) ≤ 2h (half its triangles missed: negligible). The maps that could pair
        the most are verified first; of the others, only those that could reach within
        _SLACK_PAIRS of the best verified count: each pair short costs a map the gain of a pair
        plus the cost of an unexplained landmark (agent/method/evidence.py), several nats, so
        their share of the posterior is negligible (and they are never the answer)."""
        k = len(current.xy)
        cur_rows, stored = self.lookup(current, side_tolerance_sigmas(gate_d2, k))
        if stored.size == 0:
            return Proposals(np.zeros(0, dtype=np.int64), np.zeros((k, 0), dtype=np.int64))
        maps = self.owner[stored]
        hits = np.bincount(maps, minlength=len(self.starts) - 1)
        half_triangles = np.array([math.comb(m, 3) / 2 for m in range(k + 1)])
        reach = np.searchsorted(half_triangles, hits, side="right") - 1  # (M,) the most pairs possible
        if k > FULL_PATTERNS:  # local patterns: m pairs need not give C(m, 3) hits
            reach[:] = k
        reach[self.local] = k
        first = self._best_per_map(current, cur_rows, stored, reach[maps] == reach.max(), gate_d2)
        most = int(first[2].max(initial=0))
        rest = self._best_per_map(current, cur_rows, stored,
                                  (reach[maps] < reach.max()) & (reach[maps] >= most - _SLACK_PAIRS), gate_d2)
        winners, slots, n = (np.concatenate([a, b]) for a, b in zip(first, rest, strict=True))
        winners, slots = winners[n >= 3], slots[n >= 3]
        # Re-pair once at the least-squares alignment of each winner's pairs (a triangle's own
        # alignment is rough far from it).
        rotation, shift = _alignment(np.broadcast_to(current.xy, slots.shape), self.marks.xy[np.maximum(slots, 0)],
                                     slots >= 0)
        slots, _ = self._pair_in_passes(current, winners, rotation, shift, gate_d2)
        keep = (slots >= 0).sum(axis=1) >= 3
        order = np.argsort(winners[keep])
        return Proposals(winners[keep][order], np.ascontiguousarray(slots[keep][order].T))

    def _best_per_map(self, current: Landmarks, cur_rows: np.ndarray, stored: np.ndarray, chosen: np.ndarray,
                      gate_d2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Verify the hits `chosen` (bool over the hits); per map their proposal with the most pairs,
        then the least summed d²: (maps, slots (B, k), pairs (B,))."""
        cur_rows, stored = cur_rows[chosen], stored[chosen]
        maps = self.owner[stored]
        if maps.size == 0:
            return maps, np.zeros((0, len(current.xy)), dtype=np.int64), np.zeros(0, dtype=np.int64)
        rotation, shift = _alignment(current.xy[cur_rows], self.marks.xy[self.rows[stored]],
                                     np.ones(cur_rows.shape, dtype=bool))
        slots, d2 = self._pair_in_passes(current, maps, rotation, shift, gate_d2)
        paired = slots >= 0
        n, d2_sum = paired.sum(axis=1), np.where(paired, d2, 0.0).sum(axis=1)
        # Per map the most pairs, then the least summed d² (ties: the first hit): one stable sort
        # of an integer key (map, then fewest missing), then the least d² of each run.
        k = len(current.xy)
        group = maps * (k + 1) + (k - n)
        order = np.argsort(group, kind="stable")
        runs = order[_least_per_run(group[order], d2_sum[order])]
        best = runs[np.r_[True, maps[runs][1:] != maps[runs][:-1]]]
        return maps[best], slots[best], n[best]

    def _pair_in_passes(self, current: Landmarks, maps: np.ndarray, rotation: np.ndarray, shift: np.ndarray,
                        gate_d2: float) -> tuple[np.ndarray, np.ndarray]:
        """`_pair` in passes of at most _VERIFY_ENTRIES (proposal, current, stored) entries."""
        sizes = self.starts[maps + 1] - self.starts[maps]
        step = max(1, _VERIFY_ENTRIES // max(len(current.xy) * int(sizes.max(initial=1)), 1))
        if len(maps) <= step:
            return self._pair(current, maps, rotation, shift, gate_d2)
        parts = [self._pair(current, maps[lo:lo + step], rotation[lo:lo + step], shift[lo:lo + step], gate_d2)
                 for lo in range(0, len(maps), step)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _pair(self, current: Landmarks, maps: np.ndarray, rotation: np.ndarray, shift: np.ndarray,
              gate_d2: float) -> tuple[np.ndarray, np.ndarray]:
        """Pair the current landmarks with stored map maps[h]'s, moved by z = rotation[h] (unit
        complex) and shift[h] (m, x + iy): (H, k) the stored row of each current landmark's
        partner (−1: none inside the gate, or a nearer one took it) and its d² (inf: none).

        Most pairs of a proposal are far apart: a Euclidean test first keeps only those that can
        pass the gate (d² ≥ |x|² / λ_max(Σ_i), λ_max(Σ_i) ≤ λ_max(Σ_l) + λ_max(Σ')), and the
        exact d² of eq. 3 is computed for those alone. The test runs over every (proposal, current,
        stored) entry, so it is written as 2 m·s − (|m|² − g·λ_l) − (|s|² − g·λ') ≥ 0, m the moved
        current landmark and s the stored one: one batched product of the vectors (2m, g·λ_l − |m|²,
        −1) and (s, 1, |s|² − g·λ'), no difference x materialised (it is taken for the few that
        pass). It keeps a few rounding units more than the direct form (`slack_m2`), never fewer;
        the exact d² decides."""
        marks = self.marks
        sizes = self.starts[maps + 1] - self.starts[maps]
        column = np.arange(int(sizes.max(initial=0)))
        stored = np.where(column < sizes[:, None], self.starts[maps][:, None] + column, -1)  # (H, n)
        moved = rotation[:, None] * current.xy[None, :] + shift[:, None]  # (H, k)
        stored_xy = marks.xy[np.maximum(stored, 0)]  # (H, n)
        lam_cur = current.var_m2 + np.abs(current.aniso_m2)
        moved_r2, stored_r2 = moved.real**2 + moved.imag**2, self._radius2_m2[stored]
        # The expanded form's rounding: a few units of the largest squared radius of the pass.
        slack_m2 = 16.0 * np.finfo(float).eps * (moved_r2.max(initial=0.0) + stored_r2.max(initial=0.0))
        u = np.empty((*moved.shape, 4))  # (H, k, 4), each column written in place
        np.multiply(moved.real, 2.0, out=u[..., 0])
        np.multiply(moved.imag, 2.0, out=u[..., 1])
        np.subtract(gate_d2 * lam_cur + slack_m2, moved_r2, out=u[..., 2])
        u[..., 3] = -1.0
        v = np.empty((len(maps), 4, len(column)))  # (H, 4, n)
        v[:, 0], v[:, 1], v[:, 2] = stored_xy.real, stored_xy.imag, 1.0
        np.subtract(stored_r2, gate_d2 * self._reach_m2[stored], out=v[:, 3])
        # The entries that pass, in (h, i, c) order, which every selection below keeps.
        h, i_c = np.divmod(np.flatnonzero(np.matmul(u, v) >= 0.0), len(current.xy) * len(column))
        i, c = np.divmod(i_c, len(column))
        rows = stored[h, c]
        same = current.classes[i] == marks.classes[rows]
        h, i, c, rows = h[same], i[same], c[same], rows[same]
        x = moved[h, i] - marks.xy[rows]
        z = rotation[h]
        var = current.var_m2[i] + marks.var_m2[rows]
        aniso = z * z * current.aniso_m2[i] + marks.aniso_m2[rows]
        x_conj = x.conj()
        d2 = (x_conj * (var * x - aniso * x_conj)).real / (var * var - (aniso.real**2 + aniso.imag**2))
        inside = d2 <= gate_d2
        h, i, c, rows, d2 = h[inside], i[inside], c[inside], rows[inside], d2[inside]
        # Each current landmark takes its nearest (its entries are one run already); then each
        # stored one keeps its nearest claimant: most have one, the others' claims are made one
        # run by a stable sort.
        first = _least_per_run(h * len(current.xy) + i, d2)
        h, i, c, rows, d2 = h[first], i[first], c[first], rows[first], d2[first]
        claimed = h * len(column) + c
        contested = np.bincount(claimed, minlength=len(maps) * len(column))[claimed] > 1
        by_stored = np.flatnonzero(contested)[np.argsort(claimed[contested], kind="stable")]
        first = np.concatenate([np.flatnonzero(~contested),
                                by_stored[_least_per_run(claimed[by_stored], d2[by_stored])]])
        h, i, rows, d2 = h[first], i[first], rows[first], d2[first]
        slots = np.full((len(maps), len(current.xy)), -1, dtype=np.int64)
        best = np.full(slots.shape, np.inf)
        slots[h, i], best[h, i] = rows, d2
        return slots, best


def _least_per_run(key: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Indices of the entry of least d2 in each run of equal `key` (flat arrays; the first of equals),
    in run order: one pass, no sort."""
    if key.size == 0:
        return np.zeros(0, dtype=np.int64)
    new_run = np.r_[True, key[1:] != key[:-1]]
    starts = np.flatnonzero(new_run)
    if starts.size == key.size:  # every run a single entry: the common case
        return starts
    run = np.cumsum(new_run) - 1
    at_least = np.flatnonzero(d2 == np.minimum.reduceat(d2, starts)[run])
    first: np.ndarray = at_least[np.r_[True, run[at_least][1:] != run[at_least][:-1]]]
    return first


def _alignment(cur: np.ndarray, sto: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rigid motion (unit complex rotation, shift as x + iy, both (H,)) that best maps the points
    cur (H, k) onto sto (H, k) (x + iy) where mask (H, k) holds: the paper's closed form (eq. 6–7,
    unweighted), matching.weighted_procrustes in its fast layout, pairs first (the same numbers,
    in half the time of pairs last at thousands of proposals)."""
    cur, sto, weights = (np.ascontiguousarray(a.T) for a in (cur, sto, mask.astype(float)))
    theta, T, _, _ = weighted_procrustes(weights, cur.real, cur.imag, sto.real, sto.imag, axis=0)
    return np.exp(1j * theta), T[..., 0] + 1j * T[..., 1]


def assignment_log_count(slots: np.ndarray, classes: np.ndarray, multiplicity: np.ndarray) -> np.ndarray:
    """(J,) per candidate, the log of how many ways its pairs could have been chosen among the
    stored instances of their classes: Σ_c log(n_c! / (n_c − p_c)!), n_c the stored map's
    landmarks of class c (multiplicity, per stored row) and p_c its pairs of that class.

    Under a new place, the chance that some instance of its class lies within a landmark's gate
    is n_c times the chance for one given landmark, and the pairs were chosen without repeating
    an instance: the factor the search adds to a random layout's chance of matching so well (the
    look-elsewhere effect). 0 where every class of the candidate is unique (ids).
    slots: (k, J) stored landmark rows (−1: none); classes: class code per stored row.
    """
    j, i = np.nonzero((slots >= 0).T)
    rows = slots[i, j]
    order = np.lexsort((classes[rows], j))
    j, rows = j[order], rows[order]
    cls = classes[rows]
    first = np.r_[True, (j[1:] != j[:-1]) | (cls[1:] != cls[:-1])]
    rank = np.arange(j.size) - np.maximum.accumulate(np.where(first, np.arange(j.size), 0))
    count: np.ndarray = np.bincount(j, np.log(multiplicity[rows] - rank), minlength=slots.shape[1])
    return count
