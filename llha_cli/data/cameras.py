"""Camera primitives of the data sources (synthetic and rendered pairs): a look-at
rotation, a roll about the optical axis, random intrinsics."""

from __future__ import annotations

import numpy as np


def look_at_rotation(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World-to-camera rotation of a camera at ``center`` looking at ``target``."""
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(np.array([1.0, 0, 0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def roll_rotation(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (radians) about the optical axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def random_intrinsics(rng: np.random.Generator, w: int, h: int, focal_range: tuple[float, float]) -> np.ndarray:
    """A random pinhole K for a ``w`` x ``h`` image: focal length log-uniform in
    ``focal_range`` x ``w``, slight aspect and principal-point jitter."""
    f = w * np.exp(rng.uniform(np.log(focal_range[0]), np.log(focal_range[1])))
    fy = f * rng.uniform(0.98, 1.02)
    cx = w / 2 + rng.uniform(-0.04, 0.04) * w
    cy = h / 2 + rng.uniform(-0.04, 0.04) * h
    return np.array([[f, 0, cx], [0, fy, cy], [0, 0, 1.0]])
