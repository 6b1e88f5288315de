"""The evaluation: suites, scoring, and a small run of every suite through `envid eval`."""

import json
import math
import re
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from agent.bench.identify_classes import alike_room
from agent.errors import ConfigError
from agent.models.landmark_map import LandmarkMap
from agent.offline.evaluation import (
    Looks,
    RunScore,
    by_condition,
    calibration,
    collinear_worlds,
    gated_share,
    identify_time,
    map_errors,
    random_worlds,
    suite_worlds,
    summary,
)
from tests.conftest import REPO
from tests.schemas import check

# Calibration for a 10 % false-accept rate: with two rooms, 30 simulated visits where 1 % takes 300.
QUICK_CALIBRATION = ["--target-fa", "0.1"]


def test_every_two_random_worlds_differ_by_more_than_a_map_can_blur():
    """A near-duplicate is another room: a moved landmark moves 0.6–1 m along its wall even next
    to a corner, and a copy of a copy never gives back a layout that exists already (no visit
    could tell two rooms of one layout apart)."""
    worlds = random_worlds(200, seed=0)
    layouts = [{lm.landmark_id: np.array([lm.x_m, lm.y_m]) for lm in w.landmarks} for w in worlds]
    for i, a in enumerate(layouts):
        for b in layouts[:i]:
            if a.keys() == b.keys():
                assert max(np.hypot(*(a[k] - b[k])) for k in a) >= 0.6


def test_random_worlds_are_deterministic_valid_and_include_near_duplicates():
    worlds = random_worlds(40, seed=3)
    again = random_worlds(40, seed=3)
    assert [w.landmarks for w in worlds] == [w.landmarks for w in again]
    pool = {lm.landmark_id for w in worlds for lm in w.landmarks}
    assert len(pool) <= 30
    for w in worlds:
        assert 6 <= len(w.landmarks) <= 12 and len(set(w.ids())) == len(w.ids())
        x0, y0, x1, y1 = w.bounds_m
        assert all(x0 - 1e-9 <= lm.x_m <= x1 + 1e-9 and y0 - 1e-9 <= lm.y_m <= y1 + 1e-9 for lm in w.landmarks)
        on_wall = [min(abs(lm.x_m - x0), abs(lm.x_m - x1), abs(lm.y_m - y0), abs(lm.y_m - y1)) < 1e-9
                   for lm in w.landmarks]
        assert all(on_wall)
    kinds = [w.description for w in worlds]
    assert any("exchanged" in k for k in kinds) and any("moved" in k for k in kinds)
    swapped = next(w for w in worlds if "exchanged" in w.description)
    base = next(w for w in worlds if w.name == swapped.description.split()[0])
    assert sorted(swapped.ids()) == sorted(base.ids()) and swapped.ids() != base.ids()
    assert np.allclose(sorted(map(tuple, swapped.positions_m())), sorted(map(tuple, base.positions_m())))


def _look(world) -> tuple:
    return tuple(sorted((lm.class_code, round(lm.x_m * 100), round(lm.y_m * 100)) for lm in world.landmarks))


@pytest.mark.parametrize("k", [1, 2, 3, 6])
def test_random_rooms_with_k_classes_draw_each_landmarks_code_from_k_uniformly(k):
    worlds = suite_worlds("random", 60, seed=5, looks=Looks(classes=k))
    assert [w.landmarks for w in worlds] == [w.landmarks for w in suite_worlds("random", 60, 5, Looks(classes=k))]
    codes = Counter(lm.class_code for w in worlds for lm in w.landmarks)
    assert len(codes) == k and all(len(c) == 3 and len(set(c)) == 3 for c in codes)
    total = sum(codes.values())
    # Uniform: each code's count within 4 standard deviations of the binomial's mean.
    assert all(abs(n - total / k) <= 4 * np.sqrt(total * (1 / k) * (1 - 1 / k)) + 1e-9 for n in codes.values())
    for w in worlds:
        assert 6 <= len(w.landmarks) <= 12 and len(set(w.ids())) == len(w.ids())
        assert all(lm.ambiguous and lm.landmark_id.split("#")[0] == lm.class_code for lm in w.landmarks)
        assert w.as_map(0.05).classes == w.classes()
    assert len({_look(w) for w in worlds}) == len(worlds)  # no two rooms look alike
    unique = random_worlds(60, seed=5)
    assert np.array_equal(worlds[0].positions_m(), unique[0].positions_m())  # laid out as without classes


def test_rooms_with_duplicates_repeat_some_of_their_own_codes():
    worlds = suite_worlds("random", 40, seed=2, looks=Looks(duplicates=True))
    for w in worlds:
        shown = Counter(w.classes())
        assert len(shown) <= len(w.landmarks) - 1 and max(shown.values()) >= 2
        assert all(lm.ambiguous for lm in w.landmarks)
    assert len({_look(w) for w in worlds}) == len(worlds)
    shared = sum(n for w in worlds for n in Counter(w.classes()).values() if n > 1)
    assert 0.2 < shared / sum(len(w.landmarks) for w in worlds) < 0.9  # some codes repeat, not all


def test_paper_suites_with_colour_classes_show_the_set_of_their_colours():
    plain, coloured = suite_worlds("paper-sdr4x"), suite_worlds("paper-sdr4x", looks=Looks(colour_classes=True))
    for p, c in zip(plain, coloured, strict=True):
        assert [lm.class_code for lm in c.landmarks] == ["".join(sorted(lm.landmark_id)) for lm in p.landmarks]
        assert np.array_equal(p.positions_m(), c.positions_m()) and all(lm.ambiguous for lm in c.landmarks)
    assert coloured[0].ids()[0] == "BGR#1"  # RGB: blue, green, red
    aibo = suite_worlds("paper-aibo", looks=Looks(colour_classes=True))
    assert all(len(set(w.classes())) == 4 for w in aibo)


@pytest.mark.parametrize("suite, looks, match", [
    ("paper-aibo", Looks(classes=3), "for the random suite"),
    ("random", Looks(classes=4), "expected one of 1, 2, 3, 6"),
    ("random", Looks(classes=2, duplicates=True), "give one"),
    ("random", Looks(colour_classes=True), "for the paper suites"),
])
def test_looks_a_suite_does_not_have_are_refused(suite, looks, match):
    with pytest.raises(ConfigError, match=match):
        suite_worlds(suite, 4, looks=looks)


def test_suites_and_bad_suites(tmp_path):
    assert [w.name for w in suite_worlds("paper-aibo")] == ["aibo-place-a", "aibo-place-b", "aibo-place-c"]
    assert len(suite_worlds("paper-sdr4x")) == 10
    with pytest.raises(ConfigError, match="expected paper-aibo"):
        suite_worlds("nonsense")
    with pytest.raises(ConfigError, match="no world files"):
        suite_worlds(str(tmp_path))


def test_summary_rates_and_confusion():
    def run(world, holdout, state, answer, correct):
        return RunScore(world, 0, holdout, state, answer, 0.9, correct, 3, 2.0, 1.0, 10.0)

    runs = [run("a", False, "identified", "a", True), run("a", False, "unknown", "unknown", False),
            run("b", False, "identified", "a", False), run("a", True, "identified", "b", False),
            run("b", True, "unknown", "unknown", True)]
    s = summary(runs)
    assert s["accuracy"] == 0.4 and s["accuracy_known"] == pytest.approx(1 / 3, abs=1e-4)
    assert s["false_accept"] == 0.5 and s["false_reject"] == pytest.approx(1 / 3, abs=1e-4)
    assert s["confusion"] == {"a": {"a": 1, "unknown": 1}, "b": {"a": 1}}
    assert s["min_gap"] == 10.0
    points = {p["max_score"]: p for p in s["operating_points"]}
    assert points[0.5]["false_accept"] == 0.0 and points[0.5]["false_reject"] == 1.0
    assert points[2.0]["false_accept"] == 1.0 and points[2.0]["false_reject"] == pytest.approx(2 / 3, abs=1e-4)


def scored(world, holdout, state, answer, correct, confidence, gated=None, applied=None, condition=None,
           inflated=None):
    return RunScore(world, 0, holdout, state, answer, confidence, correct, None, None, 1.0, 10.0,
                    gated, applied, condition, inflated)


def test_calibration_scores_the_answer_given_in_each_state():
    runs = [scored("a", False, "identified", "a", True, 0.9),     # named the right place
            scored("a", False, "identified", "b", False, 0.995),  # named the wrong one, sure of it
            scored("a", True, "identified", "b", False, 0.6),     # held out: naming any is wrong
            scored("a", True, "unknown", "unknown", True, 0.8),   # held out: "new place" is right
            scored("b", False, "unknown", "unknown", False, 0.7),  # stored: "new place" is wrong
            scored("b", False, "undefined", "undefined", False, 0.0)]  # no answer: left out
    c = calibration(runs)
    conf = np.array([0.9, 0.995, 0.6, 0.8, 0.7])
    right = np.array([1, 0, 0, 1, 0])
    assert c["calibrated_runs"] == 5 and c["calibration_excluded"] == 1
    assert c["brier"] == pytest.approx(np.mean((conf - right) ** 2), abs=1e-4)
    assert c["confident_wrong"] == 1
    # 0.6, 0.7 and 0.8 are alone in their bins; 0.9 and 0.995 share the last, half right
    gaps = np.abs(conf[2:] - right[2:]).sum() + 2 * abs((0.9 + 0.995) / 2 - 0.5)
    assert c["ece"] == pytest.approx(gaps / 5, abs=1e-4)
    assert [b["count"] for b in c["reliability"]] == [0, 0, 0, 0, 0, 0, 1, 1, 1, 2]


def test_identify_time_is_the_mean_over_every_identification():
    def run(count, mean, longest):
        return RunScore("w", 0, False, "identified", "w", 0.9, True, 3, 2.0, 1.0, 10.0, identifications=count,
                        identify_cpu_ms=mean, identify_cpu_ms_max=longest)

    assert identify_time([run(1, 4.0, 4.0), run(3, 2.0, 3.0), run(None, None, None)]) == {
        "identify_cpu_ms": 2.5, "identify_cpu_ms_max": 4.0}
    assert identify_time([run(None, None, None)]) == {"identify_cpu_ms": None, "identify_cpu_ms_max": None}


def test_gated_share_pools_the_counted_runs():
    runs = [scored("a", False, "identified", "a", True, 1.0, gated=1, applied=9, inflated=2),
            scored("a", False, "identified", "a", True, 1.0, gated=0, applied=30, inflated=0),
            scored("a", False, "identified", "a", True, 1.0)]  # not counted
    assert gated_share(runs) == {"gated_share": 0.025, "gated_share_max": 0.1, "inflated_share": 0.05}
    assert gated_share(runs[2:]) == {"gated_share": None, "gated_share_max": None, "inflated_share": None}


def test_summary_by_condition_keeps_their_order():
    runs = [scored("a", False, "identified", "a", True, 1.0, 0, 10, "worst"),
            scored("a", False, "unknown", "unknown", False, 1.0, 5, 5, "nominal"),
            scored("b", False, "identified", "b", True, 0.5, 0, 10, "worst")]
    parts = by_condition(runs)
    assert [(p["condition"], p["runs"], p["accuracy"]) for p in parts] == [("worst", 2, 1.0), ("nominal", 1, 0.0)]
    assert parts[1]["confident_wrong"] == 1 and parts[1]["gated_share"] == 0.5
    assert parts[0]["brier"] == pytest.approx(0.125)


@pytest.mark.parametrize("args", [
    ["paper-sdr4x", "--seeds", "1"],
    ["paper-aibo", "--seeds", "1", "--db-from", "learned", "--holdout"],
    ["random", "--worlds", "4", "--seeds", "1", "--method", "closed-form"],
])
def test_eval_end_to_end(tmp_path, args):
    out = subprocess.run([sys.executable, "-m", "agent", "eval", *args, "--json", "--out", str(tmp_path),
                          "--duration-s", "20", *QUICK_CALIBRATION], cwd=REPO, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    assert {"suite", "method", "runs", "accuracy", "false_accept", "false_reject"} <= set(report)
    for r in report["runs"]:
        assert {"world", "seed", "state", "env", "confidence", "correct", "landmarks_at_correct",
                "time_to_correct_s"} <= set(r)
    assert report["accuracy"] >= 0.75
    assert {"ece", "brier", "confident_wrong", "calibrated_runs", "reliability", "gated_share"} <= set(report)
    assert 0.0 <= report["ece"] <= 1.0 and 0.0 <= report["brier"] <= 1.0 and 0.0 <= report["gated_share"] < 1.0
    assert all(r["gated"] is not None and r["applied"] and r["inflated"] is not None for r in report["runs"])
    assert (tmp_path / "fig7_scores.png").exists() and list(tmp_path.glob("fig4_*.png"))
    assert (tmp_path / "reliability.png").exists()
    total = len(report["runs"])
    # plain progress lines when stderr is no terminal, the last with the rate
    assert re.search(rf"^eval: {total}/{total}, [0-9.]+/s, in \d+ s$", out.stderr, re.MULTILINE)
    assert report["calibrated_operating_points"][0]["target_fa"] == 0.1 and report["operating_points"]
    assert report["identify_cpu_ms"] > 0 and report["identify_cpu_ms_max"] >= report["identify_cpu_ms"]
    assert len(report["runs_cpu"]) == total
    for r, cpu in zip(report["runs"], report["runs_cpu"], strict=True):
        assert r["identifications"] > 0 and 0 < cpu["identify_cpu_ms"] <= cpu["identify_cpu_ms_max"]
        assert r["holdout"] or r["landmarks_at_correct"] is None or \
            r["landmarks_at_first_correct"] <= r["landmarks_at_correct"]


@pytest.mark.parametrize("args", [
    ["random", "--worlds", "2", "--classes", "1", "--holdout", *QUICK_CALIBRATION],
    ["paper-aibo", "--colour-classes", "--no-calibrate"],
])
def test_eval_of_landmarks_that_look_alike_reports_its_setting_and_timing(tmp_path, args):
    """Rooms whose landmarks the robot sees by class only are still identified, and not when held out."""
    out = subprocess.run([sys.executable, "-m", "agent", "eval", *args, "--seeds", "1", "--json", "--out",
                          str(tmp_path), "--duration-s", "15", "--jobs", "2"], cwd=REPO, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    assert (report["classes"], report["colour_classes"]) == ((1, False) if "--classes" in args else (None, True))
    assert "median_landmarks_at_first_correct" in report and report["identify_cpu_ms"] is not None
    assert all(r["identifications"] > 0 for r in report["runs"])
    assert report["accuracy"] == 1.0 and report["false_accept"] in (0.0, None)


def test_eval_alike_sweeps_the_looks_from_unique_ids_to_all_alike(tmp_path):
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "alike", "--worlds", "1", "--seeds", "1", "--json",
                          "--out", str(tmp_path), "--duration-s", "20", "--jobs", "2", "--no-calibrate"], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    groups = report["conditions"]
    assert [g["condition"] for g in groups] == ["unique ids", "6 classes", "3 classes", "2 classes", "all alike"]
    assert all(g["runs"] == 1 and g["accuracy"] == 1.0 and g["identify_cpu_ms"] > 0 for g in groups)
    assert (tmp_path / "alike_tradeoff.png").exists()


def test_eval_refuses_looks_for_a_suite_without_them():
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "robust", "--classes", "3"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "random and paper suites" in out.stderr


def test_eval_robust_sweeps_the_conditions_of_its_file(tmp_path):
    conditions = tmp_path / "robust.yaml"
    conditions.write_text("suites: [paper-aibo]\nseeds: 1\nconditions:\n  nominal:\n"
                          "  lying: {noise_scale: 3.0, heading_drift_deg_s_per_sqrt_min: 1.0, slips_per_min: 6}\n")
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "robust", "--conditions", str(conditions),
                          "--json", "--out", str(tmp_path), "--duration-s", "20", "--jobs", "2", *QUICK_CALIBRATION],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    assert report["seeds"] == 1 and len(report["runs"]) == 6
    assert [c["condition"] for c in report["conditions"]] == ["nominal", "lying"]
    lying = report["conditions"][1]
    assert lying["runs"] == 3 and lying["odometry_faults"]["noise_scale"] == 3.0
    assert {"accuracy", "gated_share", "gated_share_max", "ece", "brier", "confident_wrong"} <= set(lying)
    assert {r["condition"] for r in report["runs"]} == {"nominal", "lying"}
    assert (tmp_path / "reliability.png").exists() and (tmp_path / "reliability_lying.png").exists()


def test_eval_robust_names_a_bad_conditions_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("suites: [paper-aibo]\nconditions:\n  x: {noise_scle: 2}\n")
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "robust", "--conditions", str(bad)],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "conditions.x.noise_scle" in out.stderr


@pytest.mark.slow
def test_eval_on_the_real_mrclam_runs(shared_data, tmp_path):
    """All ten real runs identified with the defaults (each dataset's database calibrated as a user
    would), confidences that mean what they say, and a filter that stays consistent. Runs in CI
    (.ci/run) besides the slow suite."""
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "mrclam", "--data", str(shared_data / "mrclam"),
                          "--json", "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    assert len(report["runs"]) == 10 and report["accuracy"] == 1.0
    assert report["ece"] <= 0.05 and report["confident_wrong"] == 0
    assert report["gated_share_max"] < 0.05


def test_the_overlap_suite_holds_subsets_and_partial_copies():
    worlds = suite_worlds("overlap", 9, seed=3)
    assert [w.name.rsplit("-", 1)[1] for w in worlds] == ["large", "small", "partial"] * 3
    for large, small, partial in zip(worlds[::3], worlds[1::3], worlds[2::3], strict=True):
        placed = {(lm.landmark_id, lm.x_m, lm.y_m) for lm in large.landmarks}
        assert 3 <= len(small.landmarks) < len(large.landmarks)
        assert {(lm.landmark_id, lm.x_m, lm.y_m) for lm in small.landmarks} <= placed  # a subset of L
        kept = sum((lm.landmark_id, lm.x_m, lm.y_m) in placed for lm in partial.landmarks)
        assert kept == len(large.landmarks) // 2 and len(partial.landmarks) == len(large.landmarks)
        assert small.bounds_m[2] < large.bounds_m[2] and partial.bounds_m == large.bounds_m


def test_collinear_rooms_come_with_twins_of_reversed_spacings_and_unreversed_facings():
    """Each room's posts stand almost on a line; its twin shows the same ids in mirrored order at
    the same spacings read from the other end (the room turned by a half turn), facing out of the
    wall as the room's do, where the half turn would have reversed them."""
    worlds = collinear_worlds(6, seed=4)
    assert [w.landmarks for w in worlds] == [w.landmarks for w in collinear_worlds(6, seed=4)]
    assert [w.name for w in worlds[:2]] == ["collinear-000", "collinear-000-twin"]
    for room, twin in zip(worlds[::2], worlds[1::2], strict=True):
        assert twin.name == f"{room.name}-twin" and twin.bounds_m == room.bounds_m
        p, q = room.positions_m(), twin.positions_m()
        assert np.ptp(p[:, 1]) <= 0.1 and np.ptp(p[:, 0]) > 2.0  # a row: long and thin
        x0, y0, x1, _ = room.bounds_m
        assert (p[:, 0] > x0).all() and (p[:, 0] < x1).all() and (p[:, 1] >= y0).all() and (q[:, 1] >= y0).all()
        assert twin.ids() == room.ids()[::-1]
        gaps = np.diff(p[:, 0])
        assert np.allclose(np.diff(q[:, 0]), gaps[::-1]) and not np.allclose(gaps, gaps[::-1], atol=0.05)
        # The twin's landmark of each id is the room's turned by π about a point (the row's middle).
        own = {lid: k for k, lid in enumerate(room.ids())}
        turned = -np.array([p[own[lid]] for lid in twin.ids()])
        assert np.allclose(q - turned, (q - turned)[0])
        assert np.allclose(room.facings_rad(), np.pi / 2) and np.allclose(twin.facings_rad(), np.pi / 2)
    assert len(suite_worlds("collinear", 5)) == 5


@pytest.mark.parametrize("facings", [True, False])
def test_eval_collinear_tells_a_held_out_room_from_its_twin_by_the_facings(tmp_path, facings):
    """With facings (the suite's default) no held-out room is taken for its reversed twin, and the
    stored rooms are named; without them the half turn fits, and held-out rooms are taken for it."""
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "collinear", "--worlds", "2", "--seeds", "1",
                          "--holdout", "--json", "--out", str(tmp_path), "--duration-s", "30", "--jobs", "2",
                          *QUICK_CALIBRATION, *([] if facings else ["--no-facings"])],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = check("eval", json.loads(out.stdout))
    assert report["facings"] is facings and report["suite"] == "collinear"
    held_out = [r for r in report["runs"] if r["holdout"]]
    taken_for_twin = [r for r in held_out if r["env"] is not None]
    if facings:
        assert not taken_for_twin and report["accuracy"] == 1.0 and report["false_accept"] == 0.0
    else:
        assert taken_for_twin and all(r["env"].removesuffix("-twin") == r["world"].removesuffix("-twin")
                                      for r in taken_for_twin)


def test_report_without_a_right_answer_says_so_rather_than_none(capsys) -> None:
    from agent.commands.eval import print_report, run_json
    from agent.offline.evaluation import RunScore, summary

    runs = [RunScore("w", seed, False, "unknown", "unknown", 0.9, False, None, None, 3.0, None) for seed in range(2)]
    report = {"suite": "s", "method": "closed-form", "db_from": "truth", "worlds": 1, "seeds": 2, "wall_s": 1.0,
              "runs": [run_json(r) for r in runs], **summary(runs)}
    print_report(report)
    out = capsys.readouterr().out
    assert "no visit reached a lasting right answer" in out and "None s" not in out and "None landmarks" not in out


def test_map_errors_count_the_landmarks_the_true_layout_does_not_explain():
    rng = np.random.default_rng(3)
    truth = alike_room(rng, 8, 2, "room", 0.05)
    c, s = math.cos(0.6), math.sin(0.6)
    moved = truth.means_m @ np.array([[c, s], [-s, c]]) + [1.0, -2.0]

    def built(means: np.ndarray, classes: tuple[str, ...]) -> LandmarkMap:
        ids = tuple(f"{k}#{i}" for i, k in enumerate(classes))
        return LandmarkMap(ids, means, np.broadcast_to(np.eye(2) * 0.05**2, (len(ids), 2, 2)), classes=classes)

    assert map_errors(built(moved, truth.classes), truth) == 0
    # One landmark mapped twice (0.6 m apart) and one placed where none of its class stands.
    twice = np.vstack([moved, moved[:1] + np.array([0.6, 0.0]), [[9.0, 9.0]]])
    assert map_errors(built(twice, (*truth.classes, truth.classes[0], truth.classes[1])), truth) == 2
    assert map_errors(built(moved[:2], truth.classes[:2]), truth) == 2  # too few to match: unexplained


def test_eval_mrclam_maps_with_the_configs_mapping_section(shared_data):
    """`envid eval mrclam --config` reaches the stochastic maps of the runs, not only identification."""
    from agent.commands.eval import _mrclam_learn_job
    from agent.method.stochastic_map import MappingParams

    job = (str(shared_data / "mrclam" / "Dataset6"), 1)
    default, frozen = (_mrclam_learn_job(job, params) for params in (MappingParams(), MappingParams(adapt_noise=False)))
    assert default.ids == frozen.ids
    assert not np.allclose(default.covs_m2, frozen.covs_m2)  # the noise scales moved in one, not in the other
