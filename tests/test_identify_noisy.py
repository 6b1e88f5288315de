"""Seeded noisy benchmark: true Mahalanobis matching versus the paper's closed form.

Each SDR-4X-like world is mapped from a random viewpoint by a range-bearing sensor whose
landmark covariances are elongated along the line of sight (20% range error, 0.02 rad bearing),
then put in a random frame; the stored maps are the ten true layouts.
"""

import numpy as np

from agent.config_files import CONFIG_DIR
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.models.world import load_world
from tests.map_generators import range_bearing_map, transformed

WORLDS = [load_world(CONFIG_DIR / "worlds" / f"sdr4x_{c}.yaml") for c in "abcdefghij"]
TRIALS = 40


def pick_rate(method: str) -> float:
    index = MapIndex.from_maps([(j, w.as_map(0.03)) for j, w in enumerate(WORLDS)])
    params = IdentifyParams(method=method)
    rng = np.random.default_rng(20261213)
    right = 0
    for _ in range(TRIALS):
        for j, world in enumerate(WORLDS):
            viewpoint = rng.uniform([-1.5, -1.0], [1.5, 1.0])
            local = range_bearing_map(rng, world.ids(), world.positions_m(), viewpoint, 0.2, 0.02)
            current = transformed(local, rng.uniform(-np.pi, np.pi), rng.normal(size=2))
            right += identify(current, index, params).ranking[0].env_id == j
    return right / (TRIALS * len(WORLDS))


def test_mahalanobis_picks_the_right_map_more_often_than_the_closed_form():
    closed, mahalanobis = pick_rate("closed-form"), pick_rate("mahalanobis")
    print(f"right-map rate: closed-form {closed:.3f}, mahalanobis {mahalanobis:.3f}")
    assert mahalanobis > closed
    assert mahalanobis >= 0.99
    assert 0.85 <= closed < 0.995  # the benchmark is hard enough to tell the two apart
