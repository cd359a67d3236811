"""llha_cli.rotation_cycles: the relative rotations of an image triplet compose to the identity."""

import cv2
import numpy as np
import pytest

from llha_cli.rotation_cycles import cycle_error_deg, cycle_errors_deg, relative_rotation, triplets


def _rotation(axis, deg):
    axis = np.asarray(axis, np.float64)
    return cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(deg))[0]


def _world_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    return [_rotation(rng.normal(size=3), rng.uniform(5, 60)) for _ in range(n)]


def _relative(Rw, i, j):
    return Rw[j] @ Rw[i].T  # x_j = R_ij x_i for cameras x = R_w X


def test_consistent_rotations_close_and_a_wrong_one_shows_its_angle():
    Rw = _world_rotations(3)
    R01, R12, R02 = _relative(Rw, 0, 1), _relative(Rw, 1, 2), _relative(Rw, 0, 2)
    assert cycle_error_deg(R01, R12, R02) == pytest.approx(0.0, abs=1e-5)
    assert cycle_error_deg(_rotation([0, 1, 0], 7.0) @ R01, R12, R02) == pytest.approx(7.0, abs=1e-6)


def test_triplets_are_the_triangles_of_the_pair_graph():
    pairs = [("a", "b"), ("c", "b"), ("a", "c"), ("c", "d"), ("d", "e")]
    assert triplets(pairs) == [("a", "b", "c")]
    assert triplets([("b", "a")]) == []
    square = [("a", "b"), ("b", "c"), ("c", "d"), ("a", "d"), ("a", "c")]
    assert triplets(square) == [("a", "b", "c"), ("a", "c", "d")]


def test_cycle_errors_read_either_direction_and_skip_missing_pairs():
    Rw = _world_rotations(4, seed=1)
    rotations = {("a", "b"): _relative(Rw, 0, 1), ("c", "b"): _relative(Rw, 2, 1), ("a", "c"): _relative(Rw, 0, 2)}
    np.testing.assert_allclose(relative_rotation(rotations, "b", "c"), _relative(Rw, 1, 2), atol=1e-12)
    assert relative_rotation(rotations, "a", "d") is None
    errors = cycle_errors_deg(rotations, [("a", "b", "c"), ("a", "b", "d")])
    assert errors.shape == (1,) and errors[0] < 1e-5


def test_the_pair_its_triplets_contradict_is_found():
    from llha_cli.rotation_cycles import contradicted_pairs

    Rw = _world_rotations(5, seed=2)
    names = "abcde"
    rotations = {(names[i], names[j]): _relative(Rw, i, j) for i in range(5) for j in range(i + 1, 5)}
    assert contradicted_pairs(rotations, 5.0) == []
    rotations[("b", "d")] = _rotation([1, 0, 0], 40.0) @ rotations[("b", "d")]  # a wrong two-view pose
    assert contradicted_pairs(rotations, 5.0) == [("b", "d")]
    rotations[("e", "f")] = np.eye(3)  # in no triplet: nothing contradicts it
    assert contradicted_pairs(rotations, 5.0) == [("b", "d")]
    assert contradicted_pairs(rotations, 5.0, "corroborated") == [("b", "d"), ("e", "f")]  # nor confirms it


def test_a_reversed_key_and_a_broken_cycle_that_is_not_finite():
    from llha_cli.rotation_cycles import contradicted_pairs

    Rw = _world_rotations(4, seed=3)
    names = "abcd"
    rotations = {(names[j], names[i]): _relative(Rw, j, i) for i in range(4) for j in range(i + 1, 4)}  # (b, a) keys
    assert contradicted_pairs(rotations, 5.0) == []
    rotations[("c", "a")] = _rotation([0, 0, 1], 30.0) @ rotations[("c", "a")]
    assert contradicted_pairs(rotations, 5.0) == [("c", "a")]  # blamed under the key it was given
    rotations[("c", "a")] = np.full((3, 3), np.nan)  # not a rotation: its triplets do not close
    assert contradicted_pairs(rotations, 5.0) == [("c", "a")]


def test_the_greedy_rule_keeps_the_right_pairs_a_wrong_one_shares_its_triplets_with():
    from llha_cli.rotation_cycles import contradicted_pairs

    Rw = _world_rotations(4, seed=4)
    names = "abcd"
    links = [(0, 1), (1, 2), (0, 2), (2, 3), (1, 3)]  # two triplets, abc and bcd, sharing bc
    rotations = {(names[i], names[j]): _relative(Rw, i, j) for i, j in links}
    rotations[("b", "c")] = _rotation([0, 1, 0], 25.0) @ rotations[("b", "c")]
    assert contradicted_pairs(rotations, 5.0, "votes") == list(rotations)  # every pair is in a broken triplet only
    assert contradicted_pairs(rotations, 5.0, "greedy") == [("b", "c")]
    lone = {p: rotations[p] for p in [("a", "b"), ("b", "c"), ("a", "c")]}
    assert contradicted_pairs(lone, 5.0, "greedy") == list(lone)  # one broken triplet cannot say which is wrong
    with pytest.raises(ValueError, match="rule"):
        contradicted_pairs(rotations, 5.0, "median")
