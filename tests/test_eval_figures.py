"""`envid eval`'s figures on a two-world suite (in process, one job): Fig. 7 names the worlds,
Fig. 4 marks the landmarks' entries; without matplotlib the same run skips them in one line and
exits as before."""

import json
import shutil

import pytest
from matplotlib.figure import Figure

from agent.cli import main
from agent.commands.eval import FIGURES
from agent.config_files import CONFIG_DIR
from tests.test_plots import without_matplotlib

WORLDS = ("aibo_place_a", "aibo_place_b")


@pytest.fixture
def suite(tmp_path):
    folder = tmp_path / "worlds"
    folder.mkdir()
    for name in WORLDS:
        shutil.copy(CONFIG_DIR / "worlds" / f"{name}.yaml", folder)
    return folder


def run_eval(suite, out) -> int:
    return main(["eval", str(suite), "--seeds", "1", "--duration-s", "10", "--no-calibrate", "--jobs", "1",
                 "--out", str(out), "--json"])


def test_eval_names_the_worlds_and_marks_the_entries(suite, tmp_path, monkeypatch, capsys):
    saved: dict[str, Figure] = {}
    original = Figure.savefig

    def recorded(fig, path, **kw):
        saved[path.name] = fig
        return original(fig, path, **kw)

    monkeypatch.setattr(Figure, "savefig", recorded)
    assert run_eval(suite, tmp_path / "out") == 0
    names = [w["world"] for w in json.loads(capsys.readouterr().out)["runs"]]
    assert sorted(saved) == ["fig4_aibo-place-a.png", "fig4_aibo-place-b.png", "fig7_scores.png", "reliability.png"]
    assert [t.get_text() for t in saved["fig7_scores.png"].axes[0].get_xticklabels()] == sorted(set(names))
    fig4 = saved["fig4_aibo-place-a.png"].axes[0]
    entries = [line for line in fig4.get_lines() if line.get_label() == "landmark entered the map"]
    assert entries and all((tmp_path / "out" / name).exists() for name in saved)


def test_eval_without_matplotlib_skips_the_figures_in_one_line(suite, tmp_path, monkeypatch, capsys):
    without_matplotlib(monkeypatch)
    assert run_eval(suite, tmp_path / "out") == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["runs"]  # the report as ever
    skipped = [line for line in out.err.splitlines() if "matplotlib" in line]
    assert len(skipped) == 1 and FIGURES in skipped[0] and "'.[plots]'" in skipped[0]
    assert not list((tmp_path / "out").glob("*.png"))
