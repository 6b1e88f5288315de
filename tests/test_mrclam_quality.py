"""The stochastic map on real MRCLAM data (short slices of one robot per dataset).

Whole-run figures (all ten runs) are in configs/README.md, "Stochastic map"; these slices keep
the same properties checkable in a few seconds: map error after alignment to the surveyed
layout, gate rejections, the two landmarks whose published Dataset1 positions disagree with every
robot's map, and identification within two minutes of data.
"""

from __future__ import annotations

import pytest

from agent.method.identify import MapIndex, identify
from agent.models.robot_profile import load_robot_profile
from agent.offline import mrclam
from tests.calibrated import calibrated_params

NOISE = load_robot_profile("mrclam").motion_noise


def build(folder, robot: int, minutes: float):
    dataset = mrclam.read_dataset(folder)
    plan = mrclam.plan_replay(mrclam.read_robot_run(folder, robot), dataset, mrclam.SightingNoise(), minutes)
    smap = mrclam.new_map(NOISE, mrclam.SightingNoise())
    checkpoints = [(t_s, smap.landmark_map()) for t_s, _ in mrclam.replay(plan, smap)]
    return dataset, smap, checkpoints


@pytest.mark.parametrize(("name", "far"), [("Dataset1", ("18", "61")), ("Dataset6", ())])
def test_four_minute_map_matches_the_survey_and_the_gate_stays_quiet(shared_data, name, far) -> None:
    dataset, smap, _ = build(shared_data / "mrclam" / name, 3, 4.0)
    cmp = mrclam.compare_with_truth(smap.landmark_map(), dataset.truth_map())
    assert len(cmp.errors_m) == 15
    assert 0.03 < cmp.mean_error_m < 0.15
    assert sorted(cmp.far) == list(far)  # Dataset1's survey swaps barcodes 18 and 61 (about 6 m apart)
    assert all(cmp.errors_m[lid] > 5.0 for lid in far)
    assert smap.health().rejection_rate < 0.05
    assert smap.health().updates > 500


def identify_run(shared_data, name: str, other: str, robot: int):
    """Estimates every 15 s over two minutes of `robot` in dataset `name`, against both surveys
    and robot 3's four-minute map of the `other` dataset."""
    theirs, _, learned = build(shared_data / "mrclam" / other, 3, 4.0)
    ours = mrclam.read_dataset(shared_data / "mrclam" / name)
    entries = [(1, ours.truth_map(f"truth-{name}")), (2, theirs.truth_map(f"truth-{other}")),
               (3, learned[-1][1].with_name(f"{other}-r3"))]
    index = MapIndex.from_maps(entries)
    params = calibrated_params(entries, "mrclam")  # as `envid calibrate --robot mrclam` fits it
    _, _, checkpoints = build(shared_data / "mrclam" / name, robot, 2.0)
    return [(t_s, identify(current, index, params)) for t_s, current in checkpoints]


def test_dataset6_run_is_identified_within_two_minutes(shared_data) -> None:
    answers = identify_run(shared_data, "Dataset6", "Dataset1", 3)
    assert answers[-1][0] == pytest.approx(120.0, abs=0.1)
    assert [e.env_name for _, e in answers if e.state == "identified"][-1:] == ["truth-Dataset6"]
    assert all(e.env_name in (None, "truth-Dataset6") for _, e in answers)


def test_dataset1_run_is_identified_within_two_minutes_despite_its_swapped_survey(shared_data) -> None:
    """The robust evidence costs the two misplaced landmarks little, names them, and finds the survey."""
    answers = [e for _, e in identify_run(shared_data, "Dataset1", "Dataset6", 2)]
    assert answers[-1].state == "identified" and answers[-1].env_name == "truth-Dataset1"
    assert set(answers[-1].ranking[0].outliers) <= {"18", "61"} and answers[-1].ranking[0].outliers
    assert all(e.env_name in (None, "truth-Dataset1") for e in answers)
