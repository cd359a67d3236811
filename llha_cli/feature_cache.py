"""SIFT features per image file, memoised in memory and optionally on disk (one ``.npz``
per image, keyed by path, size, modification time and keypoint budget): what evaluation,
training and the data engine use to run SIFT once per image across runs. The disk keeps
SIFT; ``descriptors="rootsift"`` hands out RootSIFT, so the records built from the cache
(training data, validation, ``llha eval``) take RootSIFT nearest neighbours.
``degrade="handheld"`` (with ``degrade_seed``) runs SIFT on a degraded copy of each image
(:mod:`llha_cli.data.degrade`, the data engine's option): its keypoints and ``image_size``
are at the degraded resolution."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .data.degrade import DEGRADE_IMAGE, degradation_id
from .defaults import DEFAULT_MAX_KEYPOINTS, DEGRADATIONS, DESCRIPTOR_KINDS, OPENCV_SIFT_OFFSET_PX
from .features import Features, describe, detect_sift
from .images import load_image


class FeatureCache:
    """SIFT features per image path, memoised in memory and optionally on disk."""

    def __init__(
        self,
        folder: str | Path | None = None,
        max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
        descriptors: str = "sift",
        degrade: str = "none",
        degrade_seed: int = 0,
    ):
        if descriptors not in DESCRIPTOR_KINDS:
            raise ValueError(f"descriptors {descriptors!r}: choose from {', '.join(DESCRIPTOR_KINDS)}")
        if degrade not in DEGRADATIONS:
            raise ValueError(f"degrade {degrade!r}: choose from {', '.join(DEGRADATIONS)}")
        self.degrade = degrade
        self.degrade_seed = degrade_seed
        self.folder = Path(folder) if folder else None
        self.max_keypoints = max_keypoints
        self.descriptors = descriptors
        self._mem: dict[str, Features] = {}
        self.sift_seconds: dict[str, float] = {}  # per image path, when computed in this process
        if self.folder:
            self.folder.mkdir(parents=True, exist_ok=True)

    def _key(self, path: Path) -> str:
        st = path.stat()
        key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{self.max_keypoints}"
        if self.degrade != "none":  # keys of undegraded features predate the option
            key += f"|{degradation_id(self.degrade, self.degrade_seed)}"
        if OPENCV_SIFT_OFFSET_PX:  # features cached before 0.15 kept OpenCV's offset; they are not reused
            key += f"|offset{OPENCV_SIFT_OFFSET_PX}"
        h = hashlib.sha1(key.encode()).hexdigest()
        return h[:20]

    def get(self, path: str | Path) -> Features:
        path = Path(path)
        key = self._key(path)
        if key in self._mem:
            return self._mem[key]
        f = self.folder / f"{key}.npz" if self.folder else None
        feats = None
        if f is not None and f.exists():
            with np.load(f) as z:
                if "scale_angle" in z:  # files from before 0.18 lack it: SIFT again (deterministic)
                    feats = Features(
                        z["kp"], z["desc"], z["scores"], tuple(int(v) for v in z["size"]), z["scale_angle"]
                    )
        if feats is None:
            gray = load_image(path).gray
            if self.degrade != "none":
                degrade, cfg = DEGRADE_IMAGE[self.degrade]
                gray = degrade(gray, path, self.degrade_seed, cfg)
            t0 = time.perf_counter()
            feats = detect_sift(gray, self.max_keypoints)
            self.sift_seconds[str(path)] = time.perf_counter() - t0
            if f is not None:
                with atomic_path(f, suffix=".tmp.npz") as tmp:
                    np.savez(
                        tmp,
                        kp=feats.keypoints,
                        desc=feats.descriptors,
                        scores=feats.scores,
                        size=np.array(feats.image_size),
                        scale_angle=feats.scale_angle,
                    )
        if self.descriptors != "sift":
            feats = dataclasses.replace(feats, descriptors=describe(feats.descriptors, self.descriptors))
        self._mem[key] = feats
        return feats
