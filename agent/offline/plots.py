"""Pictures of maps and of identification over time, drawn with OpenCV (no plotting library).

Both functions return a BGR image (H, W, 3) uint8; writing it to a file is the caller's job.
- `map_figure`: landmarks with their 2σ error ellipses (the paper's Fig. 3), optionally a
  reference map (e.g. the true layout) and the robot's path.
- `series_figure`: curves over time on a log or linear axis (the paper's Fig. 4: the mean
  residual error of every stored map over time; also its Fig. 7 as a bar-like plot of scores).
- `reliability_figure`: a reliability diagram (accuracy against confidence per bin, with the
  diagonal of a calibrated confidence), from `agent.offline.calibration_metrics.reliability_bins`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from agent.models.landmark_map import LandmarkMap
from agent.offline.calibration_metrics import ReliabilityBin

WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GREY = (200, 200, 200)
PALETTE = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227), (127, 127, 127), (34, 189, 188), (207, 190, 23)]
FONT = cv2.FONT_HERSHEY_SIMPLEX
_MARGIN = (70, 20, 50, 45)  # left, right, top, bottom, px


class _Axes:
    """Maps data coordinates into a plot area of an image."""

    def __init__(self, size: tuple[int, int], x_range: tuple[float, float], y_range: tuple[float, float],
                 log_y: bool = False, equal: bool = False):
        self.width, self.height = size
        left, right, top, bottom = _MARGIN
        self.box = (left, top, self.width - right, self.height - bottom)
        self.log_y = log_y
        (x0, x1), (y0, y1) = x_range, y_range
        if log_y:
            y0, y1 = math.log10(y0), math.log10(y1)
        if equal:
            sx = (self.box[2] - self.box[0]) / max(x1 - x0, 1e-9)
            sy = (self.box[3] - self.box[1]) / max(y1 - y0, 1e-9)
            s = min(sx, sy)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            half_w = (self.box[2] - self.box[0]) / s / 2
            half_h = (self.box[3] - self.box[1]) / s / 2
            x0, x1, y0, y1 = cx - half_w, cx + half_w, cy - half_h, cy + half_h
        self.x0, self.x1, self.y0, self.y1 = x0, x1, y0, y1

    def px(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n, 2) int pixel coordinates of data points (y up)."""
        y = np.log10(np.maximum(y, 1e-300)) if self.log_y else y
        left, top, right, bottom = self.box
        u = left + (np.asarray(x) - self.x0) / (self.x1 - self.x0) * (right - left)
        v = bottom - (np.asarray(y) - self.y0) / (self.y1 - self.y0) * (bottom - top)
        return np.stack([u, v], axis=-1).round().astype(np.int32)

    def scale_px_per_unit(self) -> float:
        return (self.box[2] - self.box[0]) / (self.x1 - self.x0)

    def frame(self, image: np.ndarray, title: str, x_label: str, y_label: str) -> None:
        left, top, right, bottom = self.box
        cv2.rectangle(image, (left, top), (right, bottom), BLACK, 1)
        for value, label in _ticks(self.x0, self.x1):
            u = int(self.px(np.array([value]), np.array([self.y0 if not self.log_y else 10**self.y0]))[0, 0])
            cv2.line(image, (u, bottom), (u, bottom + 4), BLACK, 1)
            cv2.putText(image, label, (u - 12, bottom + 18), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
        for value, label in (_log_ticks(self.y0, self.y1) if self.log_y else _ticks(self.y0, self.y1)):
            v = int(self.px(np.array([self.x0]), np.array([value]))[0, 1])
            cv2.line(image, (left - 4, v), (left, v), BLACK, 1)
            cv2.line(image, (left + 1, v), (right - 1, v), (235, 235, 235), 1)
            cv2.putText(image, label, (4, v + 4), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
        cv2.putText(image, title, (left, 20), FONT, 0.55, BLACK, 1, cv2.LINE_AA)
        cv2.putText(image, x_label, ((left + right) // 2 - 30, self.height - 8), FONT, 0.45, BLACK, 1,
                    cv2.LINE_AA)
        cv2.putText(image, y_label, (4, top - 10), FONT, 0.45, BLACK, 1, cv2.LINE_AA)


def _ticks(lo: float, hi: float, count: int = 6) -> list[tuple[float, str]]:
    span = max(hi - lo, 1e-9)
    raw = span / count
    step = 10 ** math.floor(math.log10(raw))
    step *= next(m for m in (1, 2, 5, 10) if step * m >= raw)
    first = math.ceil(lo / step) * step
    values = np.arange(first, hi + 1e-9 * span, step)
    return [(float(v), f"{v:g}") for v in values]


def _log_ticks(lo_exp: float, hi_exp: float) -> list[tuple[float, str]]:
    return [(10.0**e, f"1e{e}") for e in range(math.ceil(lo_exp), math.floor(hi_exp) + 1)]


def _legend(image: np.ndarray, entries: Sequence[tuple[str, tuple[int, int, int]]],
            at: tuple[int, int]) -> None:
    x, y = at
    for i, (label, colour) in enumerate(entries):
        cv2.line(image, (x, y + 14 * i), (x + 18, y + 14 * i), colour, 2)
        cv2.putText(image, label, (x + 24, y + 14 * i + 4), FONT, 0.4, BLACK, 1, cv2.LINE_AA)


def map_figure(current: LandmarkMap, title: str, reference: LandmarkMap | None = None,
               path_m: np.ndarray | None = None, size: tuple[int, int] = (640, 560),
               sigmas: float = 2.0) -> np.ndarray:
    """Landmarks of `current` with `sigmas`-σ ellipses; `reference` drawn as crosses; path as a line."""
    points = [current.means_m] + ([reference.means_m] if reference is not None else [])
    if path_m is not None and len(path_m):
        points.append(np.asarray(path_m))
    allp = np.concatenate(points) if points and sum(len(p) for p in points) else np.zeros((1, 2))
    pad = 0.5 + 0.1 * float(np.ptp(allp, axis=0).max() if len(allp) > 1 else 1.0)
    lo, hi = allp.min(axis=0) - pad, allp.max(axis=0) + pad
    axes = _Axes(size, (lo[0], hi[0]), (lo[1], hi[1]), equal=True)
    image = np.full((size[1], size[0], 3), 255, np.uint8)
    axes.frame(image, title, "x [m]", "y [m]")
    if path_m is not None and len(path_m) > 1:
        cv2.polylines(image, [axes.px(path_m[:, 0], path_m[:, 1])], False, GREY, 1, cv2.LINE_AA)
    if reference is not None:
        for lid, p in zip(reference.ids, axes.px(reference.means_m[:, 0], reference.means_m[:, 1]),
                          strict=True):
            cv2.drawMarker(image, tuple(int(v) for v in p), (0, 0, 200), cv2.MARKER_CROSS, 12, 2)
            cv2.putText(image, lid, (int(p[0]) + 6, int(p[1]) + 14), FONT, 0.35, (0, 0, 200), 1, cv2.LINE_AA)
    scale = axes.scale_px_per_unit()
    for lid, mean, cov in zip(current.ids, current.means_m, current.covs_m2, strict=True):
        centre = axes.px(np.array([mean[0]]), np.array([mean[1]]))[0]
        w, V = np.linalg.eigh(cov)
        angle = -math.degrees(math.atan2(V[1, 1], V[0, 1]))  # image y points down
        half = (max(1, int(sigmas * math.sqrt(w[1]) * scale)),
                max(1, int(sigmas * math.sqrt(w[0]) * scale)))
        u, v = int(centre[0]), int(centre[1])
        cv2.ellipse(image, (u, v), half, angle, 0, 360, (180, 100, 0), 1, cv2.LINE_AA)
        cv2.circle(image, (u, v), 3, (180, 100, 0), -1, cv2.LINE_AA)
        cv2.putText(image, lid, (u + 6, v - 6), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    entries = [(f"map ({sigmas:g} sigma ellipses)", (180, 100, 0))]
    if reference is not None:
        entries.append((reference.name or "reference", (0, 0, 200)))
    _legend(image, entries, (_MARGIN[0] + 10, _MARGIN[2] + 12))
    return image


def series_figure(times_s: np.ndarray, series: Mapping[str, np.ndarray], title: str, y_label: str,
                  threshold: float | None = None, log_y: bool = True,
                  size: tuple[int, int] = (720, 420), x_label: str = "time [s]") -> np.ndarray:
    """One curve per entry of `series` (NaN: no value at that x) against `times_s`."""
    times_s = np.asarray(times_s, float)
    values = np.concatenate([np.asarray(v, float) for v in series.values()]) if series else np.zeros(0)
    finite = values[np.isfinite(values) & ((values > 0) if log_y else True)]
    if threshold is not None:
        finite = np.append(finite, threshold)
    if finite.size == 0:
        finite = np.array([1.0])
    lo, hi = float(finite.min()), float(finite.max())
    y_range = (10 ** math.floor(math.log10(lo)), 10 ** math.ceil(math.log10(hi) + 1e-9)) if log_y else (
        min(0.0, lo), hi * 1.1 + 1e-9)
    x_range = (float(times_s.min()) if times_s.size else 0.0, float(times_s.max()) if times_s.size else 1.0)
    if x_range[1] <= x_range[0]:
        x_range = (x_range[0], x_range[0] + 1.0)
    axes = _Axes(size, x_range, y_range, log_y=log_y)
    image = np.full((size[1], size[0], 3), 255, np.uint8)
    axes.frame(image, title, x_label, y_label)
    if threshold is not None:
        v = axes.px(np.array(x_range), np.array([threshold, threshold]))
        cv2.line(image, tuple(int(c) for c in v[0]), tuple(int(c) for c in v[1]), (0, 0, 0), 1, cv2.LINE_4)
    entries = []
    for i, (name, y) in enumerate(series.items()):
        colour = PALETTE[i % len(PALETTE)]
        y = np.asarray(y, float)
        ok = np.isfinite(y) & ((y > 0) if log_y else True)
        pts = axes.px(times_s, np.where(ok, y, 1.0))
        # Draw each run of consecutive valid samples as one polyline.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            cv2.polylines(image, [pts[start:stop]], False, colour, 2, cv2.LINE_AA)
        entries.append((name, colour))
    _legend(image, entries, (axes.box[2] - 170, axes.box[1] + 12))
    return image


def reliability_figure(bins: Sequence[ReliabilityBin], title: str,
                       size: tuple[int, int] = (520, 480)) -> np.ndarray:
    """Each bin's accuracy as a bar over its confidence interval, with a dot at (the bin's mean
    confidence, its accuracy) and its count above; a calibrated confidence puts the dots on the
    diagonal."""
    axes = _Axes(size, (0.0, 1.0), (0.0, 1.05))
    image = np.full((size[1], size[0], 3), 255, np.uint8)
    axes.frame(image, title, "confidence", "fraction right")
    diagonal = axes.px(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    cv2.line(image, tuple(int(c) for c in diagonal[0]), tuple(int(c) for c in diagonal[1]), GREY, 1,
             cv2.LINE_AA)
    bar, dot = PALETTE[0], PALETTE[3]
    for b in bins:
        if b.accuracy is None or b.mean_confidence is None:
            continue
        corners = axes.px(np.array([b.lo, b.hi]), np.array([0.0, b.accuracy]))
        (u0, v0), (u1, v1) = corners.tolist()
        cv2.rectangle(image, (u0 + 1, v1), (u1 - 1, v0), bar, -1)
        centre = axes.px(np.array([b.mean_confidence]), np.array([b.accuracy]))[0]
        cv2.circle(image, (int(centre[0]), int(centre[1])), 4, dot, -1, cv2.LINE_AA)
        cv2.putText(image, str(b.count), (u0 + 2, v1 - 4), FONT, 0.35, BLACK, 1, cv2.LINE_AA)
    _legend(image, [("fraction right (count above)", bar), ("at the bin's mean confidence", dot),
                    ("calibrated", GREY)], (axes.box[0] + 10, axes.box[1] + 12))
    return image
