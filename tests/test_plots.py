"""The figures are drawn (not blank), sized as asked, and survive missing values."""

import numpy as np

from agent.models.landmark_map import LandmarkMap
from agent.offline.calibration_metrics import reliability_bins
from agent.offline.plots import map_figure, reliability_figure, series_figure


def test_map_figure_draws_every_landmark_and_the_reference():
    m = LandmarkMap(("A", "B"), np.array([[0.0, 0.0], [2.0, 1.0]]),
                    np.array([np.diag([0.04, 0.01]), np.diag([0.01, 0.01])]), "cur")
    ref = LandmarkMap.isotropic(("A", "B"), [[0.1, 0.0], [2.0, 1.2]], 0.05, "truth")
    img = map_figure(m, "map", reference=ref, path_m=np.array([[0.0, 0.0], [1.0, 0.5]]), size=(400, 300))
    assert img.shape == (300, 400, 3) and img.dtype == np.uint8
    blue = (img[..., 0] > 150) & (img[..., 2] < 60)
    red = (img[..., 2] > 150) & (img[..., 0] < 60)
    assert blue.sum() > 50 and red.sum() > 20


def test_series_figure_handles_gaps_and_empty_input():
    t = np.linspace(0, 10, 50)
    y = np.where(t > 3, 1 + t, np.nan)
    img = series_figure(t, {"a": y, "b": np.full(50, np.nan)}, "W over time", "W", threshold=6.0)
    assert img.shape == (420, 720, 3) and (img < 250).any()
    assert series_figure(np.zeros(0), {}, "empty", "W").shape == (420, 720, 3)


def test_reliability_figure_draws_a_bar_per_filled_bin():
    bins = reliability_bins([0.05, 0.95, 0.97, 1.0], [False, True, True, False])
    image = reliability_figure(bins, "test")
    empty = reliability_figure(reliability_bins([], []), "test")
    assert image.shape == (480, 520, 3) and image.dtype == np.uint8
    bar = np.array([180, 119, 31])  # the bars' colour
    drawn, legend_only = (int(np.all(im == bar, axis=-1).sum()) for im in (image, empty))
    assert drawn > legend_only + 500  # two bars (the one of accuracy 0 is a line) beyond the legend
