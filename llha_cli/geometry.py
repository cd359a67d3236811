"""Two-view geometry: pure functions over numpy arrays (the torch pieces training needs
are in :mod:`llha_cli.geometry_torch`).

Conventions: ``x2 ~ K2 (R X1 + t)`` (R, t take camera 1 to camera 2, as OpenCV's
``recoverPose``); normalised coordinates are ``K^-1 [x, y, 1]``; a correspondence is
``(x1, y1, x2, y2)``; ``E = [t]_x R`` so that ``p2^T E p1 = 0``.
"""

from __future__ import annotations

import cv2
import numpy as np


def median(values: np.ndarray) -> float:
    """The median of any number of values, NaN when one is NaN or there are none, as
    ``np.median`` gives it; without numpy.ma, which ``np.median`` imports on its first call
    (about 25 ms of every ``llha match``)."""
    v = np.asarray(values).ravel()
    v = np.sort(v.astype(np.float64) if v.dtype.kind in "biu" else v)  # integers: np.median's float64 mean
    n = len(v)
    if n == 0 or np.isnan(v[-1]):
        return float("nan")
    return float(v[n // 2]) if n % 2 else float((v[n // 2 - 1] + v[n // 2]) / 2)


def normalize_keypoints(kpts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels to normalised camera coordinates. ``kpts``: N x 2, ``K``: 3 x 3 -> N x 2."""
    kpts = np.asarray(kpts, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y = (kpts[:, 1] - cy) / fy
    x = (kpts[:, 0] - cx - skew * y) / fx
    return np.stack([x, y], 1)


def denormalize_keypoints(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normalised camera coordinates to pixels. ``pts``: N x 2 -> N x 2."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    h = np.concatenate([pts, np.ones((len(pts), 1))], 1) @ np.asarray(K, dtype=np.float64).T
    return h[:, :2] / h[:, 2:]


def keypoints_to_size(kpts: np.ndarray, size: tuple[int, int], new_size: tuple[int, int]) -> np.ndarray:
    """Pixel keypoints (N x 2) of an image of ``size`` (w, h) on the same image resized to
    ``new_size``: ``x + 0.5`` scales per axis (OpenCV's pixel centres). The input itself when
    the sizes agree."""
    if tuple(size) == tuple(new_size):
        return kpts
    sx, sy = new_size[0] / size[0], new_size[1] / size[1]
    out = np.empty_like(kpts)
    out[:, 0] = (kpts[:, 0] + 0.5) * sx - 0.5
    out[:, 1] = (kpts[:, 1] + 0.5) * sy - 0.5
    return out


def camera_matrix_to_size(K: np.ndarray, size: tuple[int, int], new_size: tuple[int, int]) -> np.ndarray:
    """The 3 x 3 ``K`` of an image of ``size`` (w, h) for the image resized to ``new_size``
    (focal lengths scale per axis, the principal point as :func:`keypoints_to_size` moves
    pixels). ``K`` itself when the sizes agree."""
    if tuple(size) == tuple(new_size):
        return K
    sx, sy = new_size[0] / size[0], new_size[1] / size[1]
    out = np.diag([sx, sy, 1.0]) @ np.asarray(K, np.float64)
    out[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
    out[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
    return out


def skew(t: np.ndarray) -> np.ndarray:
    """The 3 x 3 cross-product matrix ``[t]_x``."""
    t = np.asarray(t, dtype=np.float64).reshape(3)
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def essential_from_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``E = [t]_x R`` with ``t`` scaled to unit length."""
    t = np.asarray(t, dtype=np.float64).reshape(3)
    n = np.linalg.norm(t)
    return skew(t / n if n > 0 else t) @ np.asarray(R, dtype=np.float64)


def fundamental_from_essential(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """``F = K2^-T E K1^-1`` (pixels), scaled to unit Frobenius norm."""
    F = np.linalg.inv(np.asarray(K2, float)).T @ np.asarray(E, float) @ np.linalg.inv(np.asarray(K1, float))
    n = np.linalg.norm(F)
    return F / n if n > 0 else F


def symmetric_epipolar_distance(corr: np.ndarray, E: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """Spec section 5 distance of each correspondence under ``E``, computed in ``dtype``
    (float32 where it must round as the network's torch forward does). ``corr``: N x 4 -> N."""
    corr = np.asarray(corr, dtype=dtype)
    E = np.asarray(E, dtype=dtype)
    ones = np.ones((len(corr), 1), dtype)
    p1, p2 = np.concatenate([corr[:, :2], ones], 1), np.concatenate([corr[:, 2:4], ones], 1)
    Ep1 = p1 @ E.T
    Etp2 = p2 @ E
    num = np.sum(p2 * Ep1, 1) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        d = num * (1.0 / (Ep1[:, 0] ** 2 + Ep1[:, 1] ** 2 + 1e-15) + 1.0 / (Etp2[:, 0] ** 2 + Etp2[:, 1] ** 2 + 1e-15))
    return d


def homogeneous(pts: np.ndarray) -> np.ndarray:
    """N x 2 points -> N x 3 with a trailing 1."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([pts, np.ones((len(pts), 1))], 1)


def sampson_distance(pts1: np.ndarray, pts2: np.ndarray, M: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distance of ``pts2^T M pts1 = 0``, in the units of the
    points: pixels with F, normalised coordinates with E. ``pts1``, ``pts2``: N x 2;
    ``M``: 3 x 3 -> N, or H x 3 x 3 (H hypotheses at once) -> H x N."""
    p1, p2 = homogeneous(pts1), homogeneous(pts2)
    if M.ndim == 3:  # one product per side for all hypotheses: N x 3H, viewed as N x H x 3
        n, h = len(p1), len(M)
        Mp1 = (p1 @ M.reshape(3 * h, 3).T).reshape(n, h, 3)
        Mtp2 = (p2 @ M.transpose(1, 0, 2).reshape(3, 3 * h)).reshape(n, h, 3)
        num = np.einsum("nhi,ni->nh", Mp1, p2) ** 2
        den = Mp1[..., 0] ** 2 + Mp1[..., 1] ** 2 + Mtp2[..., 0] ** 2 + Mtp2[..., 1] ** 2
        return np.ascontiguousarray(np.sqrt(num / np.maximum(den, 1e-30)).T)
    Mp1, Mtp2 = p1 @ M.T, p2 @ M
    num = np.sum(p2 * Mp1, 1) ** 2
    den = Mp1[:, 0] ** 2 + Mp1[:, 1] ** 2 + Mtp2[:, 0] ** 2 + Mtp2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-30))


def sampson_distance_px(corr: np.ndarray, E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """Sampson distance in pixels of normalised ``corr`` (N x 4) under ``E``."""
    F = fundamental_from_essential(E, K1, K2)
    return sampson_distance(denormalize_keypoints(corr[:, :2], K1), denormalize_keypoints(corr[:, 2:4], K2), F)


def mean_focal(K1: np.ndarray, K2: np.ndarray) -> float:
    """Mean of the four focal lengths (pixels): converts thresholds between pixels and
    normalised units."""
    return float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees in [0, 180]: ``atan2(sin, cos)`` from its
    skew and trace parts, accurate at small angles too (``arccos`` of the trace alone
    loses half the digits there)."""
    R = np.asarray(R, np.float64)
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(np.degrees(np.arctan2(sin, cos)))


def rotation_error_deg(R: np.ndarray, R_gt: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees in [0, 180]."""
    return rotation_angle_deg(np.asarray(R, np.float64).T @ np.asarray(R_gt, np.float64))


def translation_error_deg(t: np.ndarray, t_gt: np.ndarray) -> float:
    """``arccos |<t, t_gt>|`` of unit vectors (sign-free), degrees in [0, 90]."""
    t, t_gt = np.asarray(t, float).reshape(3), np.asarray(t_gt, float).reshape(3)
    n = np.linalg.norm(t) * np.linalg.norm(t_gt)
    if not np.isfinite(n) or n == 0:
        return 90.0
    return float(np.degrees(np.arccos(np.clip(abs(t @ t_gt) / n, 0.0, 1.0))))


def split_essential_solutions(E: np.ndarray | None) -> list[np.ndarray]:
    """OpenCV may stack several 3 x 3 solutions as a (3k) x 3 array: split them."""
    if E is None:
        return []
    E = np.asarray(E, dtype=np.float64)
    if E.size == 0 or E.ndim != 2 or E.shape[1] != 3 or E.shape[0] % 3:
        return []
    sols = [E[i : i + 3] for i in range(0, E.shape[0], 3)]
    return [s for s in sols if np.all(np.isfinite(s)) and np.linalg.norm(s) > 0]


def pose_from_essential(
    E: np.ndarray, pts1: np.ndarray, pts2: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """Cheirality test: the (E, R, t) with most points in front of both cameras.

    ``E``: 3 x 3 or stacked (3k) x 3 solutions; ``pts1``, ``pts2``: N x 2 normalised.
    Returns ``(E, R, t, n_in_front)`` or None when no solution is usable.
    """
    pts1 = np.ascontiguousarray(pts1, dtype=np.float64).reshape(-1, 1, 2)
    pts2 = np.ascontiguousarray(pts2, dtype=np.float64).reshape(-1, 1, 2)
    if len(pts1) < 5:
        return None
    best = None
    for Ei in split_essential_solutions(E):
        m = None if mask is None else np.ascontiguousarray(mask, dtype=np.uint8).reshape(-1, 1).copy()
        try:
            n, R, t, _ = cv2.recoverPose(Ei, pts1, pts2, np.eye(3), mask=m)
        except cv2.error:
            continue
        if n > 0 and (best is None or n > best[3]):
            best = (Ei, R, t.reshape(3), int(n))
    return best  # None also when no solution puts a single point in front of both cameras


def virtual_correspondences(E_gt: np.ndarray, grid: int = 20) -> np.ndarray:
    """The spec's essential-loss points: a grid on [-1, 1) in both images, moved onto
    the true epipolar geometry with ``cv2.correctMatches``. Returns grid^2 x 4."""
    g = np.arange(grid) / grid * 2.0 - 1.0
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], 1).reshape(1, -1, 2)
    E = np.asarray(E_gt, dtype=np.float64)
    p1, p2 = cv2.correctMatches(E, pts, pts)
    out = np.concatenate([p1.reshape(-1, 2), p2.reshape(-1, 2)], 1)
    if not np.all(np.isfinite(out)):
        out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    return out.astype(np.float32)


def eight_point_rows(corr: np.ndarray) -> np.ndarray:
    """The eight-point design matrix: one row ``vec(p2 p1^T)`` per match, so that
    ``rows @ vec(E) = p2^T E p1``. ``corr``: N x 4 (x1, y1, x2, y2) -> N x 9, in corr's dtype."""
    x1, y1, x2, y2 = np.asarray(corr).T
    return np.stack([x2 * x1, x2 * y1, x2, y2 * x1, y2 * y1, y2, x1, y1, np.ones_like(x1)], 1)


def weighted_eight_point_normalized(corr: np.ndarray, weights: np.ndarray) -> np.ndarray | None:
    """Inference-time eight-point in float64 with weighted Hartley conditioning and the
    rank-2 / equal-singular-value projection onto the essential manifold.

    ``corr``: N x 4 normalised, ``weights``: N -> E 3 x 3, or None when fewer than 8
    matches carry weight."""
    corr = np.asarray(corr, np.float64)
    w = np.clip(np.asarray(weights, np.float64), 0, None)
    if np.count_nonzero(w > 0) < 8:
        return None
    ws = w / w.sum()
    T = []
    pts = []
    for p in (corr[:, :2], corr[:, 2:4]):
        c = (ws[:, None] * p).sum(0)
        d = np.sqrt((ws * ((p - c) ** 2).sum(1)).sum())
        s = np.sqrt(2) / max(d, 1e-12)
        T.append(np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]]))
        pts.append((p - c) * s)
    X = eight_point_rows(np.concatenate(pts, 1))
    M = X.T @ (X * ws[:, None])
    _, vecs = np.linalg.eigh(M)
    En = vecs[:, 0].reshape(3, 3)
    E = T[1].T @ En @ T[0]
    U, _, Vt = np.linalg.svd(E)
    E = U @ np.diag([1.0, 1.0, 0.0]) @ Vt
    return E / np.linalg.norm(E)
