"""Angles: the one wrapping rule of the project, for scalars and arrays alike."""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import NDArray


@overload
def wrap_angle(angle_rad: float) -> float: ...


@overload
def wrap_angle(angle_rad: NDArray[np.float64]) -> NDArray[np.float64]: ...


def wrap_angle(angle_rad: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
    """Angle (rad) folded into [−π, π); an array is folded element by element."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
