"""Pairs with ground-truth pose in the ``pairs.jsonl`` format, turned into records.

One JSON object per line: ``image1``, ``image2`` (paths relative to the file), ``K1``,
``K2`` (3 x 3), ``R`` (3 x 3), ``t`` (3) with ``x2 ~ K2 (R X1 + t)``. SIFT features
are cached per image (``.npz`` in a cache folder) so reruns are fast.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import validate_K
from ..feature_cache import FeatureCache
from ..features import match_nearest_neighbour, side_information
from ..geometry import normalize_keypoints
from .records import PairRecord, make_record


@dataclass
class GTPair:
    image1: Path
    image2: Path
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    t: np.ndarray
    extra: dict
    where: str = ""  # "file:line" it was read from

    def missing_image(self) -> str | None:
        """``where: image: image not found`` for the first of its images that is not a file, else None."""
        for im in (self.image1, self.image2):
            if not im.is_file():
                return f"{self.where}: {im}: image not found"
        return None


ROTATION_TOLERANCE = 1e-3  # |R^T R - I| of a ground-truth rotation stored with a few digits


def gt_pair_problem(K1: np.ndarray, K2: np.ndarray, R: np.ndarray, t: np.ndarray) -> str | None:
    """Why a ground-truth pose with these intrinsics cannot be evaluated against, or None:
    intrinsics as :func:`~llha_cli.camera.validate_K` checks them, ``R`` a rotation, ``t``
    finite and non-zero (the translation direction is measured)."""
    for name, K in (("K1", K1), ("K2", K2)):
        try:
            validate_K(K, name)
        except ValueError as e:
            return str(e)
    if not np.all(np.isfinite(R)) or np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        return "R is not a rotation matrix (orthonormal, determinant +1)"
    if not np.all(np.isfinite(t)) or np.linalg.norm(t) < 1e-12:
        return "t is not a translation direction (non-finite or zero: the pose error measures its direction)"
    return None


def read_pairs_jsonl(path: str | Path) -> list[GTPair]:
    """Parse a pairs file; raises ``ValueError`` naming the file and line on bad input."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: pairs file not found")
    out = []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start}); a pairs file is JSON lines") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            d = json.loads(line)
            K1 = np.asarray(d["K1"], float).reshape(3, 3)
            K2 = np.asarray(d.get("K2", d["K1"]), float).reshape(3, 3)
            R = np.asarray(d["R"], float).reshape(3, 3)
            t = np.asarray(d["t"], float).reshape(3)
            im1, im2 = path.parent / d["image1"], path.parent / d["image2"]
        except (json.JSONDecodeError, KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}:{lineno}: bad pair line ({type(e).__name__}: {e})") from None
        problem = gt_pair_problem(K1, K2, R, t)
        if problem:
            raise ValueError(f"{path}:{lineno}: {problem}")
        extra = {k: v for k, v in d.items() if k not in ("image1", "image2", "K1", "K2", "R", "t")}
        out.append(GTPair(im1, im2, K1, K2, R, t, extra, f"{path}:{lineno}"))
    if not out:
        raise ValueError(f"{path}: no pairs in file")
    return out


def record_from_gt_pair(pair: GTPair, cache: FeatureCache, source: str = "") -> PairRecord:
    """SIFT + NN on a GT pair, labelled with its true pose."""
    f1, f2 = cache.get(pair.image1), cache.get(pair.image2)
    t0 = time.perf_counter()
    m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    match_s = time.perf_counter() - t0
    corr = np.concatenate(
        [normalize_keypoints(f1.keypoints[m.idx1], pair.K1), normalize_keypoints(f2.keypoints[m.idx2], pair.K2)], 1
    ).reshape(-1, 4)
    meta = {
        "image1": str(pair.image1),
        "image2": str(pair.image2),
        "match_s": match_s,
        "sift_s": sum(cache.sift_seconds.get(str(p), float("nan")) for p in (pair.image1, pair.image2)),
    }
    return make_record(
        corr,
        side_information(m, f1.scale_angle, f2.scale_angle),
        pair.R,
        pair.t,
        pair.K1,
        pair.K2,
        source=source,
        meta=meta,
    )
