"""One focal length for a folder of photos without intrinsics, measured on a few of its pairs.

Without ``--K`` or EXIF, every pair is fitted with the prior focal length (1.2 x the long
side, :data:`~llha_cli.camera.PRIOR_FOCAL_FACTOR`) so that all pairs of an image write one
camera to a COLMAP database. When the true focal length is far from it (a video frame at
0.6 x the long side), the essential matrices fitted with the wrong focal length keep a
biased set of inliers, and COLMAP's map from them is less accurate than its own
(``benchmarks/bench_mapping.py --no-prior``). So ``llha batch --colmap-db`` first fits the
shared-focal model (:mod:`llha_cli.robust`, PoseLib's 6-point solver) on a few pairs
spread over the pair list and takes the median focal length of those that verify and
rotate enough to determine it, as a multiple of the long side; every pair then uses it
(:attr:`~llha_cli.matcher_config.MatcherConfig.prior_focal_factor`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .defaults import DEFAULT_SIFT_CONTRAST, SELF_CALIBRATION_PAIRS, SHARED_FOCAL_MIN_ROTATION_DEG
from .matcher_config import MAX_FOCAL_FACTOR, MIN_FOCAL_FACTOR, MatcherConfig

SELF_CALIBRATION_KEYPOINTS = 2000  # enough matches for a focal length, at a quarter of the mapping SIFT
MIN_FOCAL_ESTIMATES = 3  # fewer pairs that determine a focal length: keep the prior
# The estimates must agree: when cameras orbit one point (their optical axes meet) the focal length
# is not determined by two views (Bougnoux's critical configuration) and the fits scatter (a rendered
# orbit: 0.29-2.6 x the long side, spread 25%; 30 video frames of a lounge: 0.52-0.61, spread 4%)
MAX_FOCAL_SPREAD = 0.15
# A pair's estimate outside this range (focal length over the long side: a 110-degree to a 11-degree
# field of view) is taken as undetermined: on an orbit the fits can also agree on a degenerate short
# focal length (a fox-head orbit, 30 frames, at SIFT contrast 0.01: 0.15 against the GT's 0.72)
SELF_CALIBRATION_FACTOR_RANGE = (0.35, 5.0)
# Kept beside a batch's results: a rerun or --resume into the folder reuses the focal length (a new
# estimate from other pairs would give the images another camera than the database already holds)
SELF_CALIBRATION_FILE = "self_calibration.json"


@dataclass(frozen=True)
class FocalEstimate:
    """``factor``: the median focal length over the long side (None: too few estimates, or
    estimates that disagree by more than :data:`MAX_FOCAL_SPREAD`); ``estimates``: each
    determined pair's factor; ``tried``: pairs matched."""

    factor: float | None
    estimates: tuple[float, ...]
    tried: int

    @property
    def spread(self) -> float:
        """Median absolute deviation of the estimates over their median (0 when fewer than 2)."""
        if len(self.estimates) < 2:
            return 0.0
        median = float(np.median(self.estimates))
        return float(np.median(np.abs(np.asarray(self.estimates) - median)) / median)


def spread_pairs(pairs: Sequence, n: int = SELF_CALIBRATION_PAIRS) -> list:
    """At most ``n`` pairs, evenly spaced over ``pairs`` (the first and last included)."""
    if len(pairs) <= n:
        return list(pairs)
    idx = np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))
    return [pairs[i] for i in idx]


def calibration_pairs(pairs: Sequence, n: int = SELF_CALIBRATION_PAIRS) -> list:
    """The pairs self-calibration would fit: of those without intrinsics of their own (a
    pairs file's K) and whose images carry no EXIF focal length, ``n`` spread over the list;
    empty when any chosen image has an EXIF focal length (each image keeps its own then)."""
    from .exif import read_exif_focal

    chosen = spread_pairs([p for p in pairs if getattr(p, "K1", None) is None and getattr(p, "K2", None) is None], n)
    for pair in chosen:
        for path in (pair.path1, pair.path2):
            exif = read_exif_focal(path)
            if exif is not None and exif.has_focal:
                return []
    return chosen


def save_focal_estimate(folder: str | Path, est: FocalEstimate) -> Path:
    """Write ``est`` to :data:`SELF_CALIBRATION_FILE` in ``folder`` (atomically)."""
    from .atomic import atomic_write_text

    return atomic_write_text(Path(folder) / SELF_CALIBRATION_FILE, json.dumps(asdict(est), indent=1) + "\n")


def load_focal_estimate(folder: str | Path) -> FocalEstimate | None:
    """The estimate a previous batch saved in ``folder``, or None (absent or unreadable)."""
    try:
        d = json.loads((Path(folder) / SELF_CALIBRATION_FILE).read_text())
        factor = d["factor"]
        if factor is not None and not (MIN_FOCAL_FACTOR <= float(factor) <= MAX_FOCAL_FACTOR):
            return None
        estimates = tuple(map(float, d["estimates"]))
        return FocalEstimate(None if factor is None else float(factor), estimates, int(d["tried"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def estimate_focal_factor(
    config: MatcherConfig,
    pairs: Sequence,
    n_pairs: int = SELF_CALIBRATION_PAIRS,
    on_pair: Callable[[int], None] | None = None,
    workers: int = 2,
) -> FocalEstimate:
    """The folder's focal length over the long side, from the shared-focal fit of up to
    ``n_pairs`` of ``pairs`` (objects with ``path1`` and ``path2``, e.g.
    :class:`~llha_cli.batch.PairSpec`). ``config``: the batch's matcher settings (weights,
    backend, seed); the fit itself runs at :data:`SELF_CALIBRATION_KEYPOINTS`, the default
    SIFT contrast threshold, every candidate, exact NN search, PoseLib's default iterations. A pair counts
    when it is verified, its fit reports an estimated focal length within
    :data:`SELF_CALIBRATION_FACTOR_RANGE` and it rotates at least
    :data:`~llha_cli.defaults.SHARED_FOCAL_MIN_ROTATION_DEG`; a pair that fails is skipped.
    The estimate is refused (``factor`` None) below :data:`MIN_FOCAL_ESTIMATES` pairs or
    above :data:`MAX_FOCAL_SPREAD`. The pairs run on ``workers`` threads."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    from .engines.base import PAIR_ERRORS
    from .pipeline import Matcher

    matcher = Matcher(
        config.replace(
            robust="poselib",  # the shared-focal fit is PoseLib's, whatever the batch's estimator
            uncalibrated="shared-focal",
            max_keypoints=min(config.max_keypoints, SELF_CALIBRATION_KEYPOINTS),
            sift_contrast=DEFAULT_SIFT_CONTRAST,  # what the estimates above were measured with
            candidates="all",
            nn_search="exact",
            ransac_iterations=None,
            prior_focal_factor=None,
        )
    )
    chosen = spread_pairs(pairs, n_pairs)

    def factor_of(pair) -> float | None:
        try:
            r = matcher.match(pair.path1, pair.path2)
        except (*PAIR_ERRORS, ValueError):  # an unreadable image or a pair without a pose: the batch reports it
            return None
        if not (r.verified and r.intrinsics1.source == "estimated"):
            return None
        if r.rotation_angle_deg < SHARED_FOCAL_MIN_ROTATION_DEG:
            return None
        factor = float(r.intrinsics1.K[0, 0]) / max(r.image_size1)
        return factor if SELF_CALIBRATION_FACTOR_RANGE[0] <= factor <= SELF_CALIBRATION_FACTOR_RANGE[1] else None

    # the pairs on `workers` threads (SIFT and the fit release the GIL for most of a pair);
    # each pair's factor depends only on its images, and they are kept in pair order
    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-self-calibration") as pool:
        futures = [pool.submit(factor_of, pair) for pair in chosen]
        for i, _ in enumerate(as_completed(futures)):
            if on_pair is not None:
                on_pair(i + 1)
    factors = [f for f in (fut.result() for fut in futures) if f is not None]
    if len(factors) < MIN_FOCAL_ESTIMATES:
        return FocalEstimate(None, tuple(factors), len(chosen))
    est = FocalEstimate(float(np.median(factors)), tuple(factors), len(chosen))
    if est.spread > MAX_FOCAL_SPREAD:
        return FocalEstimate(None, tuple(factors), len(chosen))
    return est


def folder_focal_estimate(
    config: MatcherConfig,
    pairs: Sequence,
    out_dir: str | Path,
    on_pair: Callable[[int, int], None] | None = None,
) -> tuple[FocalEstimate | None, bool]:
    """A batch's focal estimate: the one saved in ``out_dir`` by an earlier run into it
    (``reused`` True), else :func:`estimate_focal_factor` on :func:`calibration_pairs`,
    saved there. ``(None, False)`` when no pair qualifies (EXIF focal lengths or K's of
    their own). ``on_pair(done, total)`` reports progress."""
    est = load_focal_estimate(out_dir)
    if est is not None:
        return est, True
    chosen = calibration_pairs(pairs)
    if not chosen:
        return None, False
    report = None if on_pair is None else (lambda k: on_pair(k, len(chosen)))
    est = estimate_focal_factor(config, chosen, len(chosen), report)
    save_focal_estimate(out_dir, est)
    return est, False
