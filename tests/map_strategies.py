"""Hypothesis strategies for landmark maps with arbitrary (but valid) ids, classes, facings,
numbers and metadata.

Numbers stay within the default input limits (agent.models.bounds), which every file and
database path enforces: positions up to the largest extent, variances from 1e-6 to 1e6 m² with
correlations |r| <= 0.99 (eigenvalues between 2e-8 and 2e6 m²).
"""

from __future__ import annotations

import math

from hypothesis import strategies as st

from agent.models.bounds import DEFAULT_LIMITS
from agent.models.landmark_map import LandmarkMap

extent_m = DEFAULT_LIMITS.max_extent_m

finite = st.floats(allow_nan=False, allow_infinity=False)
plain_scalars = st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | finite | st.text(max_size=8)
plain_values = st.recursive(
    plain_scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


@st.composite
def covariances(draw) -> list[list[float]]:
    """A symmetric positive-definite 2x2 matrix: variances and a correlation |r| < 1."""
    sxx = draw(st.floats(1e-6, 1e6))
    syy = draw(st.floats(1e-6, 1e6))
    r = draw(st.floats(-0.99, 0.99))
    sxy = r * math.sqrt(sxx * syy)
    return [[sxx, sxy], [sxy, syy]]


@st.composite
def facings(draw) -> tuple[float, float]:
    """A landmark's (facing_rad, facing_var_rad2): none known (NaN, NaN), or any finite direction
    with a positive variance."""
    if draw(st.booleans()):
        return math.nan, math.nan
    return draw(finite), draw(st.floats(min_value=0.0, exclude_min=True, allow_infinity=False))


@st.composite
def landmark_maps(draw, max_landmarks: int = 8, reserved_keys: tuple[str, ...] = ()) -> LandmarkMap:
    """A valid map; metadata avoids `reserved_keys` (keys a store owns)."""
    ids = draw(st.lists(st.text(min_size=1, max_size=6), max_size=max_landmarks, unique=True))
    n = len(ids)
    means = draw(st.lists(st.lists(st.floats(-extent_m, extent_m), min_size=2, max_size=2), min_size=n, max_size=n))
    covs = draw(st.lists(covariances(), min_size=n, max_size=n))
    keys = st.text(max_size=8).filter(lambda k: k not in reserved_keys)
    metadata = draw(st.dictionaries(keys, plain_values, max_size=4))
    name = draw(st.text(max_size=10))
    # Each landmark's class: its id, or one of few shared ones (a repeated class).
    classes = [draw(st.sampled_from([lid, "Y", "RG"])) for lid in ids]
    facing = draw(st.lists(facings(), min_size=n, max_size=n))
    return LandmarkMap(tuple(ids), means if n else [], covs if n else [], name, metadata, tuple(classes),
                       [f for f, _ in facing], [v for _, v in facing])
