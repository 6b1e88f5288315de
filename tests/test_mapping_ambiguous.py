"""The stochastic map with ambiguous observations (a class, not an id) on seeded simulated rooms:
it maps as many landmarks as the room has, associates nearly every sighting right, and stays
as consistent as with unique ids."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.method.consistency import chi2_quantile
from agent.method.stochastic_map import StochasticMap
from agent.types import Observation
from tests import mapping_sim as sim

RUNS = 16
STEPS = 300  # 1.6 turns of the circle: every wall seen, then seen again
LANDMARKS = 24  # 1.2 m apart along the walls of a 7 m room
RANGE_M = 4.5


def true_index(obs: Observation) -> int:
    return int(obs.landmark_id[1:])  # the simulator's ids are L0, L1, ...


def as_class(obs: Observation, classes: int) -> Observation:
    """The sighting as a sender that sees only the landmark's class (C0, C1, ...) reports it."""
    cls = f"C{true_index(obs) % classes}"
    return dataclasses.replace(obs, landmark_id=cls, class_id=cls)


@dataclasses.dataclass
class Outcome:
    mapped: int
    truth: int
    sightings: int
    wrong: int  # taken for another landmark, or founding a second instance of a mapped one
    unused: int  # not applied (doubtful or unpaired)
    pose_nees: list[float]
    landmark_nees: list[float]
    unique_landmark_nees: list[float]  # of the map unique ids build from the same run
    counters: dict[str, int]


def nees_of(m: StochasticMap, truth_m: dict[str, np.ndarray]) -> list[float]:
    """Each landmark's NEES in the map m's export, against its true position."""
    out = m.landmark_map()
    errors = [mean - truth_m[lid] for lid, mean in zip(out.ids, out.means_m, strict=True)]
    return [float(e @ np.linalg.solve(c, e)) for e, c in zip(errors, out.covs_m2, strict=True)]


def drive(seed: int, classes: int) -> Outcome:
    rng = np.random.default_rng(seed)
    lm = sim.room_landmarks(rng, LANDMARKS)
    m, unique = StochasticMap(sim.NOISE), StochasticMap(sim.NOISE)
    truth_of: dict[str, int] = {}
    wrong = unused = sightings = 0
    pose_nees = []
    for step in sim.run(rng, lm, steps=STEPS, max_range_m=RANGE_M):
        m.predict(step.delta)
        unique.predict(step.delta)
        unique.update(step.observations)
        taken = m.update([as_class(obs, classes) for obs in step.observations])
        for obs, landmark_id in zip(step.observations, taken, strict=True):
            sightings += 1
            if not landmark_id:
                unused += 1
            elif landmark_id not in truth_of:
                wrong += true_index(obs) in truth_of.values()
                truth_of[landmark_id] = true_index(obs)
            else:
                wrong += truth_of[landmark_id] != true_index(obs)
        e = step.true_pose - m.x[:3]
        e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
        pose_nees.append(float(e @ np.linalg.solve(m.P[:3, :3], e)))
    out = m.landmark_map()
    assert out.ids == tuple(truth_of) and set(out.classes) <= {f"C{k}" for k in range(classes)}
    landmark_nees = nees_of(m, {lid: lm[k] for lid, k in truth_of.items()})
    unique_nees = nees_of(unique, {f"L{k}": p for k, p in enumerate(lm)})
    return Outcome(len(out), len(lm), sightings, wrong, unused, pose_nees, landmark_nees, unique_nees,
                   dict(m.health().association))


@pytest.mark.parametrize("classes", [1, 2])
def test_a_room_of_repeated_classes_is_mapped_whole_right_and_consistent(classes: int) -> None:
    runs = [drive(2000 + r, classes) for r in range(RUNS)]
    assert [r.mapped for r in runs] == [r.truth for r in runs]
    sightings = sum(r.sightings for r in runs)
    assert sum(r.wrong for r in runs) <= 0.01 * sightings
    assert sum(r.unused for r in runs) <= 0.01 * sightings
    counters = {key: sum(r.counters[key] for r in runs) for key in runs[0].counters}
    assert counters["ambiguous"] == sightings and counters["new"] == sum(r.truth for r in runs)
    if classes == 1:
        assert counters["joint"] > 0  # landmarks 1.2 m apart: some frames need the joint test
    assert counters["budget_exhausted"] == 0
    # Robot-pose NEES as the unique-id suite checks it (tests/test_mapping_consistency.py) ...
    lo, hi = chi2_quantile(3 * RUNS, -1.959964) / RUNS, chi2_quantile(3 * RUNS, 1.959964) / RUNS
    mean_nees = np.mean([r.pose_nees for r in runs], axis=0)
    inside = (lo <= mean_nees) & (mean_nees <= hi)
    assert inside.mean() >= 0.85, (lo, hi, inside.mean())
    assert lo <= mean_nees[-10:].mean() <= hi
    # ... and the final map's landmarks: no more overconfident than the map unique ids build from
    # the same runs, or than a consistent filter (mean NEES 2; the landmarks of a run share its pose
    # error). The unique-id map inflates the landmarks a pose error beyond the gate may have moved
    # (mean NEES ≈ 1.8 here), which the ambiguous map never does: it takes such a sighting for a new
    # landmark or leaves it unpaired.
    landmark_nees = np.mean(np.concatenate([r.landmark_nees for r in runs]))
    unique_nees = np.mean(np.concatenate([r.unique_landmark_nees for r in runs]))
    assert 1.5 <= landmark_nees <= 1.1 * max(unique_nees, 2.0), (landmark_nees, unique_nees)


def test_right_associations_give_the_unique_id_map_bit_for_bit() -> None:
    """Where every sighting is associated right, the map is the one unique ids build, state and
    covariance exactly: same updates, same order (landmarks named <class>#<k> instead)."""
    # A run without a sighting beyond the gate (one in 10³ is) or less likely than a new landmark
    # (one in 500 of these is: association.py, 2).
    rng = np.random.default_rng(2)
    lm = sim.room_landmarks(rng, 12)
    unique, classed = StochasticMap(sim.NOISE), StochasticMap(sim.NOISE)
    for step in sim.run(rng, lm, steps=STEPS, max_range_m=RANGE_M):
        unique.predict(step.delta)
        classed.predict(step.delta)
        unique.update(step.observations)
        classed.update([as_class(obs, 2) for obs in step.observations])
    assert classed.health().association["doubtful"] == classed.health().association["unpaired"] == 0
    np.testing.assert_array_equal(classed.x, unique.x)
    np.testing.assert_array_equal(classed.P, unique.P)
    a, b = classed.landmark_map(), unique.landmark_map()
    assert a.classes == tuple(f"C{int(lid[1:]) % 2}" for lid in b.ids)
    for cls in ("C0", "C1"):  # <class>#1, #2, ... in creation order
        ids = [lid for lid, c in zip(a.ids, a.classes, strict=True) if c == cls]
        assert ids == [f"{cls}#{k}" for k in range(1, len(ids) + 1)]
    assert b.classes == b.ids  # a unique-id map is as before: each landmark's class is its id


def test_unique_id_observations_in_the_same_update_are_applied_as_before() -> None:
    """A unique-id observation beside ambiguous ones is applied first, as alone."""
    R = sim.COV_RB
    alone, mixed = StochasticMap(sim.NOISE), StochasticMap(sim.NOISE)
    alone.update([Observation("RGB", 2.0, 0.1, R, 0)])
    taken = mixed.update([Observation("Y", 3.0, -0.5, R, 0, class_id="Y"), Observation("RGB", 2.0, 0.1, R, 0)])
    assert taken == ("Y#1", "RGB")
    np.testing.assert_array_equal(mixed.x[:5], alone.x)
    assert mixed.landmark_map().classes == ("RGB", "Y")
