"""Decode two photos and SIFT them in the background: the first stage of a pair.

>>> from llha_cli.extraction import extract_pair_async
>>> pending = extract_pair_async("a.jpg", "b.jpg")     # doctest: +SKIP
>>> f1, f2 = pending.result()                          # doctest: +SKIP

Its own module, importing only what decoding and SIFT need (OpenCV, numpy, the image,
feature and camera modules), so ``llha match`` starts SIFT before it imports the rest of
the pipeline, the network and the command line (:mod:`llha_cli.cli.prefetch`).
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Union

import numpy as np

from .camera import default_intrinsics
from .defaults import DEFAULT_DESCRIPTORS, DEFAULT_MAX_KEYPOINTS, DEFAULT_SIFT_CONTRAST
from .errors import PipelineError
from .features import describe, detect_sift
from .geometry import keypoints_to_size
from .images import LoadedImage, image_from_array, load_image
from .scoring import ImageFeatures

ImageInput = Union[str, Path, np.ndarray]


def load_input(img: "ImageInput | LoadedImage", max_size: int | None = None, name: str | None = None) -> "LoadedInput":
    """Decode one input (a path, an array or a :class:`LoadedImage`); raises ImageError."""
    t0 = time.perf_counter()
    path = None
    if isinstance(img, LoadedImage):
        loaded = img
    elif isinstance(img, (str, Path)):
        path = str(img)
        loaded = load_image(img, max_size)
    else:
        loaded = image_from_array(img, name or "<array>", max_size)
    return LoadedInput(loaded, path, name or loaded.source, time.perf_counter() - t0)


@dataclass
class LoadedInput:
    """A decoded input before SIFT: the image, its file (None for arrays), name, decode seconds."""

    image: LoadedImage
    path: str | None
    name: str
    load_s: float

    @property
    def pixels(self) -> int:
        return int(self.image.gray.size)


def detect_features(
    inp: LoadedInput,
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
    descriptors: str = DEFAULT_DESCRIPTORS,
) -> ImageFeatures:
    """SIFT of a decoded input, keypoints mapped back to original pixels, descriptors as
    ``descriptors`` (:func:`~llha_cli.features.describe`); raises PipelineError when there are none."""
    loaded = inp.image
    t1 = time.perf_counter()
    feats = detect_sift(loaded.gray, max_keypoints, contrast_threshold)
    sift_s = time.perf_counter() - t1
    if len(feats) == 0:
        raise PipelineError(f"{inp.name}: no keypoints found (blank or textureless image)")
    kpts = keypoints_to_size(feats.keypoints, loaded.size, loaded.original_size)
    scale_angle = feats.scale_angle * np.array([loaded.original_size[0] / loaded.size[0], 1], np.float32)
    intr = default_intrinsics(inp.path, *loaded.original_size)
    return ImageFeatures(
        inp.name,
        inp.path,
        kpts.astype(np.float32),
        describe(feats.descriptors, descriptors),
        loaded.original_size,
        loaded.size,
        intr,
        inp.load_s,
        sift_s,
        loaded if keep_image else None,
        scale_angle=scale_angle,
        descriptor_kind=descriptors,
    )


def extract_features(
    img: "ImageInput | LoadedImage",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    max_size: int | None = None,
    name: str | None = None,
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
    descriptors: str = DEFAULT_DESCRIPTORS,
) -> ImageFeatures:
    """Load one image (a path, an array or a :class:`LoadedImage`) and detect SIFT, keypoints
    mapped back to original pixels (``contrast_threshold``: OpenCV SIFT's, see
    :func:`~llha_cli.features.detect_sift`; ``descriptors``: ``sift`` or ``rootsift``). Raises
    ImageError (unusable image) or PipelineError (no keypoints)."""
    return detect_features(load_input(img, max_size, name), max_keypoints, keep_image, contrast_threshold, descriptors)


@dataclass
class PendingPair:
    """Two images being extracted on a background thread (:func:`extract_pair_async`)."""

    futures: tuple[Future, Future]

    def result(self) -> tuple[ImageFeatures, ImageFeatures]:
        """Wait for both; image 1's error is raised first."""
        return self.futures[0].result(), self.futures[1].result()


class ExtractionSkipped(Exception):
    """:func:`extract_pair_async` decoded a pair larger than its ``max_pixels`` and did not SIFT it."""


def _run_into(future: Future, fn, *args) -> None:
    """Run ``fn(*args)`` and set its result or exception on ``future``."""
    try:
        future.set_result(fn(*args))
    except Exception as e:  # handed to the caller through the future
        future.set_exception(e)


def extract_pair_async(
    img1: "ImageInput | LoadedImage",
    img2: "ImageInput | LoadedImage",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    max_size: int | None = None,
    names: tuple[str | None, str | None] = (None, None),
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
    max_pixels: int | None = None,
    descriptors: str = DEFAULT_DESCRIPTORS,
) -> PendingPair:
    """Start :func:`extract_features` of both images in the background and return at once
    (the caller can load the network meanwhile). With ``max_pixels``, a pair whose decoded
    images hold more pixels together is not SIFTed: both results raise :class:`ExtractionSkipped`.

    Both are decoded first, then SIFTed one after the other on one thread. OpenCV's SIFT
    keeps both cores busy on its own, so two SIFT threads were no faster and raised the peak
    memory by 40-60%: one after the other, the second image reuses what the first freed, where
    on two threads glibc keeps each in its own arena (a whole ``llha match`` of a 1024 x 768 pair:
    818 ms and 265 MiB against 862 ms and 422 MiB on two threads, the plain OpenCV script
    231 MiB; ``benchmarks/process_0.28.txt``)."""
    futures = (Future(), Future())

    def work():
        try:
            extract_both()
        except BaseException as e:  # e.g. no thread to start: never leave the caller waiting
            for f in futures:
                if not f.done():
                    f.set_exception(e)

    def extract_both():
        inputs = []
        for img, name in ((img1, names[0]), (img2, names[1])):
            try:
                inputs.append(load_input(img, max_size, name))
            except Exception as e:
                inputs.append(e)
        failed = next((e for e in inputs if isinstance(e, Exception)), None)
        if failed is not None:  # the pair cannot be matched: no SIFT, the first error for both
            for inp, f in zip(inputs, futures):
                f.set_exception(inp if isinstance(inp, Exception) else failed)
            return
        pixels = sum(inp.pixels for inp in inputs)
        if max_pixels is not None and pixels > max_pixels:
            for f in futures:
                f.set_exception(ExtractionSkipped(f"{pixels} pixels, more than {max_pixels}"))
            return
        _run_into(futures[0], detect_features, inputs[0], max_keypoints, keep_image, contrast_threshold, descriptors)
        if futures[0].exception() is not None:  # the pair cannot be matched: image 2 is not SIFTed
            futures[1].set_exception(futures[0].exception())
            return
        _run_into(futures[1], detect_features, inputs[1], max_keypoints, keep_image, contrast_threshold, descriptors)

    threading.Thread(target=work, name="llha-extract").start()
    return PendingPair(futures)


def extract_pair(img1: "ImageInput | LoadedImage", img2: "ImageInput | LoadedImage",
                 **options) -> tuple[ImageFeatures, ImageFeatures]:  # fmt: skip
    """:func:`extract_features` of two images (:func:`extract_pair_async`); ``options``: those of
    :func:`extract_pair_async` (``max_keypoints``, ``max_size``, ``names``, ``keep_image``,
    ``contrast_threshold``)."""
    return extract_pair_async(img1, img2, **options).result()
