import numpy as np

from llha_cli.features import match_nearest_neighbour
from llha_cli.nn_index import build_cell_index, match_nearest_neighbour_cells


def _descriptors(seed: int, n: int, noise: float = 4.0):
    """SIFT-like integer descriptors and a noisy copy of each (its true match), shuffled."""
    rng = np.random.default_rng(seed)
    d2 = rng.integers(0, 60, (n, 128)).astype(np.float32)
    perm = rng.permutation(n)
    d1 = np.clip(np.round(d2[perm] + rng.normal(0, noise, d2.shape)), 0, 255).astype(np.float32)
    return d1, d2, perm


def test_probing_every_cell_is_the_exact_search():
    d1, d2, _ = _descriptors(0, 700)
    index = build_cell_index(d2)
    approx = match_nearest_neighbour_cells(d1, index, probes=len(index.centroids))
    exact = match_nearest_neighbour(d1, d2)
    np.testing.assert_array_equal(approx.idx2, exact.idx2)
    np.testing.assert_array_equal(approx.mutual, exact.mutual)
    np.testing.assert_allclose(approx.ratio, exact.ratio, rtol=1e-5)


def test_true_matches_are_found_with_few_probes_and_the_result_is_deterministic():
    d1, d2, perm = _descriptors(1, 3000)
    index = build_cell_index(d2)
    assert len(index.centroids) == 23 and index.starts[-1] == 3000  # 3000 / 128 cells
    assert sorted(index.order.tolist()) == list(range(3000))
    m = match_nearest_neighbour_cells(d1, index, probes=8)
    assert (m.idx2 == perm).mean() > 0.97
    again = match_nearest_neighbour_cells(d1.copy(), build_cell_index(d2.copy()), probes=8)
    for a, b in zip((m.idx1, m.idx2, m.ratio, m.mutual), (again.idx1, again.idx2, again.ratio, again.mutual)):
        assert np.array_equal(a, b)


def test_tiny_and_empty_inputs():
    d1, d2, _ = _descriptors(2, 3)
    m = match_nearest_neighbour_cells(d1, build_cell_index(d2[:1]))
    assert m.idx2.tolist() == [0, 0, 0] and np.all(m.ratio == 1.0)
    empty = match_nearest_neighbour_cells(d1, build_cell_index(np.zeros((0, 128), np.float32)))
    assert len(empty) == 0
