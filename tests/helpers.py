"""Test-only helpers: random motions and multi-view renders with known cameras."""

from __future__ import annotations

import cv2
import numpy as np

from llha_cli.data.rendered import RenderConfig, TextureBank, _pose, _scene_boxes, _View


def synthetic_scene(seed, n=200, outliers=0):
    """``n`` exact normalised matches of a random scene (+ ``outliers`` uniform ones after
    them): ``(corr N x 4, R, t, K1, K2)``."""
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, 40)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    f1, f2 = rng.uniform(300, 1500, 2)
    K1 = np.array([[f1, 0, 320], [0, f1, 240], [0, 0, 1.0]])
    K2 = np.array([[f2, 0, 330], [0, f2, 250], [0, 0, 1.0]])
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(4, 10, n)]
    X2 = X @ R.T + t
    p1 = X[:, :2] / X[:, 2:]
    p2 = X2[:, :2] / X2[:, 2:]
    corr = np.c_[p1, p2]
    if outliers:
        corr = np.r_[corr, rng.uniform(-0.5, 0.5, (outliers, 4))]
    return corr, R, t, K1, K2


def random_rotation(rng: np.random.Generator, max_angle_deg: float = 180.0) -> np.ndarray:
    """A rotation about a uniformly random axis by an angle uniform in [0, max]."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0, max_angle_deg))
    return cv2.Rodrigues(axis * angle)[0]


def render_orbit(
    rng: np.random.Generator,
    textures: TextureBank,
    n_views: int,
    K: np.ndarray,
    size: tuple[int, int],
    radius: float = 7.0,
    arc_deg: float = 60.0,
    cfg: RenderConfig = RenderConfig(),
) -> tuple[list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """One "boxes" scene seen from ``n_views`` cameras on an arc of ``arc_deg`` around its
    centre, all looking at it: uint8 grey images (H x W) and their poses ``(R, t)``
    (``x_cam = R X + t``). A multi-view scene with known cameras, for testing SfM."""
    w, h = size
    quads, _, _ = _scene_boxes(rng, textures, cfg)
    images, poses = [], []
    for a in np.radians(np.linspace(0, arc_deg, n_views)):
        C = np.array([radius * np.sin(a), -1.5, -radius * np.cos(a)])
        R, t = _pose(C, np.array([0.0, -0.5, 0.0]), 0.0)
        img = _View(quads, R, t, K, w, h).render(quads, rng)
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        poses.append((R, t))
    return images, poses


def batch_documents(out) -> dict:
    """A batch output folder's result documents by file name, without their timings."""
    import json

    docs = {}
    for p in sorted(out.glob("*__*.json")):
        d = json.loads(p.read_text())
        d.pop("timings")
        docs[p.name] = d
    return docs


def batch_summary(out) -> list[dict]:
    """A batch output folder's summary lines, in order, without their timings."""
    import json

    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    for s in lines:
        s.pop("timing", None)
    return lines
