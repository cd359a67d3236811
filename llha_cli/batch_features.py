"""A batch's images SIFTed once, before any pair is chosen: for a pairing that needs every
image first (retrieval), the same features then serve the pairs.

Retrieval used to run a small SIFT of its own on every image (1000 keypoints at 640 px,
about a fifth of the batch's SIFT at the mapping settings) and the batch SIFTed the images
again for the pairs. Here each image is SIFTed once at the batch's settings, its features
go to a scratch file (read back in ~2 ms when its pairs run) and retrieval aggregates its
strongest :data:`~llha_cli.retrieval.RETRIEVAL_MAX_KEYPOINTS` descriptors
(``benchmarks/bench_retrieval.py --descriptors batch``: the same recall of co-visible pairs).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .engines.base import PAIR_ERRORS
from .pipeline import ImageFeatures, extract_features
from .retrieval import strongest_root_sift
from .scoring import load_image_features, save_image_features


@dataclass
class ExtractedImages:
    """Features of a batch's images in the scratch folder ``dir``, by ``str(path)``:
    ``files`` (one :func:`~llha_cli.scoring.save_image_features` file each), ``errors`` (the
    images that failed, raised again by :meth:`features`) and ``retrieval`` (each image's
    strongest RootSIFT descriptors, R x 128). ``extraction``: the SIFT settings
    (:attr:`~llha_cli.matcher_config.MatcherConfig.extraction`) they were made with."""

    extraction: dict
    dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    errors: dict[str, BaseException] = field(default_factory=dict)
    retrieval: dict[str, np.ndarray] = field(default_factory=dict)

    def holds(self, path: str | Path) -> bool:
        key = str(path)
        return key in self.files or key in self.errors

    def features(self, path: str | Path) -> ImageFeatures:
        """The image's features, read from its file; its extraction error raised again."""
        key = str(path)
        if key in self.errors:
            raise self.errors[key]
        return load_image_features(self.files[key])

    def retrieval_descriptors(self, images: Sequence[str | Path]) -> list[np.ndarray]:
        """Per image of ``images``, its retrieval descriptors (none for an image that failed)."""
        empty = np.zeros((0, 128), np.float32)
        return [self.retrieval.get(str(p), empty) for p in images]

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> "ExtractedImages":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def extract_images(
    images: Sequence[Path],
    extraction: dict,
    workers: int = 2,
    on_image: Callable[[int], None] | None = None,
    scratch: str | Path | None = None,
) -> ExtractedImages:
    """SIFT every image of ``images`` with ``extraction`` on ``workers`` threads (OpenCV on one
    thread each) into a new scratch folder (under ``scratch``, default ``$TMPDIR``; about 4 MB
    an image at 8000 keypoints). ``on_image(done)`` reports progress. An image that fails is
    recorded, not raised: its pairs fail with the reason, as they would have."""
    out = ExtractedImages(dict(extraction), Path(tempfile.mkdtemp(prefix="llha-batch-sift-", dir=scratch)))

    def one(k: int, path: Path) -> None:
        key = str(path)
        try:
            f = extract_features(path, name=path.name, keep_image=False, **extraction)
            file = out.dir / f"{k}.npy"
            save_image_features(file, f)  # a full $TMPDIR fails this image's pairs, with the reason
        except PAIR_ERRORS as e:
            out.errors[key] = e
            return
        out.files[key] = file
        out.retrieval[key] = strongest_root_sift(f.descriptors)

    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(max(1, workers), thread_name_prefix="llha-batch-sift") as pool:
            futures = [pool.submit(one, k, Path(p)) for k, p in enumerate(dict.fromkeys(map(str, images)))]
            for done, fut in enumerate(futures, 1):
                fut.result()
                if on_image is not None:
                    on_image(done)
    except BaseException:
        out.close()
        raise
    finally:
        cv2.setNumThreads(cv_threads)
    return out
