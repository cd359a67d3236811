"""Geometric synthetic pairs that imitate SIFT + nearest-neighbour matching.

A random piecewise-planar scene with clutter is seen by two random pinhole cameras.
Every scene point carries a descriptor; each view perturbs it, and keypoints are
matched by real nearest-neighbour search over those descriptors. Wrong matches then
arise the way they do with SIFT: a keypoint matched to another real keypoint,
locally coherent wrong matches on repeated texture (points of one texture patch
share a base descriptor), and junk keypoints seen in only one image. The ratio score
and the mutual flag come out of the same search, so they correlate with correctness
as they do on real images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..defaults import DEFAULT_MAX_KEYPOINTS
from ..features import match_nearest_neighbour
from ..geometry import normalize_keypoints
from .cameras import look_at_rotation, random_intrinsics, roll_rotation
from .records import PairRecord, make_record


@dataclass(frozen=True)
class SyntheticConfig:
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS
    focal_range: tuple[float, float] = (0.5, 3.0)  # x image width, log-uniform
    max_view_angle_deg: float = 60.0
    full_roll_prob: float = 0.35  # pairs with an in-plane rotation anywhere in [-180, 180)
    descriptor_dim: int = 32
    keypoint_noise_px: tuple[float, float] = (0.3, 2.5)
    planes: tuple[int, int] = (1, 5)


def _scene_points(rng, K1, w, h, n, cfg):
    """3-D points in camera-1 coordinates: planes and clutter seen from camera 1.
    Returns points (n x 3) and a texture-patch id per point (-1: unique texture)."""
    depth0 = 1.0
    n_planes = rng.integers(cfg.planes[0], cfg.planes[1] + 1)
    margin = 0.3
    u = rng.uniform(-margin * w, (1 + margin) * w, n)
    v = rng.uniform(-margin * h, (1 + margin) * h, n)
    rays = np.linalg.solve(K1, np.stack([u, v, np.ones(n)])).T  # n x 3, z = 1
    which = rng.integers(-1, n_planes, n)  # -1: clutter
    depth = np.empty(n)
    clutter = which < 0
    depth[clutter] = depth0 * np.exp(rng.uniform(np.log(0.4), np.log(3.0), clutter.sum()))
    patch = np.full(n, -1)
    for p in range(n_planes):
        sel = which == p
        normal = np.array([rng.normal(0, 0.6), rng.normal(0, 0.6), -1.0])
        normal /= np.linalg.norm(normal)
        dist = depth0 * np.exp(rng.uniform(np.log(0.5), np.log(2.5)))
        # point = s * ray with normal . point = -dist
        denom = rays[sel] @ normal
        s = np.where(denom < -0.05, -dist / np.minimum(denom, -0.05), dist * 3)
        depth[sel] = np.clip(s, 0.1, 20)
        # Repeated texture: a fraction of planes tile into patches of look-alike points.
        if rng.random() < 0.6:
            cell = rng.uniform(0.04, 0.2) * w
            cu = np.floor(u[sel] / cell).astype(int)
            cv = np.floor(v[sel] / cell).astype(int)
            patch[sel] = (p + 1) * 100000 + cu * 1000 + cv
    return rays * depth[:, None], patch


def _descriptors(rng, patch, dim, repeat_sigma):
    n = len(patch)
    d = rng.normal(size=(n, dim))
    rep = patch >= 0
    if rep.any():
        ids, inv = np.unique(patch[rep], return_inverse=True)
        # Patches of one plane share a texture (a few motifs), so the wrong NN is often
        # the same motif nearby: locally coherent wrong matches.
        motifs = rng.normal(size=(max(3, len(ids) // 8), dim))
        base = motifs[rng.integers(0, len(motifs), len(ids))]
        d[rep] = base[inv] + repeat_sigma * rng.normal(size=(rep.sum(), dim))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def generate_pair(rng: np.random.Generator, cfg: SyntheticConfig = SyntheticConfig()) -> PairRecord:
    """One synthetic pair as a :class:`PairRecord` (N <= ``cfg.max_keypoints``)."""
    while True:
        rec = _try_generate(rng, cfg)
        if rec is not None:
            return rec


def _try_generate(rng, cfg):
    w = int(rng.integers(480, 1400))
    h = int(w * rng.uniform(0.5, 1.0))
    if rng.random() < 0.2:
        w, h = h, w
    K1 = random_intrinsics(rng, w, h, cfg.focal_range)
    K2 = K1.copy() if rng.random() < 0.5 else random_intrinsics(rng, w, h, cfg.focal_range)
    n_pts = int(rng.integers(2500, 6000))
    X, patch = _scene_points(rng, K1, w, h, n_pts, cfg)

    # Camera 2: centre displaced in any direction, looking back at the scene.
    target = np.median(X, 0) + rng.normal(0, 0.15, 3)
    depth = np.median(X[:, 2])
    baseline = depth * np.exp(rng.uniform(np.log(0.03), np.log(0.8)))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    C2 = baseline * direction
    R2 = look_at_rotation(C2, target, np.array([0, -1.0, 0]))
    # Known quirk of data version 1, kept so that cached datasets rebuild identically:
    # with this up vector the look-at camera is rolled ~180 deg relative to camera 1
    # (x_cam = K[R|t] with image y pointing down), so most pairs are "upside down" and
    # the full_roll_prob pairs are uniform. Training randomises both cameras' roll
    # anyway (TrainConfig.rotate_in_plane), which makes the base roll irrelevant there.
    roll = rng.uniform(-np.pi, np.pi) if rng.random() < cfg.full_roll_prob else rng.normal(0, 0.15)
    R2 = roll_rotation(roll) @ R2
    t2 = -R2 @ C2
    # Reject cameras turned too far from camera 1 (rotation angle excluding roll).
    view_angle = np.degrees(np.arccos(np.clip(R2[2, 2], -1, 1)))
    if view_angle > cfg.max_view_angle_deg:
        return None

    x1h = X @ K1.T
    X2 = X @ R2.T + t2
    x2h = X2 @ K2.T
    with np.errstate(divide="ignore", invalid="ignore"):
        p1 = x1h[:, :2] / x1h[:, 2:]
        p2 = x2h[:, :2] / x2h[:, 2:]
    in1 = (X[:, 2] > 0.05) & (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
    in2 = (X2[:, 2] > 0.05) & (p2[:, 0] >= 0) & (p2[:, 0] < w) & (p2[:, 1] >= 0) & (p2[:, 1] < h)
    both = in1 & in2
    if both.sum() < 30:
        return None

    # Difficulty knobs, sampled per pair: detection repeatability, descriptor noise.
    repeat = rng.uniform(0.3, 0.95)
    det1 = in1 & (rng.random(n_pts) < np.where(both, repeat, 0.8))
    det2 = in2 & (rng.random(n_pts) < np.where(both, repeat, 0.8))
    sigma = rng.uniform(0.1, 1.0) * (1 + view_angle / 90.0)
    repeat_sigma = rng.uniform(0.1, 0.6)
    dim = cfg.descriptor_dim
    base = _descriptors(rng, patch, dim, repeat_sigma)

    noise_px = rng.uniform(*cfg.keypoint_noise_px)
    junk_frac = rng.uniform(0.0, 0.5)

    def view(det, proj, scale):
        idx = np.flatnonzero(det)
        kp = proj[idx] + rng.normal(0, noise_px, (len(idx), 2))
        d = base[idx] + scale * rng.normal(size=(len(idx), dim)) / np.sqrt(dim)
        n_junk = int(junk_frac * len(idx))
        jk = np.stack([rng.uniform(0, w, n_junk), rng.uniform(0, h, n_junk)], 1)
        jd = rng.normal(size=(n_junk, dim))
        if n_junk and (patch >= 0).any():
            # some junk keypoints look like the repeated texture
            reps = base[rng.choice(np.flatnonzero(patch >= 0), n_junk)]
            mix = rng.random(n_junk) < 0.5
            jd[mix] = reps[mix] + rng.normal(size=(mix.sum(), dim))
        jd /= np.linalg.norm(jd, axis=1, keepdims=True)
        ids = np.concatenate([idx, np.full(n_junk, -1)])
        kp = np.concatenate([kp, jk])
        d = np.concatenate([d, jd])
        # strongest max_keypoints: random order stands in for the detector response
        keep = rng.permutation(len(ids))[: cfg.max_keypoints]
        return kp[keep], d[keep].astype(np.float32), ids[keep]

    kp1, d1, ids1 = view(det1, p1, sigma)
    kp2, d2, ids2 = view(det2, p2, sigma)
    if len(kp1) < 50 or len(kp2) < 50:
        return None
    m = match_nearest_neighbour(d1, d2)
    ratio = m.ratio
    corr = np.concatenate([normalize_keypoints(kp1[m.idx1], K1), normalize_keypoints(kp2[m.idx2], K2)], 1)
    true_match = (ids1[m.idx1] >= 0) & (ids1[m.idx1] == ids2[m.idx2])
    side = np.stack([ratio, m.mutual.astype(np.float32)], 1)
    R, t = R2, t2
    rec = make_record(
        corr,
        side,
        R,
        t,
        K1,
        K2,
        true_match=true_match,
        source="synthetic",
        meta={"width": w, "height": h, "view_angle": float(view_angle), "roll_deg": float(np.degrees(roll))},
    )
    return rec
