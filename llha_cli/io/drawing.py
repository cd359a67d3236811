"""The match figure of ``llha match --draw``: the two photos side by side under a header
(names, counts, rotation, a colour bar; no timings, so the same result draws the same
file), thin anti-aliased match lines coloured by the network's score, keypoint dots,
optionally the rejected matches in faint red and a few epipolar lines."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_write_bytes
from ..defaults import DEFAULT_MAX_LINES, FIGURE_SUFFIXES

MAX_DRAWING_WIDTH = 2000
REJECTED_COLOUR = (60, 60, 235)  # BGR
KEYPOINT_COLOUR = (235, 235, 235)
HEADER_BG = (32, 32, 32)
SCORE_RANGE = (-2.0, 6.0)  # logits mapped onto the colour bar (clipped)


def score_colours(scores: np.ndarray) -> np.ndarray:
    """Network logits -> BGR colours, red (low) through yellow to green (high): M -> M x 3 uint8."""
    lo, hi = SCORE_RANGE
    u = np.clip((np.asarray(scores, np.float64) - lo) / (hi - lo), 0, 1)
    return _hues_to_bgr(u * 60, saturation=230)  # OpenCV hue 0-60 is 0-120 degrees: red, yellow, green


def _hues_to_bgr(hues: np.ndarray, saturation: int = 255) -> np.ndarray:
    """OpenCV hues (0-180), full value -> M x 3 uint8 BGR."""
    hues = np.asarray(hues, np.float64)
    hsv = np.stack([hues, np.full_like(hues, saturation), np.full_like(hues, 255)], 1)[None].astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0]


def draw_result(
    result,
    image1,
    image2,
    draw_rejected: bool = False,
    max_lines: int = DEFAULT_MAX_LINES,
    epipolar: int = 0,
    max_width: int = MAX_DRAWING_WIDTH,
) -> np.ndarray:
    """The figure of a :class:`~llha_cli.pipeline.MatchResult` and the two
    :class:`~llha_cli.images.LoadedImage` it came from (possibly downscaled).

    ``max_lines``: at most this many inlier lines (and as many rejected ones), a fixed
    random subset when there are more; ``epipolar``: draw that many epipolar lines of
    inliers (in both images, F in undistorted pixels; lens distortion is not drawn).
    Returns H x W x 3 uint8 BGR, at most ``max_width`` wide."""
    canvas, to1, to2 = _side_by_side(image1.color, image2.color, result.image_size1, result.image_size2, max_width)
    m = result.matches
    p1 = to1(np.asarray(result.keypoints1, np.float64)[m[:, 0]])
    p2 = to2(np.asarray(result.keypoints2, np.float64)[m[:, 1]])
    inl = np.asarray(result.inliers, bool)
    rng = np.random.default_rng(0)
    shift = 4

    def q(p):
        return np.round(p * (1 << shift)).astype(np.int32)

    def subset(idx):
        return idx if len(idx) <= max_lines else np.sort(rng.choice(idx, max_lines, replace=False))

    for k in (to1(np.asarray(result.keypoints1, np.float64)), to2(np.asarray(result.keypoints2, np.float64))):
        for x, y in q(k):
            cv2.circle(canvas, (int(x), int(y)), 1 << shift, KEYPOINT_COLOUR, -1, cv2.LINE_AA, shift)
    rejected = subset(np.flatnonzero(~inl)) if draw_rejected else np.zeros(0, int)
    if len(rejected):
        overlay = canvas.copy()
        for a, b in zip(q(p1[rejected]), q(p2[rejected])):
            cv2.line(overlay, tuple(map(int, a)), tuple(map(int, b)), REJECTED_COLOUR, 1, cv2.LINE_AA, shift)
        canvas = cv2.addWeighted(overlay, 0.35, canvas, 0.65, 0)
    shown = subset(np.flatnonzero(inl))
    colours = score_colours(result.scores[shown])
    for a, b, c in zip(q(p1[shown]), q(p2[shown]), colours):
        c = tuple(int(v) for v in c)
        cv2.line(canvas, tuple(map(int, a)), tuple(map(int, b)), c, 1, cv2.LINE_AA, shift)
        for e in (a, b):
            cv2.circle(canvas, tuple(map(int, e)), 2 << shift, c, -1, cv2.LINE_AA, shift)
    if epipolar:
        _epipolar_lines(canvas, result, np.flatnonzero(inl), epipolar, to1, to2)
    header = _header(result, canvas.shape[1], len(shown), len(rejected))
    return np.concatenate([header, canvas], 0)


def _side_by_side(color1, color2, size1, size2, max_width):
    """Both photos at one height, shrunk to ``max_width``; returns the canvas and the maps
    from each image's original pixels to canvas pixels."""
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
        canvas = cv2.resize(
            canvas,
            (round(canvas.shape[1] * shrink), max(1, round(canvas.shape[0] * shrink))),
            interpolation=cv2.INTER_AREA,
        )
    offset = imgs[0].shape[1] * shrink

    def mapper(s, dx):
        return lambda k: (np.asarray(k, np.float64) + 0.5) * np.asarray(s) * shrink - 0.5 + [dx, 0]

    return np.ascontiguousarray(canvas), mapper(scales[0], 0.0), mapper(scales[1], offset)


def _epipolar_lines(canvas, result, inliers, count, to1, to2) -> None:
    """``count`` inliers spread over the set: the epipolar line of each in the other image."""
    if not len(inliers):
        return
    pick = inliers[np.linspace(0, len(inliers) - 1, min(count, len(inliers))).round().astype(int)]
    F = np.asarray(result.F, np.float64)
    w1, h1 = result.image_size1
    w2, h2 = result.image_size2
    x1 = np.c_[np.asarray(result.keypoints1, np.float64)[result.matches[pick, 0]], np.ones(len(pick))]
    x2 = np.c_[np.asarray(result.keypoints2, np.float64)[result.matches[pick, 1]], np.ones(len(pick))]
    colours = _hues_to_bgr(np.linspace(0, 170, len(pick), endpoint=False))
    for line, w, h, to in ((x1 @ F.T, w2, h2, to2), (x2 @ F, w1, h1, to1)):  # l2 = F x1, l1 = F^T x2
        for (a, b, c), colour in zip(line, colours):
            ends = _clip_line(a, b, c, w, h)
            if ends is not None:
                e = np.round(to(ends)).astype(int)
                cv2.line(
                    canvas, tuple(map(int, e[0])), tuple(map(int, e[1])), tuple(int(v) for v in colour), 1, cv2.LINE_AA
                )


def _clip_line(a: float, b: float, c: float, w: int, h: int) -> np.ndarray | None:
    """End points (2 x 2) of the line ``a x + b y + c = 0`` inside a w x h image, or None."""
    pts = []
    if abs(b) > 1e-12:
        pts += [(x, -(a * x + c) / b) for x in (0.0, w - 1.0)]
    if abs(a) > 1e-12:
        pts += [(-(b * y + c) / a, y) for y in (0.0, h - 1.0)]
    inside = []
    for p in pts:  # a line through a corner meets two borders there: keep distinct points
        if (
            -0.5 <= p[0] <= w - 0.5
            and -0.5 <= p[1] <= h - 0.5
            and all(np.hypot(*np.subtract(p, q)) > 1e-6 for q in inside)
        ):
            inside.append(p)
    return np.array(inside[:2]) if len(inside) >= 2 else None


def _header(result, width: int, shown: int, rejected_shown: int) -> np.ndarray:
    """Two text lines and a colour bar on a dark band."""
    scale = max(0.45, min(0.8, width / 2000))
    font, line_h = cv2.FONT_HERSHEY_SIMPLEX, int(28 * scale / 0.6)
    band = np.zeros((2 * line_h + 12, width, 3), np.uint8)
    band[:] = HEADER_BG
    c = result.counts()
    geo = result.geometry
    first = (
        f"{result.name1.split('/')[-1]} -> {result.name2.split('/')[-1]}   {c['matches']} matches, "
        f"{c['network_inliers']} kept by the network, {c['inliers']} inliers ({100 * c['inlier_ratio']:.0f}%)"
    )
    if shown < c["inliers"]:
        first += f", {shown} drawn"
    if rejected_shown:
        first += f", {rejected_shown} rejected drawn (red)"
    second = f"R {result.rotation_angle_deg:.1f} deg, pose {result.pose_method}"
    if geo is not None:
        second += f", {geo.config}, triangulation angle {geo.median_triangulation_angle_deg:.1f} deg"
    for i, text in enumerate((first, second)):
        cv2.putText(
            band, text, (8, 6 + line_h * (i + 1) - int(8 * scale)), font, scale, (240, 240, 240), 1, cv2.LINE_AA
        )
    # colour bar: score (logit) low -> high, right-aligned on whichever line leaves room
    bar_w, bar_h = int(160 * scale / 0.6), int(12 * scale / 0.6)
    x0 = width - bar_w - 10
    label = "score"
    (tw, _), _ = cv2.getTextSize(label, font, scale * 0.8, 1)
    free = [i for i, text in enumerate((first, second)) if x0 - tw - 16 > cv2.getTextSize(text, font, scale, 1)[0][0]]
    if free:
        y0 = 10 + line_h * free[0] - (0 if free[0] == 0 else 4)
        grad = score_colours(np.linspace(*SCORE_RANGE, bar_w))
        band[y0 : y0 + bar_h, x0 : x0 + bar_w] = grad[None]
        cv2.putText(band, label, (x0 - tw - 8, y0 + bar_h - 1), font, scale * 0.8, (240, 240, 240), 1, cv2.LINE_AA)
        for text, x in ((f"{SCORE_RANGE[0]:g}", x0), (f"{SCORE_RANGE[1]:g}", x0 + bar_w - 14)):
            cv2.putText(
                band, text, (x, y0 + bar_h + int(16 * scale / 0.6)), font, scale * 0.7, (200, 200, 200), 1, cv2.LINE_AA
            )
    return band


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write a figure atomically, PNG or JPEG (quality 90) by the file's suffix."""
    suffix = Path(path).suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        raise ValueError(f"{path}: figures are written as {', '.join(FIGURE_SUFFIXES)}")
    params = [cv2.IMWRITE_JPEG_QUALITY, 90] if suffix != ".png" else []
    ok, buf = cv2.imencode(suffix, image, params)
    if not ok:
        raise OSError(f"{path}: {suffix[1:].upper()} encoding failed")
    return atomic_write_bytes(path, buf.tobytes())
