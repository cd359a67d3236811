"""Hand-held camera degradations of real photos, for the sfm data source (``llha data build
--source sfm --degrade handheld``).

The development kitchen (hand-held Kinect frames, 640 x 480, motion blur, noise) is where
the network loses to the ratio test, and the photo collections it trains on are mostly
sharp, large stills. Each image is degraded once, the same way in every pair it is in (one
frame, one blur), seeded by its scene, its file name and the build's seed: downscaled to a
long side of 480-800 px, motion blur along a random direction, an exposure error, sensor
noise and JPEG re-encoding. The SfM poses label the pairs unchanged; the records' pixel
thresholds are at the degraded resolution (see :func:`~llha_cli.data.sfm.record_from_sfm_pair`)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class HandheldDegradation:
    """Ranges the degradation draws from, uniformly unless noted."""

    long_side: tuple[int, int] = (480, 800)  # px after downscaling (never upscaled)
    motion_blur_prob: float = 0.5
    motion_blur_px: tuple[float, float] = (2.0, 6.0)  # length of the blur streak at the output size
    defocus_sigma: tuple[float, float] = (0.3, 0.8)  # px, always (optics, the downscale's softness)
    exposure: tuple[float, float] = (0.6, 1.5)  # gain, log-uniform
    noise_sigma: tuple[float, float] = (1.0, 5.0)  # grey levels
    jpeg_quality: tuple[int, int] = (50, 92)


def image_rng(path: str | Path, seed: int) -> np.random.Generator:
    """A generator that depends only on the image's file name, the name of the scene folder
    above its ``images/`` folder, and ``seed`` (not on where the scenes are, nor on the order
    images are visited)."""
    p = Path(path)
    digest = hashlib.sha1(f"{p.parent.parent.name}/{p.name}|{seed}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def motion_blur_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """A normalised line kernel (odd K x K, K >= 3) of the given length and direction."""
    k = max(3, int(np.ceil(length_px)) | 1)
    kernel = np.zeros((k, k), np.float32)
    c = (k - 1) / 2
    dx, dy = np.cos(angle_rad) * (length_px - 1) / 2, np.sin(angle_rad) * (length_px - 1) / 2
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1, cv2.LINE_AA)
    return kernel / max(float(kernel.sum()), 1e-6)


def degrade_handheld(
    gray: np.ndarray, path: str | Path, seed: int = 0, cfg: HandheldDegradation = HandheldDegradation()
) -> np.ndarray:
    """(H, W) uint8 -> (h, w) uint8 with ``h / H == w / W`` up to rounding; deterministic
    for an image (:func:`image_rng`) and ``seed``."""
    rng = image_rng(path, seed)
    h, w = gray.shape
    target = rng.uniform(*cfg.long_side)
    s = min(1.0, target / max(h, w))
    img = gray
    if s < 1.0:
        img = cv2.resize(gray, (max(8, round(w * s)), max(8, round(h * s))), interpolation=cv2.INTER_AREA)
    x = img.astype(np.float32)
    if rng.random() < cfg.motion_blur_prob:
        kernel = motion_blur_kernel(rng.uniform(*cfg.motion_blur_px), rng.uniform(0, np.pi))
        x = cv2.filter2D(x, -1, kernel, borderType=cv2.BORDER_REFLECT)
    x = cv2.GaussianBlur(x, (0, 0), rng.uniform(*cfg.defocus_sigma))
    x = x * np.float32(np.exp(rng.uniform(*np.log(cfg.exposure))))
    x = x + rng.standard_normal(x.shape, dtype=np.float32) * np.float32(rng.uniform(*cfg.noise_sigma))
    out = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    return reencode_jpeg(out, int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)))


def reencode_jpeg(gray: np.ndarray, quality: int) -> np.ndarray:
    """A uint8 grey image through JPEG at ``quality`` and back (the input if encoding fails)."""
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if ok else gray


# defaults.DEGRADATIONS other than "none": (gray, path, seed) -> gray, and the ranges it draws from
DEGRADE_IMAGE = {"handheld": (degrade_handheld, HandheldDegradation())}


def degradation_id(name: str, seed: int) -> str:
    """What a degraded copy depends on besides its image (for cache keys): the degradation,
    its ranges and the seed."""
    _, cfg = DEGRADE_IMAGE[name]
    return f"{name}:{seed}:{hashlib.sha1(repr(cfg).encode()).hexdigest()[:12]}"
