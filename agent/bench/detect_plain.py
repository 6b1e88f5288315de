"""Benchmark `detect_plain_ms`: the plain pipeline the detector is measured against.

HSV conversion, then per colour one inRange (two for a hue range through 0) and one
connected-components pass; the same region filters, grouping and geometry as
`agent.method.vision` follow, so both pipelines give the same observations and only the pixel
work differs. Same frames and timing as `detect_ms`.
"""

from __future__ import annotations

import cv2
import numpy as np

from agent.bench.detect import timings
from agent.method.vision import LandmarkDetector, Regions

_HUE_SCALE = 256.0 / 360.0  # OpenCV's full-range hue: 0..255 for 0..360°


class PlainDetector(LandmarkDetector):
    """LandmarkDetector whose classification and region extraction are the plain per-colour passes."""

    def segment(self, image: np.ndarray) -> tuple[Regions, np.ndarray]:
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV_FULL)
        rows: list[tuple[int, int, int, int, int, int]] = []
        foreground = np.zeros(image.shape[:2], np.uint8)
        for cls, colour in enumerate(self.palette.classes, start=1):
            lo, hi = (round(h * _HUE_SCALE) for h in colour.hue_deg)
            sv_lo, top = (colour.sat_min, colour.val_min), (255, 255)
            if lo <= hi:
                mask = cv2.inRange(hsv, (lo, *sv_lo), (hi, *top))
            else:
                mask = cv2.bitwise_or(cv2.inRange(hsv, (lo, *sv_lo), (255, *top)),
                                      cv2.inRange(hsv, (0, *sv_lo), (hi, *top)))
            cv2.bitwise_or(foreground, mask, dst=foreground)
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            rows.extend((cls, x, y, w, h, area) for x, y, w, h, area in stats[1:n].tolist()
                        if area >= self.params.min_area_px and w > 1 and h > 1)
        return self.filter_regions(rows), foreground


def run() -> dict[str, object]:
    return timings(PlainDetector)
