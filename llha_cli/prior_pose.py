"""The classical pose as the network's input: every candidate's distance to the pose PoseLib fits to
the ratio-test matches (the side channel of ``side_info="ratio+mutual+frame+prior"``).

The network scores matches from their positions and descriptors' statistics alone; the classical
pipeline's hypothesis (PoseLib on ratio-test matches) is information it cannot compute itself. Fed
as one more side channel, the network can keep the true matches that hypothesis explains and the
ratio test dropped, and learn when the hypothesis is wrong (a pair whose ratio-test matches are
mostly false). A pose fewer than :data:`PRIOR_MIN_INLIERS` ratio-test matches support is no prior.
Deterministic: one fixed RANSAC seed, whatever the caller's. Run 24 (model card) trained it; not
bundled: it lifts the no-RANSAC pose, not the default.
"""

from __future__ import annotations

import numpy as np

from .features import RATIO_TEST_THRESHOLD, ratio_test
from .geometry import sampson_distance_px

PRIOR_THRESHOLD_PX = 2.0  # the ratio-test pipeline's best threshold / refinement scale (0.23's sweep)
PRIOR_REFINE_SCALE_PX = 0.25
PRIOR_SEED = 0
# the hypothesis needs a good sample, not a certified one: PoseLib's own minimum with a lower cap
PRIOR_ITERATIONS = {"min_iterations": 100, "max_iterations": 5000}
# a pose fewer ratio-test matches support is no prior: the verdict's floor (two_view.VERDICT_MIN_INLIERS).
# It gates 14% of the training pairs (81% of them more than 10 deg off), every ScanNet pair (all wrong), 20% of
# Middlebury's (83% wrong) and no KITTI, kitchen or Lund pair (benchmarks/prior_pose_0.24.txt)
PRIOR_MIN_INLIERS = 30
PRIOR_CLIP_PX = 100.0  # beyond it a candidate is far off the hypothesis either way
NO_PRIOR = float(np.log1p(PRIOR_CLIP_PX))  # the channel's value for every match when no pose is found


def prior_essential(
    corr: np.ndarray, ratio: np.ndarray, K1: np.ndarray, K2: np.ndarray, among: np.ndarray | None = None
) -> np.ndarray | None:
    """PoseLib's calibrated pose on the ratio-test matches (ratio below
    :data:`~llha_cli.features.RATIO_TEST_THRESHOLD`) of ``corr`` (M x 4, normalised), at
    :data:`PRIOR_THRESHOLD_PX`: its E (3 x 3) or None (too few matches, no pose, or a pose with fewer
    than :data:`PRIOR_MIN_INLIERS` inliers). ``among`` (M
    bool): only those ratio-test matches. Training's false prior passes the false ones: a pair whose
    ratio-test matches are mostly false gets such a consensus pose at run time, and training on it
    (``TrainConfig.prior_swap``) teaches the network to check a prior against its own evidence."""
    from .robust.poselib_fits import poselib_essential

    keep = ratio_test(ratio, RATIO_TEST_THRESHOLD)
    if among is not None:
        keep &= np.asarray(among, bool)
    if keep.sum() < 5:
        return None
    est = poselib_essential(
        np.asarray(corr, np.float64)[keep], K1, K2, PRIOR_THRESHOLD_PX, PRIOR_SEED,
        options=PRIOR_ITERATIONS, refine_scale_px=PRIOR_REFINE_SCALE_PX,
    )  # fmt: skip
    return None if est is None or est.inliers.sum() < PRIOR_MIN_INLIERS else est.E


def prior_residual(
    corr: np.ndarray, ratio: np.ndarray, K1: np.ndarray, K2: np.ndarray, among: np.ndarray | None = None
) -> np.ndarray:
    """M float32: ``log(1 + d)``, ``d`` each candidate's Sampson distance in pixels (clipped at
    :data:`PRIOR_CLIP_PX`) under :func:`prior_essential`'s pose; :data:`NO_PRIOR` for every
    match without one. ``corr``: M x 4 normalised; ``ratio``: M nearest / second-nearest ratios."""
    E = prior_essential(corr, ratio, K1, K2, among)
    if E is None:
        return np.full(len(corr), NO_PRIOR, np.float32)
    d = sampson_distance_px(np.asarray(corr, np.float64), E, K1, K2)
    d = np.where(np.isfinite(d), np.minimum(d, PRIOR_CLIP_PX), PRIOR_CLIP_PX)
    return np.log1p(d).astype(np.float32)
