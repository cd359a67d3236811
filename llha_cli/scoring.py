"""Extracted images, scored matches and what every result reports of them: the types and helpers shared by
:mod:`llha_cli.pipeline` (relative pose) and :mod:`llha_cli.registration` (2D transforms),
below both so that neither imports the other's module to get them."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from .camera import Intrinsics
from .features import Matches, descriptor_bytes
from .images import LoadedImage
from .nn_index import CellIndex


@dataclass
class ImageFeatures:
    """SIFT features of one image.

    ``keypoints``: N x 2 float32 in original pixels; ``descriptors``: N x 128 float32;
    ``original_size`` / ``processed_size``: (width, height) before / after ``max_size``;
    ``default_intrinsics``: EXIF or prior intrinsics of this image; ``image``: the
    decoded image (for drawing) unless extraction was asked not to keep it;
    ``scale_angle``: N x 2 SIFT size (original pixels) and orientation (degrees);
    ``descriptor_kind``: what ``descriptors`` hold (``sift`` or ``rootsift``, :func:`~llha_cli.features.describe`).
    """

    name: str
    path: str | None
    keypoints: np.ndarray
    descriptors: np.ndarray
    original_size: tuple[int, int]
    processed_size: tuple[int, int]
    default_intrinsics: Intrinsics
    load_s: float
    sift_s: float
    image: LoadedImage | None = None
    cell_index: CellIndex | None = None  # approximate NN search: built on first use (Matcher)
    scale_angle: np.ndarray | None = None
    descriptor_kind: str = "sift"

    def __len__(self) -> int:
        return len(self.keypoints)

    def strongest(self, k: int) -> "ImageFeatures":
        """The image's ``k`` strongest keypoints (the first ``k``: extraction sorts them by
        response, ties by position), as an extraction at ``k`` keypoints with the same SIFT
        settings gives them (``tests/test_extraction.py`` checks it); the cell index is left out."""
        if k >= len(self):
            return self if self.cell_index is None else replace(self, cell_index=None)
        sa = None if self.scale_angle is None else self.scale_angle[:k]
        return replace(self, keypoints=self.keypoints[:k], descriptors=self.descriptors[:k], scale_angle=sa,
                       cell_index=None)  # fmt: skip

    def descriptor_bytes(self) -> np.ndarray:
        """The descriptors as COLMAP stores them (N x 128 uint8, :func:`~llha_cli.features.descriptor_bytes`)."""
        return descriptor_bytes(self.descriptors, self.descriptor_kind)


_CELL_ARRAYS = ("centroids", "order", "starts", "descriptors", "sq_norms")


def save_image_features(path: str | Path, f: ImageFeatures) -> None:
    """Write ``f`` to one file of consecutive ``.npy`` records (its fields as JSON, then its
    arrays; the decoded image is not kept), for :func:`load_image_features` in another
    process. Plain ``.npy`` records read in 1.7 ms at 8000 keypoints with the cell index; ``.npz`` took 9."""
    intr = f.default_intrinsics
    arrays = {"keypoints": f.keypoints, "descriptors": f.descriptors, "K": intr.K}
    if f.scale_angle is not None:
        arrays["scale_angle"] = f.scale_angle
    if intr.distortion is not None:
        arrays["distortion"] = intr.distortion
    if f.cell_index is not None:
        arrays.update({f"cell_{k}": getattr(f.cell_index, k) for k in _CELL_ARRAYS})
    meta = {"name": f.name, "path": f.path, "original_size": f.original_size, "processed_size": f.processed_size,
            "load_s": f.load_s, "sift_s": f.sift_s, "source": intr.source, "origin": intr.origin,
            "model": intr.model, "size": intr.size, "camera_id": intr.camera_id, "notes": intr.notes,
            "descriptor_kind": f.descriptor_kind, "arrays": list(arrays)}  # fmt: skip
    with open(path, "wb") as out:
        np.save(out, np.array(json.dumps(meta)))
        for a in arrays.values():
            np.save(out, np.ascontiguousarray(a))


def load_image_features(path: str | Path) -> ImageFeatures:
    """The :class:`ImageFeatures` :func:`save_image_features` wrote (no pickle involved)."""
    with open(path, "rb") as src:
        meta = json.loads(str(np.load(src, allow_pickle=False)))
        z = {name: np.load(src, allow_pickle=False) for name in meta["arrays"]}
    size = tuple(meta["size"]) if meta["size"] else None
    intr = Intrinsics(z["K"], meta["source"], meta["origin"], z.get("distortion"), meta["model"], size,
                      meta["camera_id"], tuple(meta["notes"]))  # fmt: skip
    cells = CellIndex(*(z[f"cell_{k}"] for k in _CELL_ARRAYS)) if "cell_centroids" in z else None
    return ImageFeatures(meta["name"], meta["path"], z["keypoints"], z["descriptors"], tuple(meta["original_size"]),
                         tuple(meta["processed_size"]), intr, meta["load_s"], meta["sift_s"], None, cells,
                         z.get("scale_angle"), meta.get("descriptor_kind", "sift"))  # fmt: skip


@dataclass
class ScoredMatches:
    """Nearest-neighbour matches with the network's scores. ``points1``, ``points2``: M x 2
    undistorted pixels; ``corr``: M x 4 normalised; ``logits``: M; ``E_network``: 3 x 3."""

    matches: Matches
    points1: np.ndarray
    points2: np.ndarray
    corr: np.ndarray
    logits: np.ndarray
    E_network: np.ndarray
    matching_s: float
    network_s: float


MATCH_ARRAYS = ("keypoints1", "keypoints2", "matches", "scores", "network_inliers", "inliers")


def match_counts(result) -> dict:
    """The ``counts`` of a result with the :data:`MATCH_ARRAYS` (a MatchResult or a
    RegistrationResult)."""
    n, inl = len(result.matches), int(np.sum(result.inliers))
    return {
        "keypoints1": len(result.keypoints1),
        "keypoints2": len(result.keypoints2),
        "matches": n,
        "network_inliers": int(np.sum(result.network_inliers)),
        "inliers": inl,
        "inlier_ratio": inl / max(n, 1),
    }


def match_arrays(result) -> dict:
    """The per-keypoint and per-match arrays of a result, as JSON lists."""
    return {name: getattr(result, name).tolist() for name in MATCH_ARRAYS}


def stage_timings(f1: ImageFeatures, f2: ImageFeatures, **stages: float) -> dict[str, float]:
    """Seconds per stage of a pair: both images' load and SIFT, then ``stages``, and the total."""
    timings = {"load": f1.load_s + f2.load_s, "sift": f1.sift_s + f2.sift_s, **stages}
    timings["total"] = sum(timings.values())
    return timings


def pair_fields(
    f1: ImageFeatures,
    f2: ImageFeatures,
    scored: ScoredMatches,
    network_inliers: np.ndarray,
    inliers: np.ndarray,
    provenance: dict,
) -> dict:
    """The :class:`PairResult` fields of a pair's scored matches: names, sizes, keypoints,
    matches, scores, masks and the matcher's ``provenance`` (weights, their sha256, the
    version, settings); a result adds its timings, warnings and payload."""
    nn = scored.matches
    return {
        "name1": f1.name, "name2": f2.name,
        "image_size1": f1.original_size, "image_size2": f2.original_size,
        "processed_size1": f1.processed_size, "processed_size2": f2.processed_size,
        "keypoints1": f1.keypoints, "keypoints2": f2.keypoints,
        "matches": np.stack([nn.idx1, nn.idx2], 1).astype(np.int64),
        "scores": scored.logits.astype(np.float32),
        "network_inliers": network_inliers, "inliers": inliers,
        **provenance,
    }  # fmt: skip


@dataclass(kw_only=True)
class PairResult:
    """What every result of a pair carries, whatever its payload (a relative pose,
    :class:`~llha_cli.pipeline.MatchResult`, or a 2D transform,
    :class:`~llha_cli.registration.RegistrationResult`), and the one document writer.

    ``keypoints1``: N1 x 2, ``keypoints2``: N2 x 2 (float32, original pixels);
    ``matches``: M x 2 int64 (index into keypoints1, keypoints2): the raw nearest-neighbour
    matches; ``scores``: M float32 network logits; ``network_inliers``: M bool (logit >
    ``keep_logit``); ``inliers``: M bool, the payload's inliers.
    """

    kind: ClassVar[str] = "pair"  # "match" or "register": the document's ``kind``
    # the keys every document has, whatever its kind
    HEADER_KEYS: ClassVar[tuple[str, ...]] = ("llha_version", "kind", "image1", "image2", "weights", "settings",
                                              "counts", "verified", "confidence", "warnings", "timings")  # fmt: skip

    name1: str
    name2: str
    image_size1: tuple[int, int]
    image_size2: tuple[int, int]
    processed_size1: tuple[int, int]
    processed_size2: tuple[int, int]
    keypoints1: np.ndarray
    keypoints2: np.ndarray
    matches: np.ndarray
    scores: np.ndarray
    network_inliers: np.ndarray
    inliers: np.ndarray
    timings: dict[str, float]
    weights: str
    weights_sha256: str
    llha_version: str
    settings: dict
    warnings: list[str] = field(default_factory=list)

    @property
    def num_matches(self) -> int:
        return len(self.matches)

    @property
    def num_network_inliers(self) -> int:
        return int(np.sum(self.network_inliers))

    @property
    def num_inliers(self) -> int:
        return int(np.sum(self.inliers))

    @property
    def inlier_ratio(self) -> float:
        return self.num_inliers / max(self.num_matches, 1)

    @property
    def verified(self) -> bool:
        raise NotImplementedError

    @property
    def confidence(self) -> float | None:
        """The learned verdict's confidence (0-1) that the result is right; None without one."""
        return None

    def counts(self) -> dict:
        return match_counts(self)

    def payload(self) -> dict:
        """The kind's own sections of the document (pose, geometry, transform...)."""
        raise NotImplementedError

    def to_dict(self, arrays: bool = True) -> dict:
        """A JSON-ready document (lists and plain numbers), the same header for every kind.
        ``arrays=False`` leaves out the per-keypoint and per-match arrays."""
        doc = {
            "llha_version": self.llha_version,
            "kind": self.kind,
            "image1": {
                "name": self.name1,
                "size": list(self.image_size1),
                "processed_size": list(self.processed_size1),
            },
            "image2": {
                "name": self.name2,
                "size": list(self.image_size2),
                "processed_size": list(self.processed_size2),
            },
            "weights": {"path": self.weights, "sha256": self.weights_sha256},
            "settings": self.settings,
            **self.payload(),
            "verified": self.verified,
            "confidence": self.confidence,
            "warnings": list(self.warnings),
            "timings": dict(self.timings),
        }
        if arrays:
            doc.update(match_arrays(self))
        return doc
