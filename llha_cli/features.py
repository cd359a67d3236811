"""SIFT keypoints and nearest-neighbour matching (spec section 6 protocol)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .defaults import (
    CANDIDATE_RATIO,
    CANDIDATE_RULES,
    DEFAULT_MAX_KEYPOINTS,
    DEFAULT_SIFT_CONTRAST,
    DESCRIPTOR_KINDS,
    OPENCV_SIFT_OFFSET_PX,
)
from .threads import single_threaded


@dataclass
class Features:
    """Keypoints of one image. ``keypoints``: N x 2 pixels (x, y); ``descriptors``: N x 128;
    ``scale_angle``: N x 2, each keypoint's SIFT size (pixels) and orientation (degrees), or
    None where the source kept only positions (features cached before 0.18)."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray  # N: detector response
    image_size: tuple[int, int]  # (width, height)
    scale_angle: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.keypoints)


@dataclass
class Matches:
    """Nearest-neighbour matches from image 1 into image 2.

    ``idx1``, ``idx2``: M indices; ``ratio``: M distance ratio nearest / second nearest
    (lower is more distinctive); ``mutual``: M bool, image 2's nearest neighbour is also
    the image-1 keypoint.
    """

    idx1: np.ndarray
    idx2: np.ndarray
    ratio: np.ndarray
    mutual: np.ndarray

    def __len__(self) -> int:
        return len(self.idx1)

    def side_info(self) -> np.ndarray:
        """M x 2 float32: (ratio, mutual) as the network's side channels."""
        return np.stack([self.ratio, self.mutual.astype(np.float32)], 1).astype(np.float32)

    def subset(self, keep: np.ndarray) -> "Matches":
        """The matches where ``keep`` (M bool) is set, in order."""
        return Matches(self.idx1[keep], self.idx2[keep], self.ratio[keep], self.mutual[keep])


FRAME_TURN_COLUMNS = (3, 4)  # cos, sin of the orientation change in side_information's M x 5
SCALE_RATIO_CLIP = 4.0  # |log2| of a match's scale ratio fed to the network (16x: beyond SIFT's usual octaves)


def keypoint_frame_change(scale_angle1: np.ndarray, scale_angle2: np.ndarray) -> np.ndarray:
    """M x 3 float32: how each match's keypoint frame changes from image 1 to image 2,
    ``(log2 scale ratio, cos, sin of the orientation change)``. ``scale_angle1``,
    ``scale_angle2``: M x 2 (size in pixels, orientation in degrees) of the matched keypoints,
    row for row. True matches of one scene change alike; outliers change at random."""
    s1, s2 = np.maximum(scale_angle1[:, 0], 1e-6), np.maximum(scale_angle2[:, 0], 1e-6)
    log_ratio = np.clip(np.log2(s2 / s1), -SCALE_RATIO_CLIP, SCALE_RATIO_CLIP)
    turn = np.radians(scale_angle2[:, 1].astype(np.float64) - scale_angle1[:, 1])
    return np.stack([log_ratio, np.cos(turn), np.sin(turn)], 1).astype(np.float32)


def side_information(matches: Matches, scale_angle1=None, scale_angle2=None, prior=None) -> np.ndarray:
    """The network's side channels of ``matches``: M x 2 (ratio, mutual), and with both
    images' ``scale_angle`` (N1 x 2, N2 x 2, as in :class:`Features`) M x 5, the frame
    change (:func:`keypoint_frame_change`) after them; with ``prior`` (M, the prior pose's
    residual, :func:`llha_cli.prior_pose.prior_residual`) too, M x 6. A model reads the first
    ``config.side_channels`` columns, so every checkpoint takes the wider array."""
    side = matches.side_info()
    if scale_angle1 is None or scale_angle2 is None:
        if prior is not None:
            raise ValueError("the prior pose's column follows the keypoint frame change: pass the scale_angle arrays")
        return side
    frames = keypoint_frame_change(scale_angle1[matches.idx1], scale_angle2[matches.idx2])
    parts = [side, frames] + ([np.asarray(prior, np.float32).reshape(-1, 1)] if prior is not None else [])
    return np.concatenate(parts, 1)


def candidate_mask(ratio: np.ndarray, mutual: np.ndarray, rule: str = "all") -> np.ndarray:
    """M bool: the matches ``rule`` (:data:`~llha_cli.defaults.CANDIDATE_RULES`) hands to the
    network: ``all``, or ``mutual-or-ratio`` (mutual nearest neighbours, and those with a ratio
    below :data:`~llha_cli.defaults.CANDIDATE_RATIO`). ``ratio``, ``mutual``: M, as in
    :class:`Matches` (or columns 0 and 1 of the side information)."""
    if rule == "all":
        return np.ones(len(ratio), bool)
    if rule == "mutual-or-ratio":
        return np.asarray(mutual, bool) | (np.asarray(ratio) < CANDIDATE_RATIO)
    raise ValueError(f"candidate rule {rule!r}: choose from {', '.join(CANDIDATE_RULES)}")


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise, then the square root. N x 128."""
    d = descriptors / np.maximum(np.abs(descriptors).sum(1, keepdims=True), 1e-12)
    return np.sqrt(d).astype(np.float32)


def describe(descriptors: np.ndarray, kind: str = "sift") -> np.ndarray:
    """SIFT descriptors (N x 128) as ``kind`` (:data:`~llha_cli.defaults.DESCRIPTOR_KINDS`)
    describes them."""
    if kind == "sift":
        return descriptors
    if kind == "rootsift":
        return root_sift(descriptors)
    raise ValueError(f"descriptors {kind!r}: choose from {', '.join(DESCRIPTOR_KINDS)}")


def descriptor_bytes(descriptors: np.ndarray, kind: str = "sift") -> np.ndarray:
    """``describe``'s descriptors (N x 128) as the uint8 COLMAP stores: SIFT rounded, RootSIFT
    (values in [0, 1]) scaled by 512 first, as COLMAP scales its own L1-root descriptors."""
    scale = {"sift": 1.0, "rootsift": 512.0}[kind]
    return np.clip(np.round(np.asarray(descriptors, np.float32) * np.float32(scale)), 0, 255).astype(np.uint8)


def detect_sift(
    gray: np.ndarray,
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
) -> Features:
    """OpenCV SIFT on an 8-bit grey image, strongest ``max_keypoints`` kept; keypoints
    below ``contrast_threshold`` (OpenCV's ``contrastThreshold``) are not detected.
    Keypoints in pixels with pixel centres at integers: OpenCV's positions less its upscale
    offset (:data:`~llha_cli.defaults.OPENCV_SIFT_OFFSET_PX`).

    Deterministic: keypoints are sorted by response (ties by position)."""
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError("detect_sift expects an 8-bit single-channel image")
    sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(gray, None)
    h, w = gray.shape
    if desc is None or len(kps) == 0:
        empty = np.zeros((0, 2), np.float32)
        return Features(empty, np.zeros((0, 128), np.float32), np.zeros(0, np.float32), (w, h), empty.copy())
    fields = np.array([(*k.pt, k.response, k.size, k.angle) for k in kps], np.float32)  # one pass over the list
    pts, resp, scale_angle = fields[:, :2], fields[:, 2], fields[:, 3:]
    order = np.lexsort((pts[:, 1], pts[:, 0], -resp))[:max_keypoints]
    kpts = pts[order] - np.float32(OPENCV_SIFT_OFFSET_PX)
    return Features(kpts, desc[order].astype(np.float32), resp[order], (w, h), scale_angle[order])


MATCH_BLOCK_ROWS = 512  # rows of the distance matrix per block (512 x N2 float32: cache-sized; 8000 x 8000
# took 457 ms at 512 rows against 597 ms at 2048, one thread)
MATCH_THREADS = 2


def _match_block(a2: np.ndarray, sq1: np.ndarray, d2: np.ndarray, sq2: np.ndarray):
    """One block of rows: nearest / second-nearest squared distance and index of each row,
    and the nearest row (and its squared distance) of each column. ``a2``: the block's
    descriptors times -2; ``sq1``, ``sq2``: squared norms. In place after the product:
    each pass over the block reads and writes all of it."""
    sq = a2 @ d2.T  # -2 a.b
    sq += sq1[:, None]  # |a|^2 - 2 a.b: the column minimum needs no |b|^2
    col_arg = sq.argmin(0)
    cols = np.arange(len(d2))
    col_best = sq[col_arg, cols] + sq2
    sq += sq2[None]  # the squared distance
    rows = np.arange(len(a2))
    nn = sq.argmin(1)
    best = sq[rows, nn]
    if len(d2) >= 2:
        sq[rows, nn] = np.inf
        second = sq.min(1)
    else:
        second = np.full(len(a2), np.inf, np.float32)
    return nn, np.maximum(best, 0), np.maximum(second, 0), col_arg, col_best


@single_threaded
def match_nearest_neighbour(desc1: np.ndarray, desc2: np.ndarray, threads: int = MATCH_THREADS) -> Matches:
    """Exact brute-force L2 nearest neighbour of every descriptor of image 1 in image 2,
    no filtering; keeps the ratio score and the mutual flag as side information.

    ``desc1``: N1 x D, ``desc2``: N2 x D. Squared distances come from one matrix product
    per block of rows (``|a|^2 + |b|^2 - 2ab``), at most :data:`MATCH_BLOCK_ROWS` rows a
    block, so memory stays bounded at large N; the blocks run on ``threads`` threads
    (numpy releases the GIL) and are combined in order, so the result does not depend
    on scheduling. Ties go to the lowest index, as ``argmin``."""
    n1, n2 = len(desc1), len(desc2)
    if n1 == 0 or n2 == 0:
        e = np.zeros(0, np.int64)
        return Matches(e, e.copy(), np.zeros(0, np.float32), np.zeros(0, bool))
    d1 = np.ascontiguousarray(desc1, np.float32)
    d2 = np.ascontiguousarray(desc2, np.float32)
    sq1 = (d1 * d1).sum(1)
    sq2 = (d2 * d2).sum(1)
    d1m2 = d1 * np.float32(-2.0)
    threads = max(1, int(threads))
    rows = MATCH_BLOCK_ROWS  # not from ``threads``: the same blocks, so the same result, with any thread count
    starts = range(0, n1, rows)
    if threads > 1 and len(starts) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(threads, len(starts)), thread_name_prefix="llha-nn") as pool:
            blocks = list(pool.map(lambda i0: _match_block(d1m2[i0 : i0 + rows], sq1[i0 : i0 + rows], d2, sq2), starts))
    else:
        blocks = [_match_block(d1m2[i0 : i0 + rows], sq1[i0 : i0 + rows], d2, sq2) for i0 in starts]
    nn = np.concatenate([b[0] for b in blocks])
    best = np.concatenate([b[1] for b in blocks])
    second = np.concatenate([b[2] for b in blocks])
    col_best = np.full(n2, np.inf, np.float32)
    col_arg = np.zeros(n2, np.int64)
    for i0, (_, _, _, ca, cb) in zip(starts, blocks):  # in order: the earliest row wins ties
        better = cb < col_best
        col_best[better], col_arg[better] = cb[better], ca[better] + i0
    ratio = np.sqrt(best) / np.maximum(np.sqrt(second), 1e-12) if n2 >= 2 else np.ones(n1, np.float32)
    mutual = col_arg[nn] == np.arange(n1)
    return Matches(np.arange(n1, dtype=np.int64), nn.astype(np.int64), ratio.astype(np.float32), mutual)


RATIO_TEST_THRESHOLD = 0.8


def ratio_test(ratio: np.ndarray, threshold: float = RATIO_TEST_THRESHOLD) -> np.ndarray:
    """Boolean mask of the matches passing Lowe's ratio test. ``ratio``: M nearest /
    second-nearest distance ratios (:attr:`Matches.ratio`, or column 0 of the side
    information)."""
    return np.asarray(ratio) < threshold
