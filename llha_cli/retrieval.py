"""Which images of a large folder to match: image retrieval on aggregated SIFT.

Matching every pair is quadratic. Here each image gets one global descriptor, a VLAD
vector (Jegou et al. 2010) of its RootSIFT descriptors over a vocabulary learned from
the folder itself, from a small SIFT run (:data:`RETRIEVAL_MAX_KEYPOINTS` keypoints on
the image scaled to :data:`RETRIEVAL_MAX_SIZE` px); an image is paired with the images
whose vectors are most similar. Cost: one small SIFT per image, a k-means on a sample
of descriptors, and an N x N product of the vectors (``benchmarks/bench_retrieval.py``).
Deterministic: fixed vocabulary start and iterations, fixed-order products.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from .features import detect_sift, root_sift
from .images import ImageError, load_image
from .nn_index import cell_sums, kmeans, nearest_centroid
from .threads import single_threaded

RETRIEVAL_MAX_KEYPOINTS = 1000
RETRIEVAL_MAX_SIZE = 640
VOCABULARY_SIZE = 64
VOCABULARY_SAMPLE_PER_IMAGE = 100  # descriptors per image the vocabulary is learned from


def retrieval_descriptors(path: str | Path) -> np.ndarray:
    """RootSIFT descriptors (N x 128) of a small SIFT run on one image, strongest first;
    none for an unreadable image (its pairs fail later, with the reason, in the batch)."""
    try:
        gray = load_image(path, RETRIEVAL_MAX_SIZE).gray
    except (ImageError, OSError, cv2.error):
        return np.zeros((0, 128), np.float32)
    return root_sift(detect_sift(gray, RETRIEVAL_MAX_KEYPOINTS).descriptors)


@single_threaded
def vlad_vectors(per_image: Sequence[np.ndarray], vocabulary_size: int = VOCABULARY_SIZE) -> np.ndarray:
    """One VLAD vector per image (N x vocabulary_size * 128, unit length, power-normalised)
    over a vocabulary k-means-learned from up to :data:`VOCABULARY_SAMPLE_PER_IMAGE`
    strongest descriptors of every image."""
    sample = np.concatenate([np.zeros((0, 128), np.float32), *(d[:VOCABULARY_SAMPLE_PER_IMAGE] for d in per_image)])
    k = min(vocabulary_size, len(sample))
    if k == 0:
        return np.zeros((len(per_image), 0), np.float32)
    vocabulary = kmeans(np.ascontiguousarray(sample, np.float32), k)
    out = np.zeros((len(per_image), k * vocabulary.shape[1]), np.float32)
    for i, d in enumerate(per_image):
        if not len(d):
            continue
        sums, counts = cell_sums(d, nearest_centroid(d, vocabulary), k)
        residual = sums - counts[:, None].astype(np.float32) * vocabulary  # per word: sum of (descriptor - centroid)
        residual /= np.maximum(np.linalg.norm(residual, axis=1, keepdims=True), 1e-12)  # intra-normalisation
        v = residual.ravel()
        v = np.sign(v) * np.sqrt(np.abs(v))
        out[i] = v / max(float(np.linalg.norm(v)), 1e-12)
    return out


def global_descriptors(paths: Sequence[str | Path], workers: int = 2) -> np.ndarray:
    """VLAD vectors (N x D) of the images at ``paths`` (zero for an unreadable one); small
    SIFT on ``workers`` threads."""
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(max(1, workers), thread_name_prefix="llha-retrieval") as pool:
            per_image = list(pool.map(retrieval_descriptors, paths))
    finally:
        cv2.setNumThreads(cv_threads)
    return vlad_vectors(per_image)


@single_threaded
def retrieval_neighbours(vectors: np.ndarray, k: int) -> list[tuple[int, int]]:
    """Pairs (i < j) joining every image to its ``k`` most similar others (by the dot
    product of their vectors; ties to the lower index), each pair once, sorted."""
    n = len(vectors)
    k = min(k, n - 1)
    if k <= 0:
        return []
    sim = vectors @ vectors.T
    np.fill_diagonal(sim, -np.inf)
    nearest = np.argsort(-sim, axis=1, kind="stable")[:, :k]
    pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nearest[i]}
    return sorted(pairs)
