"""Pose estimation from scored matches: one estimator interface, one registry.

Every estimator is a function

    estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None,
              refine_scale_px=None)
        -> PoseEstimate | None

over normalised correspondences ``corr`` (N x 4), the two 3 x 3 intrinsics, an inlier
threshold in **pixels**, a seed, and optionally the network's per-match ``scores``
(logits, higher = more likely an inlier), its own essential matrix ``E_net`` and a cap on
the RANSAC iterations (``max_iterations``: None for the estimator's own), and the robust loss
scale of the final refinement (``refine_scale_px``: None for the estimator's own). It returns
None on failure. Estimators are found by name in :data:`ESTIMATORS`
(:func:`estimate_pose` looks them up); one module per family:

- :mod:`.registry`: :class:`PoseEstimate`, the registry, ``--robust`` names
- :mod:`.no_ransac`: ``network`` (the spec's E), ``irls``, ``refine``, ``ranked`` (``--robust none``)
- :mod:`.opencv`: ``ransac``, ``magsac``
- :mod:`.poselib_fits`: ``poselib`` (PROSAC by score), ``shared-focal``, ``fundamental``
- :mod:`.rotation`: ``rotation``, the fallback when no essential matrix fits
"""

from . import no_ransac, opencv, poselib_fits, rotation  # noqa: F401  (each registers its estimators)
from .no_ransac import (
    RANKED_TOP_K,
    guided_refinement,
    irls_essential,
    pose_from_network,
    pose_from_network_irls,
    pose_from_network_ranked,
    pose_from_network_refined,
    poselib_refine,
)
from .opencv import opencv_essential
from .poselib_fits import (
    PROSAC_OPTIONS,
    fundamental_matrix,
    fundamental_pose,
    pose_from_fundamental,
    poselib_essential,
    poselib_prosac,
    shared_focal_pose,
)
from .registry import (
    ESTIMATORS,
    NO_RANSAC_ESTIMATORS,
    ROBUST_METHODS,
    Estimator,
    PoseEstimate,
    enough_distinct_points,
    estimate_pose,
    needs_poselib,
    poselib_available,
    register_estimator,
    resolve_robust,
)
from .rotation import pure_rotation_estimator, rotation_from_rays

__all__ = [
    "ESTIMATORS",
    "NO_RANSAC_ESTIMATORS",
    "PROSAC_OPTIONS",
    "RANKED_TOP_K",
    "ROBUST_METHODS",
    "Estimator",
    "PoseEstimate",
    "enough_distinct_points",
    "estimate_pose",
    "fundamental_matrix",
    "fundamental_pose",
    "guided_refinement",
    "irls_essential",
    "needs_poselib",
    "opencv_essential",
    "pose_from_fundamental",
    "pose_from_network",
    "pose_from_network_irls",
    "pose_from_network_ranked",
    "pose_from_network_refined",
    "poselib_available",
    "poselib_essential",
    "poselib_prosac",
    "poselib_refine",
    "pure_rotation_estimator",
    "register_estimator",
    "resolve_robust",
    "rotation_from_rays",
    "shared_focal_pose",
]
