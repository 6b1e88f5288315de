"""The figures: drawn from tiny known inputs into PNGs of the asked size with content, and what a
reader needs is there (scaled ellipses stated in the legend, both paths, world names on the x
axis, the landmarks' entries); without matplotlib the commands say so in one line."""

import sys

import cv2
import numpy as np
import pytest
from matplotlib.patches import Ellipse, Wedge

from agent.commands.figures import plots_available
from agent.models.landmark_map import LandmarkMap
from agent.offline.calibration_metrics import reliability_bins
from agent.offline.plots import (
    MapPanel,
    cone_radius_for,
    ellipse_scale_for,
    entry_marks,
    map_figure,
    reliability_figure,
    series_figure,
    tradeoff_figure,
)

SIGMA_M = 0.004  # a learned map's few millimetres


def saved(figure, tmp_path, name="fig.png") -> np.ndarray:
    path = tmp_path / name
    figure.savefig(path)
    image = cv2.imread(str(path))
    assert image is not None, "not a readable PNG"
    return image


def drawn(image: np.ndarray) -> int:
    """Pixels that are not the white background."""
    return int((image < 250).any(axis=-1).sum())


def ellipse_pixels(image: np.ndarray) -> int:
    """Pixels of the ellipses' blue (tab:blue, filled at alpha 0.35): blue above red."""
    b, r = image[..., 0].astype(int), image[..., 2].astype(int)
    return int(((b - r) > 30).sum())


def panel(path=True) -> MapPanel:
    current = LandmarkMap.isotropic(("A", "B", "C"), [[0.0, 0.0], [2.0, 1.0], [-1.5, 1.5]], SIGMA_M, "learned")
    reference = LandmarkMap.isotropic(("A", "B", "C"), [[0.02, 0.0], [2.0, 1.02], [-1.5, 1.5]], 0.01, "truth")
    est = np.array([[0.0, 0.0], [0.5, 0.2], [1.0, 0.5]]) if path else None
    true = np.array([[0.0, 0.05], [0.5, 0.25], [1.0, 0.55]]) if path else None
    return MapPanel(current, "place x", reference, est, true)


def test_map_figure_draws_every_panel_into_a_png_of_its_size(tmp_path):
    fig = map_figure([panel(), panel()], size=(800, 400))
    image = saved(fig, tmp_path)
    assert image.shape == (400, 800, 3)
    assert len(fig.axes) == 2 and drawn(image) > 5000
    red = (image[..., 2] > 150) & (image[..., 0] < 90)
    assert red.sum() > 50  # the reference's crosses


def test_the_ellipses_are_scaled_and_the_legend_says_by_how_much(tmp_path):
    scaled, plain = (map_figure([panel(path=False)], ellipse_scale=k) for k in (10.0, 1.0))
    ellipses = [p for p in scaled.axes[0].patches if isinstance(p, Ellipse)]
    assert len(ellipses) == 3
    assert ellipses[0].width == pytest.approx(2 * 2.0 * 10.0 * SIGMA_M)  # full axis: 2 × 2σ × 10
    assert "2σ ellipses ×10" in [t.get_text() for t in scaled.axes[0].get_legend().get_texts()]
    assert "2σ ellipses" in [t.get_text() for t in plain.axes[0].get_legend().get_texts()]
    big, small = ellipse_pixels(saved(scaled, tmp_path, "a.png")), ellipse_pixels(saved(plain, tmp_path, "b.png"))
    assert big > 2 * small and big - small > 300  # the landmarks' dots are in both


def test_a_facing_cone_is_drawn_where_the_facing_is_known():
    base = panel(path=False).current
    facing = LandmarkMap(base.ids, base.means_m, base.covs_m2, "learned", {}, (), np.array([0.5, np.nan, -2.0]),
                         np.array([0.01, np.nan, 4.0]))
    fig = map_figure([MapPanel(facing, "place x")])
    cones = [p for p in fig.axes[0].patches if isinstance(p, Wedge)]
    assert len(cones) == 2  # none for B, whose facing is unknown
    assert cones[0].r == pytest.approx(cone_radius_for([facing])) and cone_radius_for([facing]) == pytest.approx(
        np.hypot(1.5, 1.5))  # A to C, the nearest two
    assert (cones[0].theta1, cones[0].theta2) == pytest.approx((np.degrees(0.5 - 0.2), np.degrees(0.5 + 0.2)))
    assert cones[1].theta2 - cones[1].theta1 == pytest.approx(360.0)  # ±2σ = ±4 rad: all round
    assert "2σ facing cones" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not [p for p in map_figure([panel()]).axes[0].patches if isinstance(p, Wedge)]


def test_the_derived_scale_keeps_neighbouring_ellipses_apart():
    # 2σ semi-axes of 10 cm, landmarks 1 m apart: at most 50 cm each, so ×5; ×100 for 4 mm at 2.1 m.
    lm = LandmarkMap(("A", "B"), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([np.diag([0.05**2, 0.01**2])] * 2))
    assert ellipse_scale_for([lm]) == 5.0
    assert ellipse_scale_for([lm, panel().current]) == 5.0  # one scale for every panel
    assert ellipse_scale_for([panel().current]) == 100.0
    assert ellipse_scale_for([LandmarkMap.isotropic(("A", "B"), [[0, 0], [0.1, 0]], 0.1)]) == 1.0  # overlap already
    assert ellipse_scale_for([LandmarkMap.isotropic(("A",), [[0, 0]], 0.01)]) == 1.0
    legend = [t.get_text() for t in map_figure([panel()]).axes[0].get_legend().get_texts()]
    assert "2σ ellipses ×100" in legend


def test_the_estimated_and_true_paths_are_drawn():
    p = panel()
    lines = {line.get_label(): line for line in map_figure([p]).axes[0].get_lines()}
    assert np.array_equal(lines["estimated path"].get_xydata(), p.path_m)
    assert np.array_equal(lines["true path"].get_xydata(), p.true_path_m)


def test_series_figure_handles_gaps_and_empty_input(tmp_path):
    t = np.linspace(0, 10, 50)
    y = np.where(t > 3, 1 + t, np.nan)
    image = saved(series_figure(t, {"a": y, "b": np.full(50, np.nan)}, "W over time", "W", threshold=6.0), tmp_path)
    assert image.shape == (420, 720, 3) and drawn(image) > 3000
    empty = saved(series_figure(np.zeros(0), {}, "empty", "W"), tmp_path, "empty.png")
    assert empty.shape == (420, 720, 3) and drawn(empty) < drawn(image)


def test_fig7_names_every_world_on_the_x_axis(tmp_path):
    names = [f"sdr4x_{c}" for c in "abcdefghij"]
    fig = series_figure(np.arange(10.0), {"best": np.arange(1.0, 11.0), "second best": np.arange(2.0, 12.0)},
                        "scores", "W", x_label="world", x_tick_labels=names)
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == names
    assert saved(fig, tmp_path).shape == (420, 720, 3)


def test_entry_marks_are_the_samples_where_the_map_grew():
    assert entry_marks([0.0, 0.5, 1.0, 1.5, 2.0, 2.5], [0, 1, 1, 3, 3, 4]) == [(0.5, "1"), (1.5, "3"), (2.5, "4")]
    assert entry_marks([0.0, 1.0, 2.0], [2, 0, 1]) == [(0.0, "2"), (2.0, "1")]  # after a reset, again


def test_fig4_circles_the_entries_on_the_right_maps_curve(tmp_path):
    t = np.arange(0.0, 10.0, 0.5)
    right = np.where(t >= 3.0, 0.01 + 0.001 * t, np.nan)  # a residual once three landmarks are shared
    marks = entry_marks(t, np.minimum(4, 1 + (t // 2.0)).astype(int))  # entries at 0, 2, 4, 6 s
    fig = series_figure(t, {"place-a": right, "place-b": right * 5}, "residuals", "residual [m]",
                        marks=marks, marks_on="place-a")
    mark_lines = [line for line in fig.axes[0].get_lines() if line.get_linestyle() == "None"]
    xs = sorted(float(x) for line in mark_lines for x in line.get_xdata())
    assert xs == [0.0, 2.0, 4.0, 6.0]
    circles = next(line for line in mark_lines if line.get_marker() == "o")
    assert list(circles.get_xdata()) == [4.0, 6.0]
    assert list(circles.get_ydata()) == pytest.approx([0.014, 0.016])  # on the curve of place-a
    assert "landmark entered the map" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert drawn(saved(fig, tmp_path)) > 3000


def test_reliability_figure_draws_a_bar_per_filled_bin(tmp_path):
    bins = reliability_bins([0.05, 0.95, 0.97, 1.0], [False, True, True, False])
    fig = reliability_figure(bins, "test")
    heights = sorted(round(b.get_height(), 3) for b in fig.axes[0].patches)
    assert heights == [0.0, 0.667]  # the bins at 0.05 (wrong) and 0.9-1 (two of three right)
    image, empty = saved(fig, tmp_path), saved(reliability_figure(reliability_bins([], []), "test"), tmp_path, "e.png")
    assert image.shape == (480, 520, 3) and ellipse_pixels(image) > ellipse_pixels(empty) + 500


def without_matplotlib(monkeypatch) -> None:
    """As if matplotlib were not installed: every import of it (and of the plots) fails anew."""
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")] + ["matplotlib"]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "agent.offline.plots", raising=False)


def test_without_matplotlib_the_figures_are_skipped_in_one_line(monkeypatch, capsys):
    without_matplotlib(monkeypatch)
    assert plots_available("fig7_scores.png") is False
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "fig7_scores.png" in err and "'.[plots]'" in err
    monkeypatch.undo()
    assert plots_available("fig7_scores.png") is True and capsys.readouterr().err == ""


def test_tradeoff_figure_draws_landmarks_and_time_per_look():
    groups = [{"condition": name, "accuracy": acc, "median_landmarks_at_first_correct": first,
               "median_landmarks_at_correct": lasting, "identify_cpu_ms": ms}
              for name, acc, first, lasting, ms in (("unique ids", 1.0, 3.0, 3.0, 2.2),
                                                    ("all alike", 0.9, 4.0, 5.5, 15.0),
                                                    ("none right", 0.0, None, None, 3.0))]
    fig = tradeoff_figure(groups, "looks")
    left, right = fig.axes
    heights = [p.get_height() for p in left.patches]
    assert heights[:2] == [3.0, 4.0] and np.isnan(heights[2]) and heights[3:5] == [3.0, 5.5]
    assert [p.get_height() for p in right.patches] == [2.2, 15.0, 3.0]
    assert [t.get_text() for t in right.get_xticklabels()] == ["unique ids", "all alike", "none right"]
    assert [t.get_text() for t in right.texts] == ["100 %", "90 %", "0 %"]
