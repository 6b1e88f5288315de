"""The paper's figures, drawn with matplotlib (the optional `plots` extra) without a display.

Figures are `matplotlib.figure.Figure` objects made without pyplot (no global state, no GUI
backend); `figure.savefig(path)` writes a PNG. Sizes are given in pixels at `DPI`.
- `map_figure`: one panel per map (the paper's Fig. 3): landmarks with their error ellipses drawn
  larger than they are (by the factor `ellipse_scale_for` derives, stated in the legend) so that
  centimetres show on a room-sized axis, the error cone of each landmark's facing where the map
  knows it (its facing ± the same number of σ, as the paper's Fig. 3 draws the orientation), a
  reference map (e.g. the true layout) as crosses, and the robot's estimated and true paths.
- `series_figure`: curves over time on a log or linear axis (the paper's Fig. 4: the mean
  residual error of every stored map over time, with circles where a landmark entered the map;
  its Fig. 7 with one named tick per world).
- `reliability_figure`: a reliability diagram (accuracy against confidence per bin, with the
  diagonal of a calibrated confidence), from `agent.offline.calibration_metrics.reliability_bins`.

The agent's runtime never imports this module; the commands that draw go through
`agent.commands.figures`, which skips the figures with one line when matplotlib is missing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Wedge

from agent.models.landmark_map import LandmarkMap
from agent.offline.calibration_metrics import ReliabilityBin

DPI = 100
MAP_COLOUR = "tab:blue"
REFERENCE_COLOUR = "tab:red"
PATH_COLOUR = "tab:orange"
TRUE_PATH_COLOUR = "0.35"
MARK_COLOUR = "black"
CONE_COLOUR = "tab:green"


@dataclass(frozen=True)
class MapPanel:
    """What one panel of `map_figure` shows.

    current: the map drawn with ellipses; reference: drawn as crosses (same frame), or None;
    path_m: (n, 2) the robot's estimated positions, m; true_path_m: (k, 2) its true positions, m.
    """

    current: LandmarkMap
    title: str
    reference: LandmarkMap | None = None
    path_m: np.ndarray | None = None
    true_path_m: np.ndarray | None = None


def _figure(size: tuple[int, int]) -> Figure:
    """An empty figure of `size` (width, height) pixels at DPI, laid out to fit its labels."""
    return Figure(figsize=(size[0] / DPI, size[1] / DPI), dpi=DPI, layout="constrained")


def map_figure(panels: Sequence[MapPanel], size: tuple[int, int] | None = None, sigmas: float = 2.0,
               ellipse_scale: float | None = None, cone_radius_m: float | None = None) -> Figure:
    """The panels side by side (default 480 × 440 px each), each with equal axes in metres.

    Each landmark of `current` gets its `sigmas`-σ ellipse magnified `ellipse_scale` times about
    its mean, the same in every panel and stated in the legend (None: `ellipse_scale_for` the
    panels' maps; 1 draws the ellipses as they are); each landmark whose facing is known, its
    facing cone (facing ± `sigmas` σ) of radius cone_radius_m (None: `cone_radius_for` the maps).
    """
    maps = [p.current for p in panels]
    scale = ellipse_scale if ellipse_scale is not None else ellipse_scale_for(maps, sigmas)
    radius_m = cone_radius_m if cone_radius_m is not None else cone_radius_for(maps)
    fig = _figure(size or (480 * max(1, len(panels)), 440))
    for k, panel in enumerate(panels):
        _draw_map(fig.add_subplot(1, len(panels), k + 1), panel, sigmas, scale, radius_m)
    return fig


#: The facing cones' radius where no map has two landmarks to derive it from (cone_radius_for).
LONE_CONE_RADIUS_M = 0.5


def _nearest_gap_m(m: LandmarkMap) -> float:
    """The smallest distance between two landmarks of m (m); inf with fewer than two."""
    if len(m.ids) < 2:
        return math.inf
    gaps_m = np.linalg.norm(m.means_m[:, None, :] - m.means_m[None, :, :], axis=-1)
    return float(gaps_m[~np.eye(len(m.ids), dtype=bool)].min())


def cone_radius_for(maps: Sequence[LandmarkMap]) -> float:
    """The smallest distance between two landmarks of any of the maps (m): each cone reaches past the
    ellipses (ellipse_scale_for keeps those within half of it) but no farther than the nearest
    neighbour; LONE_CONE_RADIUS_M when no map has two landmarks."""
    nearest_m = min((_nearest_gap_m(m) for m in maps), default=math.inf)
    return nearest_m if math.isfinite(nearest_m) and nearest_m > 0 else LONE_CONE_RADIUS_M


def ellipse_scale_for(maps: Sequence[LandmarkMap], sigmas: float = 2.0) -> float:
    """The largest of 1, 2, 5, 10, 20, 50, ... at which no two `sigmas`-σ ellipses of a map can
    touch: the largest scaled semi-axis at most half the smallest distance between two landmarks
    of that map. 1 when no map has two landmarks or its ellipses already reach that far."""
    limit = math.inf
    for m in maps:
        nearest_m = _nearest_gap_m(m)
        if not math.isfinite(nearest_m):
            continue
        semi_axis_m = sigmas * math.sqrt(max(float(np.linalg.eigvalsh(m.covs_m2).max()), 0.0))
        if semi_axis_m > 0:
            limit = min(limit, nearest_m / 2 / semi_axis_m)
    if not math.isfinite(limit) or limit < 1:
        return 1.0
    decade = 10.0 ** math.floor(math.log10(limit))
    return max(step * decade for step in (1, 2, 5) if step * decade <= limit)


def _draw_map(ax: Axes, panel: MapPanel, sigmas: float, ellipse_scale: float, cone_radius_m: float) -> None:
    if panel.true_path_m is not None and len(panel.true_path_m):
        ax.plot(panel.true_path_m[:, 0], panel.true_path_m[:, 1], color=TRUE_PATH_COLOUR, lw=1.0, ls="--",
                label="true path")
    if panel.path_m is not None and len(panel.path_m):
        ax.plot(panel.path_m[:, 0], panel.path_m[:, 1], color=PATH_COLOUR, lw=1.0, label="estimated path")
    ref = panel.reference
    if ref is not None and len(ref.ids):
        ax.plot(ref.means_m[:, 0], ref.means_m[:, 1], "+", color=REFERENCE_COLOUR, ms=9, mew=1.2,
                label=ref.name or "reference")
        for lid, (x, y) in zip(ref.ids, ref.means_m, strict=True):
            ax.annotate(lid, (x, y), xytext=(5, -12), textcoords="offset points", color=REFERENCE_COLOUR,
                        fontsize=7)
    cur = panel.current
    scale_text = "" if ellipse_scale == 1 else f" ×{ellipse_scale:g}"
    for i, (lid, mean, cov) in enumerate(zip(cur.ids, cur.means_m, cur.covs_m2, strict=True)):
        w, V = np.linalg.eigh(cov)
        half_m = sigmas * ellipse_scale * np.sqrt(np.maximum(w, 0.0))  # semi-axes: minor, major
        angle_deg = math.degrees(math.atan2(V[1, 1], V[0, 1]))  # the major axis's direction
        ax.add_patch(Ellipse((mean[0], mean[1]), 2 * half_m[1], 2 * half_m[0], angle=angle_deg,
                             facecolor=MAP_COLOUR, edgecolor=MAP_COLOUR, alpha=0.35, lw=1.0,
                             label=f"{sigmas:g}σ ellipses{scale_text}" if i == 0 else None))
        ax.annotate(lid, (mean[0], mean[1]), xytext=(5, 5), textcoords="offset points", fontsize=8)
    _draw_facing_cones(ax, cur, sigmas, cone_radius_m)
    if len(cur.ids):
        ax.plot(cur.means_m[:, 0], cur.means_m[:, 1], ".", color=MAP_COLOUR, ms=5, label=cur.name or "map")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.15)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set(title=panel.title, xlabel="x [m]", ylabel="y [m]")
    ax.title.set_fontsize(10)
    ax.legend(fontsize=7, loc="best")


def _draw_facing_cones(ax: Axes, m: LandmarkMap, sigmas: float, radius_m: float) -> None:
    """A wedge from each landmark whose facing is known, spanning its facing ± sigmas σ (a full disc
    where that reaches all round)."""
    known = np.flatnonzero(m.has_facing)
    for n, i in enumerate(known.tolist()):
        half_deg = min(math.degrees(sigmas * math.sqrt(float(m.facing_var_rad2[i]))), 180.0)
        facing_deg = math.degrees(float(m.facing_rad[i]))
        ax.add_patch(Wedge((float(m.means_m[i, 0]), float(m.means_m[i, 1])), radius_m, facing_deg - half_deg,
                           facing_deg + half_deg, facecolor=CONE_COLOUR, edgecolor=CONE_COLOUR, alpha=0.3, lw=0.8,
                           label=f"{sigmas:g}σ facing cones" if n == 0 else None))


def series_figure(times_s: np.ndarray, series: Mapping[str, np.ndarray], title: str, y_label: str,
                  threshold: float | None = None, log_y: bool = True,
                  size: tuple[int, int] = (720, 420), x_label: str = "time [s]",
                  x_tick_labels: Sequence[str] | None = None,
                  marks: Sequence[tuple[float, str]] = (), marks_on: str | None = None) -> Figure:
    """One curve per entry of `series` ((n,) each; NaN, and on a log axis values <= 0: no value
    there) against `times_s` (n,); a horizontal line at `threshold`.

    x_tick_labels: (n,) one tick per x value with this label (categories such as world names).
    marks: (x, label) events, each circled on the curve `marks_on` at the first sample at or after
    x, or, where that curve has no value (or there is none), as a triangle on the x axis.
    """
    times_s = np.asarray(times_s, float)
    fig = _figure(size)
    ax = fig.add_subplot()
    for name, y in series.items():
        y = np.asarray(y, float)
        shown = np.where(np.isfinite(y) & ((y > 0) if log_y else True), y, np.nan)
        ax.plot(times_s, shown, lw=1.6, label=name, marker="o" if x_tick_labels is not None else None, ms=4)
    if threshold is not None:
        ax.axhline(threshold, color="black", lw=0.8, ls=":", label=f"threshold {threshold:g}")
    if log_y:
        ax.set_yscale("log")
    if marks:
        _draw_marks(ax, times_s, series.get(marks_on) if marks_on is not None else None, marks, log_y)
    if x_tick_labels is not None:
        labels = list(x_tick_labels)
        ax.set_xticks(times_s, labels, fontsize=min(9.0, 0.7 * 72 * fig.get_figwidth() / max(1, len(labels))))
        boxes = [t.get_window_extent() for t in ax.get_xticklabels()]
        if any(a.x1 >= b.x0 for a, b in itertools.pairwise(boxes)):  # side by side they would overlap
            ax.tick_params(axis="x", labelrotation=90)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set(title=title, xlabel=x_label, ylabel=y_label)
    ax.title.set_fontsize(10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    return fig


def entry_marks(times_s: Iterable[float], n_landmarks: Iterable[int]) -> list[tuple[float, str]]:
    """(time, count) of each sample at which the map held more landmarks than at the one before
    (from none): when a landmark entered it, as `series_figure`'s `marks`."""
    marks, before = [], 0
    for t_s, n in zip(times_s, n_landmarks, strict=True):
        if n > before:
            marks.append((float(t_s), str(n)))
        before = n
    return marks


def _draw_marks(ax: Axes, times_s: np.ndarray, curve: np.ndarray | None, marks: Sequence[tuple[float, str]],
                log_y: bool) -> None:
    on_curve: list[tuple[float, float, str]] = []
    on_axis: list[tuple[float, float, str]] = []
    for x, text in marks:
        i = int(np.searchsorted(times_s, x))
        value = float(curve[i]) if curve is not None and i < len(curve) else math.nan
        if math.isfinite(value) and (value > 0 or not log_y):
            on_curve.append((float(times_s[i]), value, text))
        else:
            on_axis.append((x, 0.0, text))
    label: str | None = "landmark entered the map"  # one legend entry for both kinds
    # On the axis: x in data, y in axes units, so at the bottom whatever the y range.
    kinds: list[tuple[list[tuple[float, float, str]], Any, dict[str, Any]]] = [
        (on_curve, ax.transData, {"marker": "o", "mfc": "none", "ms": 10, "mew": 1.2}),
        (on_axis, ax.get_xaxis_transform(), {"marker": "^", "ms": 7, "clip_on": False})]
    for points, transform, style in kinds:
        if not points:
            continue
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        ax.plot(xs, ys, ls="none", color=MARK_COLOUR, mec=MARK_COLOUR, transform=transform, label=label, **style)
        label = None
        for x, y, text in points:
            ax.annotate(text, (x, y), xycoords=transform, xytext=(5, 5), textcoords="offset points", fontsize=7)


def reliability_figure(bins: Sequence[ReliabilityBin], title: str,
                       size: tuple[int, int] = (520, 480)) -> Figure:
    """Each bin's accuracy as a bar over its confidence interval, with a dot at (the bin's mean
    confidence, its accuracy) and its count above; a calibrated confidence puts the dots on the
    diagonal."""
    fig = _figure(size)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], color="0.6", lw=1.0, label="calibrated")
    filled = [(b.lo, b.hi, b.count, b.mean_confidence, b.accuracy) for b in bins
              if b.accuracy is not None and b.mean_confidence is not None]
    if filled:
        lo, hi, count, mean_confidence, accuracy = (list(column) for column in zip(*filled, strict=True))
        bars = ax.bar(lo, accuracy, width=np.subtract(hi, lo), align="edge", color=MAP_COLOUR, alpha=0.8,
                      edgecolor="white", label="fraction right (count above)")
        ax.bar_label(bars, labels=[str(n) for n in count], fontsize=7)
        ax.plot(mean_confidence, accuracy, "o", color=REFERENCE_COLOUR, label="at the bin's mean confidence")
    ax.set(xlim=(0, 1), ylim=(0, 1.08), title=title, xlabel="confidence", ylabel="fraction right")
    ax.title.set_fontsize(10)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def tradeoff_figure(groups: Sequence[Mapping[str, Any]], title: str, size: tuple[int, int] = (760, 360)) -> Figure:
    """Two panels over the groups of an `envid eval alike` report (its `conditions`, in order): the
    median landmarks mapped at the first right answer and at the lasting one, and the mean CPU time
    of one identification (ms), labelled with the share of visits answered right."""
    fig = _figure(size)
    names = [str(g["condition"]) for g in groups]
    x = np.arange(len(groups))
    right = [f"{100 * g['accuracy']:.0f} %" if g["accuracy"] is not None else "-" for g in groups]

    def column(key: str) -> list[float]:
        return [np.nan if g[key] is None else float(g[key]) for g in groups]

    left = fig.add_subplot(1, 2, 1)
    left.bar(x - 0.2, column("median_landmarks_at_first_correct"), 0.4, color=MAP_COLOUR, label="first right answer")
    bars = left.bar(x + 0.2, column("median_landmarks_at_correct"), 0.4, color=REFERENCE_COLOUR, alpha=0.8,
                    label="lasting right answer")
    left.bar_label(bars, labels=right, fontsize=7)
    left.set(ylabel="landmarks mapped (median)")
    left.legend(fontsize=7, loc="lower right")
    right_ax = fig.add_subplot(1, 2, 2)
    bars = right_ax.bar(x, column("identify_cpu_ms"), 0.6, color=MAP_COLOUR, alpha=0.85)
    right_ax.bar_label(bars, labels=right, fontsize=7)
    right_ax.set(ylabel="CPU per identification (ms, mean)")
    for ax in (left, right_ax):
        ax.set_xticks(x, names, fontsize=7, rotation=20)
        ax.grid(True, axis="y", lw=0.4, alpha=0.5)
    fig.suptitle(f"{title} (labels: visits right)", fontsize=10)
    return fig
