"""Approximate nearest-neighbour search for large keypoint budgets: an inverted file.

The descriptors of an image are split once into k-means cells (:func:`build_cell_index`);
a query descriptor is compared, with exact distances, only with the descriptors of the
``probes`` cells whose centroids are nearest to it (:func:`match_nearest_neighbour_cells`).
At 8000 keypoints and the defaults this computes about a tenth of the distances of the exact
search (:func:`~llha_cli.features.match_nearest_neighbour`); a true match, close to its
query, is almost always in a probed cell (``benchmarks/bench_nn_search.py``). Deterministic:
the k-means starts from fixed descriptors and runs a fixed number of iterations, and every
step is a fixed-order array operation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import Matches
from .threads import single_threaded

CELLS_PER_DESCRIPTOR = 1 / 128  # cells: one per 128 descriptors (64 at 8000 keypoints)
MIN_CELLS = 4
KMEANS_ITERATIONS = 8
# 6 of 64 cells at 8000 keypoints, 8 before 0.26: on the seven GT mapping scenes x 3 seeds
# (benchmarks/HISTORY.md, mapping, 0.26) buddha 0.193 against 0.183 deg, fox and the lounge lower, the rest
# level, south_building's 25 images 7 registered either way; 4 probes lost wide-baseline south_building
# images in 0.9 (mapping_0.9.txt)
DEFAULT_PROBES = 6


@dataclass(frozen=True)
class CellIndex:
    """An image's descriptors grouped by k-means cell. ``centroids``: C x D;
    ``order``: N descriptor indices, cell by cell; ``starts``: C + 1 offsets into ``order``;
    ``descriptors``: N x D in that order; ``sq_norms``: N, their squared norms."""

    centroids: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    descriptors: np.ndarray
    sq_norms: np.ndarray


def _squared_distances(a: np.ndarray, b: np.ndarray, sq_a: np.ndarray, sq_b: np.ndarray) -> np.ndarray:
    """``|a_i - b_j|^2``: len(a) x len(b) float32 from one matrix product."""
    d = a @ (b.T * np.float32(-2.0))
    d += sq_a[:, None]
    d += sq_b[None]
    return d


def cell_sums(descriptors: np.ndarray, assign: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Per cell, the sum of its descriptors (cells x D, one matrix product) and their count
    (cells). ``descriptors``: N x D float32; ``assign``: N cell indices."""
    members = np.zeros((cells, len(descriptors)), np.float32)
    members[assign, np.arange(len(descriptors))] = 1
    return members @ descriptors, np.bincount(assign, minlength=cells)


def kmeans(descriptors: np.ndarray, cells: int, iterations: int = KMEANS_ITERATIONS) -> np.ndarray:
    """``cells`` k-means centroids (cells x D float32) of ``descriptors`` (N x D float32,
    N >= cells), started from the descriptors at evenly spaced ranks, ``iterations`` Lloyd
    steps; an empty cell keeps its centroid. Deterministic for a fixed BLAS thread count."""
    d = descriptors
    n = len(d)
    sq = (d * d).sum(1)
    centroids = d[np.linspace(0, n - 1, cells).round().astype(np.int64)].copy()
    for _ in range(iterations):
        assign = _squared_distances(d, centroids, sq, (centroids * centroids).sum(1)).argmin(1)
        sums, counts = cell_sums(d, assign, cells)
        filled = counts > 0
        centroids[filled] = sums[filled] / counts[filled, None].astype(np.float32)
    return centroids


def nearest_centroid(descriptors: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid of every descriptor: N."""
    sq = (descriptors * descriptors).sum(1)
    return _squared_distances(descriptors, centroids, sq, (centroids * centroids).sum(1)).argmin(1)


@single_threaded
def build_cell_index(descriptors: np.ndarray, iterations: int = KMEANS_ITERATIONS) -> CellIndex:
    """k-means cells (:func:`kmeans`) of ``descriptors`` (N x D): ``N / 128`` cells (at
    least 4, at most N)."""
    d = np.ascontiguousarray(descriptors, np.float32)
    n = len(d)
    cells = int(min(n, max(MIN_CELLS, round(n * CELLS_PER_DESCRIPTOR)))) if n else 0
    if cells == 0:
        e = np.zeros(0, np.int64)
        return CellIndex(np.zeros((0, d.shape[1]), np.float32), e, np.zeros(1, np.int64), d, np.zeros(0, np.float32))
    centroids = kmeans(d, cells, iterations)
    assign = nearest_centroid(d, centroids)
    order = np.argsort(assign, kind="stable")
    starts = np.concatenate([[0], np.cumsum(np.bincount(assign, minlength=cells))]).astype(np.int64)
    return CellIndex(centroids, order, starts, d[order], (d * d).sum(1)[order])


@single_threaded
def match_nearest_neighbour_cells(desc1: np.ndarray, index2: CellIndex, probes: int = DEFAULT_PROBES) -> Matches:
    """The nearest neighbour of every descriptor of image 1 (N1 x D) among image 2's
    descriptors in its ``probes`` nearest cells of ``index2``, with the ratio to the
    second nearest found there and the mutual flag (image 2's nearest among the image-1
    descriptors that probed its cell), as :func:`~llha_cli.features.match_nearest_neighbour`
    returns them. Ties go to the cell visited first."""
    n1, n2 = len(desc1), len(index2.order)
    if n1 == 0 or n2 == 0:
        e = np.zeros(0, np.int64)
        return Matches(e, e.copy(), np.zeros(0, np.float32), np.zeros(0, bool))
    d1 = np.ascontiguousarray(desc1, np.float32)
    sq1 = (d1 * d1).sum(1)
    cells = len(index2.centroids)
    probes = min(max(1, int(probes)), cells)
    cen = index2.centroids
    coarse = _squared_distances(d1, cen, sq1, (cen * cen).sum(1))
    # only the set of probed cells matters (cells are visited in index order), so a partial
    # sort; then the (query, slot) entries grouped by cell with a stable radix sort on int16
    probe = (
        np.argpartition(coarse, probes - 1, axis=1)[:, :probes]
        if probes < cells
        else np.tile(np.arange(cells), (n1, 1))
    )
    flat = probe.ravel().astype(np.int16 if cells < 2**15 else np.int64)
    bounds = np.concatenate([[0], np.cumsum(np.bincount(flat, minlength=cells))])
    queries = np.argsort(flat, kind="stable") // probes
    neg2 = index2.descriptors * np.float32(-2.0)  # once, not per cell
    best = np.full(n1, np.inf, np.float32)
    second = np.full(n1, np.inf, np.float32)
    nn = np.zeros(n1, np.int64)
    col_best = np.full(n2, np.inf, np.float32)  # by position in index2.order
    col_arg = np.zeros(n2, np.int64)
    for c in range(cells):
        s, e = index2.starts[c], index2.starts[c + 1]
        q = queries[bounds[c] : bounds[c + 1]]
        if e == s or len(q) == 0:
            continue
        dist = d1[q] @ neg2[s:e].T  # as _squared_distances, with the factor -2 applied once
        dist += sq1[q][:, None]
        dist += index2.sq_norms[s:e][None]
        ca = dist.argmin(0)
        cb = dist[ca, np.arange(e - s)]
        better = cb < col_best[s:e]
        col_best[s:e][better], col_arg[s:e][better] = cb[better], q[ca[better]]
        rows = np.arange(len(q))
        a = dist.argmin(1)
        b1 = dist[rows, a]
        if e - s >= 2:
            dist[rows, a] = np.inf
            b2 = dist[rows, dist.argmin(1)]  # the row minimum: numpy's argmin over short rows beats its min
        else:
            b2 = np.full(len(q), np.inf, np.float32)
        cur_b, cur_s = best[q], second[q]
        first = b1 < cur_b
        second[q] = np.where(first, np.minimum(cur_b, b2), np.minimum(cur_s, b1))
        best[q] = np.where(first, b1, cur_b)
        nn[q] = np.where(first, s + a, nn[q])
    best, second = np.maximum(best, 0), np.maximum(second, 0)
    ratio = np.where(np.isfinite(second), np.sqrt(best) / np.maximum(np.sqrt(second), 1e-12), 1.0)
    mutual = col_arg[nn] == np.arange(n1)
    return Matches(np.arange(n1, dtype=np.int64), index2.order[nn], ratio.astype(np.float32), mutual)
