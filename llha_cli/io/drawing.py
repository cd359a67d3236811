"""The side-by-side match drawing of ``llha match --draw``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_write_bytes

MAX_DRAWING_WIDTH = 2000
INLIER_COLOUR = (0, 200, 0)  # BGR
REJECTED_COLOUR = (0, 0, 230)


def draw_matches(color1: np.ndarray, color2: np.ndarray, kpts1: np.ndarray, kpts2: np.ndarray,
                 matches: np.ndarray, inliers: np.ndarray, draw_rejected: bool = False,
                 max_width: int = MAX_DRAWING_WIDTH) -> np.ndarray:
    """Side-by-side drawing: inlier matches as green lines, rejected ones (optional) thin
    red, a legend with counts.

    ``color1``, ``color2``: H x W x 3 uint8 BGR (the images the keypoints refer to, at any
    scale: keypoints are in the original pixels given by the images' sizes below),
    ``kpts1``, ``kpts2``: N x 2 original pixels; ``matches``: M x 2; ``inliers``: M bool.
    Returns the canvas, H' x W' x 3 uint8, at most ``max_width`` wide.
    """
    h1, w1 = color1.shape[:2]
    h2, w2 = color2.shape[:2]
    return _draw(color1, color2, kpts1, kpts2, (w1, h1), (w2, h2), matches, inliers, draw_rejected, max_width)


def draw_result(result, image1, image2, draw_rejected: bool = False, max_width: int = MAX_DRAWING_WIDTH) -> np.ndarray:
    """:func:`draw_matches` for a :class:`~llha_cli.pipeline.MatchResult` and the two
    :class:`~llha_cli.images.LoadedImage` it came from (possibly downscaled)."""
    return _draw(image1.color, image2.color, result.keypoints1, result.keypoints2, result.image_size1,
                 result.image_size2, result.matches, result.inliers, draw_rejected, max_width)


def _draw(color1, color2, kpts1, kpts2, size1, size2, matches, inliers, draw_rejected, max_width) -> np.ndarray:
    # one common height for both images, then the whole canvas shrunk to max_width
    target_h = max(color1.shape[0], color2.shape[0])
    imgs, scales = [], []
    for img, (ow, oh) in ((color1, size1), (color2, size2)):
        s = target_h / img.shape[0]
        if s != 1:
            img = cv2.resize(img, (max(1, round(img.shape[1] * s)), target_h), interpolation=cv2.INTER_AREA)
        imgs.append(img)
        scales.append((img.shape[1] / ow, img.shape[0] / oh))
    canvas = np.concatenate(imgs, 1)
    shrink = min(1.0, max_width / canvas.shape[1])
    if shrink < 1:
        canvas = cv2.resize(canvas, (round(canvas.shape[1] * shrink), max(1, round(canvas.shape[0] * shrink))),
                            interpolation=cv2.INTER_AREA)
    canvas = np.ascontiguousarray(canvas)
    offset = imgs[0].shape[1] * shrink

    def to_canvas(k, s):
        return ((k + 0.5) * np.asarray(s) * shrink - 0.5)

    p1 = to_canvas(np.asarray(kpts1, np.float64)[matches[:, 0]], scales[0])
    p2 = to_canvas(np.asarray(kpts2, np.float64)[matches[:, 1]], scales[1])
    p2[:, 0] += offset
    inliers = np.asarray(inliers, bool)
    shift = 4  # sub-pixel line end points
    q1 = np.round(p1 * (1 << shift)).astype(np.int32)
    q2 = np.round(p2 * (1 << shift)).astype(np.int32)
    if draw_rejected and (~inliers).any():
        # half-transparent: the many rejected lines would otherwise hide the images
        overlay = canvas.copy()
        for a, b in zip(q1[~inliers], q2[~inliers]):
            cv2.line(overlay, tuple(map(int, a)), tuple(map(int, b)), REJECTED_COLOUR, 1, cv2.LINE_AA, shift)
        canvas = cv2.addWeighted(overlay, 0.5, canvas, 0.5, 0)
    thick = 2 if canvas.shape[1] >= 1200 else 1
    for a, b in zip(q1[inliers], q2[inliers]):
        cv2.line(canvas, tuple(map(int, a)), tuple(map(int, b)), INLIER_COLOUR, thick, cv2.LINE_AA, shift)
        cv2.circle(canvas, tuple(map(int, a)), 2 << shift, INLIER_COLOUR, 1, cv2.LINE_AA, shift)
        cv2.circle(canvas, tuple(map(int, b)), 2 << shift, INLIER_COLOUR, 1, cv2.LINE_AA, shift)
    lines = [(f"inliers: {int(inliers.sum())} / {len(matches)} matches", INLIER_COLOUR)]
    if draw_rejected:
        lines.append((f"rejected: {int((~inliers).sum())}", REJECTED_COLOUR))
    _legend(canvas, lines)
    return canvas


def _legend(canvas: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]]) -> None:
    scale = max(0.4, min(1.0, canvas.shape[1] / 1600))
    font, thickness = cv2.FONT_HERSHEY_SIMPLEX, 1
    sizes = [cv2.getTextSize(text, font, scale, thickness)[0] for text, _ in lines]
    line_h = max(h for _, h in sizes) + int(10 * scale)
    box_w = max(w for w, _ in sizes) + 16
    box_h = line_h * len(lines) + 12
    box_w, box_h = min(box_w, canvas.shape[1]), min(box_h, canvas.shape[0])
    roi = canvas[:box_h, :box_w]
    roi[:] = (roi * 0.35).astype(np.uint8)  # darkened backdrop keeps the text readable
    for i, (text, colour) in enumerate(lines):
        y = 4 + line_h * (i + 1) - int(6 * scale)
        cv2.putText(canvas, text, (8, y), font, scale, colour, thickness, cv2.LINE_AA)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())
