"""The demo's figures from one real visit (emulator and agent over a pty, simulated time): the
emulator records the true path, the agent's trace the estimated one, and Fig. 3 puts both in the
true layout's frame; without matplotlib the demo says in one line which figures it left out."""

import argparse
import dataclasses
import json

import cv2
import numpy as np
import pytest

from agent.commands.demo import FIGURES, Visit, draw_figures, map_panel, run_visit
from agent.runtime.map_yaml import load_map_yaml
from tests.test_plots import without_matplotlib


@pytest.fixture(scope="module")
def learn_visit(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("demo")
    args = argparse.Namespace(mode="observations", duration_s=60.0, json=True)
    return run_visit(Visit("a", "learn", 1), out / "demo.db", out, args)


def test_the_emulator_records_the_true_path_at_every_tick(learn_visit):
    with open(learn_visit["true_path"]) as f:
        assert f.readline() == "stamp_s,x_m,y_m,theta_rad\n"
    path = np.loadtxt(learn_visit["true_path"], delimiter=",", skiprows=1)
    assert path[0].tolist() == [0.0, *learn_visit["world"].start_pose]
    assert np.allclose(np.diff(path[:, 0]), 0.02)  # the AIBO's 50 Hz odometry
    assert path[-1, 0] == pytest.approx(60.0) and np.ptp(path[:, 1:3], axis=0).min() > 0.3  # it walked


def test_the_estimated_path_lies_on_the_true_one_in_the_true_frame(learn_visit):
    trace = [json.loads(line) for line in open(learn_visit["trace"])]
    assert all(set(t["robot_pose"]) == {"x_m", "y_m", "theta_rad"} for t in trace)
    learned = load_map_yaml(learn_visit["map"])
    panel = map_panel(learned, learn_visit["world"].as_map(0.01), trace, learn_visit["true_path"], "a")
    assert panel.path_m.shape == (len(trace), 2) and panel.current.name == "learned map"
    true = np.loadtxt(learn_visit["true_path"], delimiter=",", skiprows=1)
    t_s = np.array([t["t_s"] for t in trace])  # robot time, as the true path's stamps
    gap_m = np.hypot(panel.path_m[:, 0] - np.interp(t_s, true[:, 0], true[:, 1]),
                     panel.path_m[:, 1] - np.interp(t_s, true[:, 0], true[:, 2]))
    two_sigma_m = 2 * np.sqrt(np.linalg.eigvalsh(learned.covs_m2).max())
    assert np.median(gap_m) < two_sigma_m  # within the map's own error: the frames agree
    assert np.abs(panel.current.means_m - learn_visit["world"].as_map(0.01).means_m).max() < two_sigma_m


def test_the_demo_draws_fig3_and_fig4_or_says_it_did_not(learn_visit, tmp_path, monkeypatch, capsys):
    # The learn visit identifies its own place once learned: its trace serves as a second visit's.
    second = {**learn_visit, "visit": dataclasses.replace(learn_visit["visit"], phase="identify")}
    draw_figures([learn_visit, second], tmp_path)
    fig3, fig4 = cv2.imread(str(tmp_path / "fig3_maps.png")), cv2.imread(str(tmp_path / "fig4_residuals_place_a.png"))
    assert fig3.shape == (440, 480, 3) and fig4.shape == (420, 720, 3)
    assert all((image < 250).any(axis=-1).sum() > 5000 for image in (fig3, fig4))
    capsys.readouterr()
    without_matplotlib(monkeypatch)
    draw_figures([learn_visit, second], tmp_path / "none")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and FIGURES in err and "pip install '.[plots]'" in err
    assert not (tmp_path / "none").exists()
