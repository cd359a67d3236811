"""Image loading: any format OpenCV reads, EXIF orientation honoured, 8-bit grey out."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import LlhaError, first_line
from .image_files import incomplete_file

# the image files llha picks up from a folder (compared lower-cased)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp", ".pgm", ".ppm", ".pnm", ".jp2")

MIN_IMAGE_SIDE = 16


class ImageError(LlhaError, ValueError):
    """An input image that cannot be used; the message names the file and the problem."""


@dataclass
class LoadedImage:
    """``gray``: H x W uint8 (after any downscale); ``color``: H x W x 3 uint8 BGR for drawing;
    ``original_size``: (width, height) before the downscale."""

    gray: np.ndarray
    color: np.ndarray
    original_size: tuple[int, int]
    source: str

    @property
    def size(self) -> tuple[int, int]:
        return self.gray.shape[1], self.gray.shape[0]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return (img / 257.0).round().astype(np.uint8)
    img = img.astype(np.float64)  # finite: image_from_array refuses NaN and infinity
    lo, hi = img.min(), img.max()
    if hi <= lo:
        return np.zeros(img.shape, np.uint8)
    if lo >= 0 and hi <= 1.0:
        return (img * 255).round().astype(np.uint8)
    return ((img - lo) / (hi - lo) * 255).round().astype(np.uint8)


def image_from_array(arr: np.ndarray, name: str = "<array>", max_size: int | None = None) -> LoadedImage:
    """Wrap an array (H x W grey, H x W x 3 BGR or H x W x 4 BGRA; uint8/uint16/float, float
    pixels finite). Raises :class:`ImageError` naming ``name``."""
    try:
        arr = np.asarray(arr)
    except (ValueError, TypeError) as e:  # ragged nested lists
        raise ImageError(f"{name}: not an image array ({first_line(e)})") from None
    if arr.dtype.kind not in "buif":  # strings, objects, complex numbers
        raise ImageError(f"{name}: not an image array (dtype {arr.dtype}: pixels must be real numbers)")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ImageError(f"{name}: image holds non-finite pixel values (NaN or infinity)")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)) or arr.size == 0:
        raise ImageError(f"{name}: not an image array (shape {arr.shape})")
    arr = _to_uint8(arr)
    if arr.ndim == 2:
        gray, color = arr, cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR)
    else:
        if arr.shape[2] == 4:
            arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2BGR)
        color, gray = arr, cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY)
    h, w = gray.shape
    if min(h, w) < MIN_IMAGE_SIDE:
        raise ImageError(f"{name}: image too small ({w}x{h}, need at least {MIN_IMAGE_SIDE} px a side)")
    if max_size and max(h, w) > max_size:
        scale = max_size / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
    return LoadedImage(np.ascontiguousarray(gray), np.ascontiguousarray(color), (w, h), name)


def _check_complete(data: bytes, path: Path) -> None:
    """:func:`~llha_cli.image_files.incomplete_file` as an :class:`ImageError`."""
    problem = incomplete_file(data)
    if problem:
        raise ImageError(f"{path}: {problem}")


def _decode(data: np.ndarray, path: Path) -> np.ndarray | None:
    """``cv2.imdecode`` keeping 16-bit and grey (None: not an image OpenCV reads); an image
    over OpenCV's pixel limit raises :class:`ImageError`."""
    try:
        # IMREAD_ANYDEPTH keeps 16-bit, IMREAD_ANYCOLOR keeps grey images grey, and OpenCV
        # applies the EXIF orientation (IMREAD_UNCHANGED would skip it; alpha is dropped later)
        return cv2.imdecode(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    except cv2.error as e:
        if "CV_IO_MAX_IMAGE_PIXELS" in str(e):
            raise ImageError(f"{path}: image too large to decode (over OpenCV's limit of 2^30 pixels)") from None
        raise ImageError(f"{path}: not a readable image ({first_line(e)})") from None


def load_image(path: str | Path, max_size: int | None = None) -> LoadedImage:
    """Read an image file (JPEG, PNG, TIFF, WebP, BMP...; 8/16-bit, grey/colour/alpha),
    applying its EXIF orientation. Raises :class:`ImageError` with a one-line reason."""
    path = Path(path)
    if not path.exists():
        raise ImageError(f"{path}: file not found")
    if path.is_dir():
        raise ImageError(f"{path}: is a directory, not an image")
    if path.stat().st_size == 0:
        raise ImageError(f"{path}: empty file")
    data = np.fromfile(str(path), dtype=np.uint8)
    _check_complete(data.tobytes(), path)
    img = _decode(data, path)
    if img is None:
        raise ImageError(f"{path}: not a readable image (unknown format or truncated file)")
    return image_from_array(img, str(path), max_size)
