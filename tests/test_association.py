"""Association of ambiguous observations: χ² quantiles, JCBB against nearest neighbour, the node
budget, and the map's counters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config_files import Section
from agent.errors import ConfigError
from agent.method.association import DOUBTFUL, NEW, UNPAIRED, associate, chi2_even_quantile, individual_d2
from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.runtime.settings import mapping_params_from
from agent.types import Observation
from tests import mapping_sim as sim

R = np.diag([0.05**2, math.radians(2.0) ** 2])


def test_chi2_quantiles_of_even_dof_are_exact() -> None:
    assert chi2_even_quantile(1, 0.999) == -2.0 * math.log1p(-0.999) == MappingParams().gate_chi2
    assert chi2_even_quantile(2, 0.999) == pytest.approx(18.4668, abs=1e-4)  # tables: χ²(4) at 0.999
    assert chi2_even_quantile(5, 0.95) == pytest.approx(18.3070, abs=1e-4)  # χ²(10) at 0.95
    for k, p in ((3, 0.5), (12, 0.999)):
        t = chi2_even_quantile(k, p) / 2.0
        assert math.exp(-t) * sum(t**j / math.factorial(j) for j in range(k)) == pytest.approx(1.0 - p, rel=1e-9)
    with pytest.raises(ValueError):
        chi2_even_quantile(0, 0.5)


def heading_frame(sigma_heading_rad: float, bearings_deg: list[float], seen_deg: list[float]):
    """Landmarks of one class at 3 m and `bearings_deg`, known exactly; the robot at the origin,
    its heading uncertain by sigma_heading_rad; observations at `seen_deg`, 3 m. (z, R, h, H, P)."""
    b = np.radians(bearings_deg)
    n = len(b)
    h = np.column_stack([np.full(n, 3.0), b])
    H = np.zeros((n, 2, 3 + 2 * n))
    for c, bc in enumerate(b):
        dx, dy = 3.0 * math.cos(bc), 3.0 * math.sin(bc)
        H[c, 0, [0, 1, 3 + 2 * c, 4 + 2 * c]] = -dx / 3, -dy / 3, dx / 3, dy / 3
        H[c, 1, [0, 1, 2, 3 + 2 * c, 4 + 2 * c]] = dy / 9, -dx / 9, -1.0, -dy / 9, dx / 9
    P = np.diag([1e-4, 1e-4, sigma_heading_rad**2] + [1e-6] * (2 * n))
    z = np.column_stack([np.full(len(seen_deg), 3.0), np.radians(seen_deg)])
    return z, np.array([R] * len(seen_deg)), h, H, P


def test_jcbb_pairs_by_the_frames_geometry_where_nearest_neighbour_pairs_wrong() -> None:
    """The robot turned 20° more than its odometry says (σ 15°): landmarks at 0° and 20° are seen
    at −20° and 0°. Each observation's nearest landmark is the one at 0°; one heading error
    explains both only as (0°, 20°)."""
    z, Rs, h, H, P = heading_frame(math.radians(15.0), [0.0, 20.0, 40.0], [-20.0, 0.0])
    nu = z[:, None] - h[None]
    d2 = individual_d2(nu, np.einsum("nak,kl,nbl->nab", H, P, H), Rs)
    assert d2.argmin(axis=1).tolist() == [0, 0]  # nearest neighbour: both the landmark at 0°
    decision = associate(z, Rs, ["Y", "Y"], h, H, P, ["Y"] * 3, 0.999, 1000)
    assert decision.landmark == (0, 1) and decision.joint and not decision.budget_exhausted
    assert 0.0 < decision.joint_d2 <= chi2_even_quantile(2, 0.999)
    # Landmarks of another class are never candidates.
    assert associate(z, Rs, ["Y", "Y"], h, H, P, ["B"] * 3, 0.999, 1000).landmark == (NEW, NEW)


def test_an_unambiguous_frame_goes_by_nearest_neighbour_and_a_far_sighting_is_new() -> None:
    z, Rs, h, H, P = heading_frame(math.radians(1.0), [0.0, 20.0, 40.0], [20.5, 90.0])
    decision = associate(z, Rs, ["Y", "Y"], h, H, P, ["Y"] * 3, 0.999, 1000)
    assert decision.landmark == (1, NEW) and not decision.joint and decision.nodes == 0


def test_a_sighting_just_beyond_the_gate_is_doubtful_not_new() -> None:
    """Beyond the gate of every landmark, but within twice its threshold of one: neither applied
    nor a duplicate."""
    sigma_b = math.sqrt(R[1, 1] + 9 * 1e-6 / 9)
    off = math.degrees(sigma_b * math.sqrt(1.5 * MappingParams().gate_chi2))
    z, Rs, h, H, P = heading_frame(0.0, [0.0, 40.0], [off])
    assert associate(z, Rs, ["Y"], h, H, P, ["Y"] * 2, 0.999, 1000).landmark == (DOUBTFUL,)


def test_a_sighting_through_a_vague_pose_is_not_taken_for_a_mapped_landmark_a_new_one_explains_better() -> None:
    """A single sighting 3 m away, 3 σ off the predicted bearing of the only mapped landmark of its
    class, the robot's pose vague (heading σ 6°, position σ 15 cm): inside the gate (D² = 9), but a
    landmark not yet mapped explains it better, so it is doubtful; 1 σ off, it is still paired."""
    z, Rs, h, H, P = heading_frame(math.radians(6.0), [0.0], [0.0])
    P[0, 0] = P[1, 1] = 0.15**2
    S = H[0] @ P @ H[0].T + Rs[0]
    for k_sigma, expected in ((3.0, DOUBTFUL), (1.0, 0)):
        z[0, 1] = k_sigma * math.sqrt(S[1, 1])
        d2 = individual_d2(z[:, None] - h[None], (H[0] @ P @ H[0].T)[None], Rs)[0, 0]
        assert d2 == pytest.approx(k_sigma**2) and d2 <= MappingParams().gate_chi2
        assert associate(z, Rs, ["Y"], h, H, P, ["Y"], 0.999, 1000).landmark == (expected,)


def test_the_node_budget_caps_the_search_and_the_best_so_far_wins() -> None:
    """Eight observations, each compatible with all ten landmarks (the heading is unknown to 60°)."""
    bearings = [6.0 * k for k in range(10)]
    z, Rs, h, H, P = heading_frame(math.radians(60.0), bearings, [6.0 * k + 1.0 for k in range(8)])
    free = associate(z, Rs, ["Y"] * 8, h, H, P, ["Y"] * 10, 0.999, 10**6)
    capped = associate(z, Rs, ["Y"] * 8, h, H, P, ["Y"] * 10, 0.999, 25)
    assert not free.budget_exhausted and free.nodes > 25
    assert free.landmark == tuple(range(8))
    assert capped.budget_exhausted and capped.nodes == 25
    paired = [c for c in capped.landmark if c >= 0]
    assert len(paired) == len(set(paired)) and all(c in (*range(10), UNPAIRED) for c in capped.landmark)
    assert len(paired) <= 8 and capped.joint_d2 <= chi2_even_quantile(max(len(paired), 1), 0.999)


def test_the_map_counts_what_association_decided() -> None:
    m = StochasticMap(sim.NOISE, MappingParams(association_node_budget=1))
    seen = [Observation("Y", 2.0, b, R, 0, class_id="Y") for b in (-0.5, 0.5)]
    assert m.update(seen) == ("Y#1", "Y#2")
    assert m.update(seen) == ("Y#1", "Y#2")  # seen again from the same place: the same two
    bad = Observation("Y", math.nan, 0.0, R, 0, class_id="Y")
    assert m.update([bad]) == ("",)
    health = m.health()
    assert dict(health.association) == {"ambiguous": 4, "nearest_neighbour": 2, "joint": 0, "new": 2,
                                        "unpaired": 0, "doubtful": 0, "invalid": 1, "joint_frames": 0,
                                        "budget_exhausted": 0, "nodes": 0}
    assert health.invalid == 1 and health.as_dict()["association"]["new"] == 2
    assert m.landmark_map().classes == ("Y", "Y") and m.landmark_map().ids == ("Y#1", "Y#2")


def test_a_budget_of_one_hypothesis_is_counted_as_exhausted() -> None:
    m = StochasticMap(sim.NOISE, MappingParams(association_node_budget=1))
    m.update([Observation("Y", 2.0, b, R, 0, class_id="Y") for b in (0.0, 0.06)])  # 12 cm apart at 2 m
    m.update([Observation("Y", 2.0, 0.03, R, 1, class_id="Y"), Observation("Y", 2.0, 0.05, R, 1, class_id="Y")])
    counters = m.health().association
    assert counters["joint_frames"] == 1 and counters["budget_exhausted"] == 1 and counters["nodes"] == 1


def test_the_node_budget_is_a_mapping_setting() -> None:
    assert mapping_params_from(Section({"association_node_budget": 50}, "agent.yaml", "mapping")
                               ).association_node_budget == 50
    assert MappingParams().association_node_budget == 1000
    with pytest.raises(ConfigError):
        mapping_params_from(Section({"association_node_budget": 0}, "agent.yaml", "mapping"))


def test_admission_tells_tentative_instances_of_a_class_apart_by_position() -> None:
    from agent.method.landmark_admission import AdmissionParams, LandmarkAdmission

    admission = LandmarkAdmission(AdmissionParams(min_sightings=3))
    cov, gate = np.eye(2) * 0.01, MappingParams().gate_chi2  # σ 10 cm
    here, there = np.array([1.0, 0.0]), np.array([3.0, 0.0])
    offers = [admission.offer_instance("Y", p, cov, t, 0, gate) for t, p in enumerate([here, there, here, there])]
    assert offers == [False] * 4 and admission.tentative == 2
    assert admission.offer("Y", here, cov, 5, 0, gate) is False  # the unique id "Y" is a tentative of its own
    assert admission.tentative == 3
    assert admission.offer_instance("Y", here + 0.05, cov, 6, 0, gate)  # the third sighting of the one here
    assert admission.offer_instance("B", there, cov, 7, 0, gate) is False  # another class: a new tentative
    assert admission.offer_instance("Y", there, cov, 8, 0, gate) and admission.counters.admitted == 2
