"""SIFT keypoints and nearest-neighbour matching (spec section 6 protocol)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Features:
    """Keypoints of one image. ``keypoints``: N x 2 pixels (x, y); ``descriptors``: N x 128."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray  # N: detector response
    image_size: tuple[int, int]  # (width, height)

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


def detect_sift(gray: np.ndarray, max_keypoints: int = 2000, contrast_threshold: float = 1e-5) -> Features:
    """OpenCV SIFT on an 8-bit grey image, strongest ``max_keypoints`` kept.

    Deterministic: keypoints are sorted by response (ties by position)."""
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError("detect_sift expects an 8-bit single-channel image")
    sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(gray, None)
    h, w = gray.shape
    if desc is None or len(kps) == 0:
        return Features(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), np.zeros(0, np.float32), (w, h))
    pts = np.array([k.pt for k in kps], np.float32)
    resp = np.array([k.response for k in kps], np.float32)
    order = np.lexsort((pts[:, 1], pts[:, 0], -resp))[:max_keypoints]
    return Features(pts[order], desc[order].astype(np.float32), resp[order], (w, h))


def match_nearest_neighbour(desc1: np.ndarray, desc2: np.ndarray) -> Matches:
    """Brute-force L2 nearest neighbour of every descriptor of image 1 in image 2,
    no filtering; keeps the ratio score and the mutual flag as side information."""
    n1, n2 = len(desc1), len(desc2)
    if n1 == 0 or n2 == 0:
        e = np.zeros(0, np.int64)
        return Matches(e, e.copy(), np.zeros(0, np.float32), np.zeros(0, bool))
    # Squared distances by the expansion |a|^2 + |b|^2 - 2ab, one matrix product. It runs
    # in torch, not numpy: numpy's OpenBLAS threads busy-wait after a product and slowed
    # the network forward that follows from about 30 to 100 ms on 2 cores.
    import torch

    with torch.inference_mode():
        d1 = torch.from_numpy(np.ascontiguousarray(desc1, np.float32))
        d2 = torch.from_numpy(np.ascontiguousarray(desc2, np.float32))
        sq = (d1 * d1).sum(1)[:, None] + (d2 * d2).sum(1)[None] - 2.0 * (d1 @ d2.T)
        sq.clamp_(min=0)
        rows = torch.arange(n1)
        back = sq.argmin(0)  # nearest image-1 descriptor of each image-2 one
        nn = sq.argmin(1)
        best = sq[rows, nn].clone()
        if n2 >= 2:
            sq[rows, nn] = float("inf")
            second = sq.min(1).values
            ratio = best.sqrt() / second.sqrt().clamp(min=1e-12)
        else:
            ratio = torch.ones(n1)
        mutual = back[nn] == rows
    nn, ratio, mutual = nn.numpy(), ratio.numpy(), mutual.numpy()
    return Matches(np.arange(n1, dtype=np.int64), nn.astype(np.int64), ratio.astype(np.float32), mutual)


RATIO_TEST_THRESHOLD = 0.8


def ratio_test(ratio: np.ndarray, threshold: float = RATIO_TEST_THRESHOLD) -> np.ndarray:
    """Boolean mask of the matches passing Lowe's ratio test. ``ratio``: M nearest /
    second-nearest distance ratios (:attr:`Matches.ratio`, or column 0 of the side
    information)."""
    return np.asarray(ratio) < threshold
