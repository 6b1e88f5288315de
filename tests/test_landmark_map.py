import pickle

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


def _two(**landmarks) -> LandmarkMap:
    return LandmarkMap(("Y#1", "Y#2"), np.array([[0.0, 0.0], [1.0, 0.0]]), np.broadcast_to(np.eye(2), (2, 2, 2)),
                       "pair", **landmarks)


def test_defaults_make_the_classes_the_ids_and_no_facing_known():
    m = _two()
    assert m.classes == m.ids
    assert np.isnan(m.facing_rad).all() and np.isnan(m.facing_var_rad2).all()
    assert m.facing_rad.shape == m.facing_var_rad2.shape == (2,)
    assert not m.has_facing.any()
    with pytest.raises(ValueError):
        m.facing_rad[0] = 1.0


def test_classes_and_facing_are_kept_compared_and_copied():
    m = _two(classes=("Y", "Y"), facing_rad=np.array([0.5, np.nan]), facing_var_rad2=np.array([0.01, np.nan]))
    assert m.classes == ("Y", "Y") and m.has_facing.tolist() == [True, False]
    assert m == _two(classes=("Y", "Y"), facing_rad=np.array([0.5, np.nan]), facing_var_rad2=np.array([0.01, np.nan]))
    assert m != _two(classes=("Y", "Y"))
    assert m != _two(facing_rad=np.array([0.5, np.nan]), facing_var_rad2=np.array([0.01, np.nan]))
    for copy in (m.with_name("other").with_name("pair"), pickle.loads(pickle.dumps(m))):
        assert copy == m
    one_value = _two(facing_rad=np.array(1.0), facing_var_rad2=np.array(0.5))  # one value for all
    assert one_value.facing_rad.tolist() == [1.0, 1.0] and one_value.facing_var_rad2.tolist() == [0.5, 0.5]


def test_isotropic_gives_the_variance_only_where_a_facing_is_given():
    m = LandmarkMap.isotropic(["A", "B"], [[0, 0], [1, 1]], 0.1, facing_rad=[0.5, np.nan], facing_var_rad2=0.01)
    np.testing.assert_array_equal(m.facing_var_rad2, [0.01, np.nan])


@pytest.mark.parametrize(
    ("landmarks", "message"),
    [
        ({"classes": ("Y",)}, "1 classes for 2 landmarks"),
        ({"classes": ("Y", "")}, "landmark 'Y#2' has class ''"),
        ({"facing_rad": np.zeros(3), "facing_var_rad2": np.ones(3)}, r"facing_rad has shape \(3,\)"),
        ({"facing_rad": np.array([0.0, 1.0])}, "landmark 'Y#1' has a facing without a finite positive variance"),
        ({"facing_rad": np.array([np.nan, 1.0]), "facing_var_rad2": np.array([np.nan, 0.0])},
         "landmark 'Y#2' has a facing without a finite positive variance"),
        ({"facing_rad": np.array([np.nan, 1.0]), "facing_var_rad2": np.array([np.nan, np.inf])},
         "landmark 'Y#2' has a facing without"),
        ({"facing_rad": np.array([np.inf, 1.0]), "facing_var_rad2": np.array([1.0, 1.0])},
         "landmark 'Y#1' has a facing that is not finite"),
        ({"facing_var_rad2": np.array([1.0, np.nan])}, "landmark 'Y#1' has a facing that is not finite"),
    ],
)
def test_invalid_classes_and_facings_name_the_landmark(landmarks, message):
    with pytest.raises(MapError, match=message):
        _two(**landmarks)
