import numpy as np
import pytest

from agent.errors import MapError
from agent.models.landmark_map import LandmarkMap


def test_map_is_immutable_and_validated_copy():
    means = np.array([[0.0, 1.0], [2.0, 3.0]])
    m = LandmarkMap.isotropic(["RGB", "GBR"], means, 0.1, "room")
    means[0, 0] = 99.0
    assert m.means_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        m.means_m[0, 0] = 5.0
    assert m.covs_m2[1, 0, 0] == pytest.approx(0.01)
    assert m.index_of("GBR") == 1
    assert len(m) == 2


@pytest.mark.parametrize(
    ("ids", "means", "cov", "message"),
    [
        (["A", "A"], [[0, 0], [1, 1]], np.eye(2), "'A' appears twice"),
        (["A", ""], [[0, 0], [1, 1]], np.eye(2), "landmark 1 has id ''"),
        (["A", "B"], [[0, 0], [np.nan, 1]], np.eye(2), "landmark 'B': position"),
        (["A", "B"], [[0, 0], [1, 1]], [[1, 0.5], [0.4, 1]], "not symmetric"),
        (["A", "B"], [[0, 0], [1, 1]], [[1, 2], [2, 1]], "not positive definite"),
        (["A", "B"], [[0, 0], [1, 1]], [[1, 0], [0, np.inf]], "not finite"),
    ],
)
def test_invalid_maps_name_the_landmark_and_fault(ids, means, cov, message):
    covs = np.broadcast_to(np.asarray(cov, float), (2, 2, 2))
    with pytest.raises(MapError, match=message):
        LandmarkMap(ids, np.asarray(means, float), covs, "bad")


def test_shape_errors_are_typed():
    with pytest.raises(MapError, match="expected \\(2, 2\\)"):
        LandmarkMap(("A", "B"), np.zeros((3, 2)), np.broadcast_to(np.eye(2), (2, 2, 2)))


def test_empty_map_and_equality():
    empty = LandmarkMap((), np.zeros((0, 2)), np.zeros((0, 2, 2)), "empty")
    assert len(empty) == 0
    a = LandmarkMap.isotropic(["A"], [[1.0, 2.0]], 0.1, "x", {"k": 1})
    assert a == LandmarkMap.isotropic(["A"], [[1.0, 2.0]], 0.1, "x", {"k": 1})
    assert a != a.with_name("y")
    assert a.with_name("y", robot="aibo").metadata == {"k": 1, "robot": "aibo"}
