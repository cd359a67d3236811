"""Image loading: any format OpenCV reads, EXIF orientation honoured, 8-bit grey out."""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import LlhaError, first_line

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
    img = img.astype(np.float64)
    lo, hi = np.nanmin(img), np.nanmax(img)
    if not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo:
        return np.zeros(img.shape, np.uint8)
    if lo >= 0 and hi <= 1.0:
        return (img * 255).round().astype(np.uint8)
    return ((img - lo) / (hi - lo) * 255).round().astype(np.uint8)


def image_from_array(arr: np.ndarray, name: str = "<array>", max_size: int | None = None) -> LoadedImage:
    """Wrap an array (H x W grey, H x W x 3 BGR or H x W x 4 BGRA; uint8/uint16/float)."""
    arr = np.asarray(arr)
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


def _jpeg_scan_start(data: bytes) -> int | None:
    """Offset of the first start-of-scan marker of the main JPEG image, walking its marker
    segments from the start (an EXIF thumbnail inside APP1 is skipped whole); None when the
    segments do not parse (the decoder then decides)."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
        elif marker == 0xDA:
            return i
        elif marker == 0x01 or 0xD0 <= marker <= 0xD7:  # no length field
            i += 2
        else:
            i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def _check_complete(data: bytes, path: Path) -> None:
    """Reject truncated JPEG / PNG files before decoding: some OpenCV builds decode a
    truncated JPEG as grey-filled. A JPEG is complete when an end-of-image marker follows
    its first scan (scan data cannot hold one), whatever comes after it (a phone's motion
    photo appends a video)."""
    if data[:3] == b"\xff\xd8\xff":
        scan = _jpeg_scan_start(data)
        if scan is not None and data.find(b"\xff\xd9", scan) == -1:
            raise ImageError(f"{path}: truncated JPEG file (no end-of-image marker after the scan)")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data.rfind(b"IEND") == -1:
        raise ImageError(f"{path}: truncated PNG file (no IEND chunk)")


_STDERR_LOCK = threading.Lock()
# what decoders print themselves: libpng's errors and warnings, OpenCV's log lines
_DECODER_CHATTER = (b"libpng ", b"[ WARN:", b"[ERROR:", b"[ INFO:")


def _decode_quietly(data: np.ndarray, path: Path) -> np.ndarray | None:
    """``cv2.imdecode`` with what the decoders print to stderr (libpng writes its errors
    there itself) captured: a failure's first complaint joins the one-line error, and any
    other text written meanwhile (another thread's) is passed on. Raises
    :class:`ImageError` for an image OpenCV refuses to decode (over its pixel limit)."""
    error = None
    with _STDERR_LOCK, tempfile.TemporaryFile() as captured:
        _flush_stderr()
        try:
            saved = os.dup(2)
        except OSError:  # no stderr to capture (closed): decode as is
            saved = None
        else:
            os.dup2(captured.fileno(), 2)
        try:
            img = cv2.imdecode(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
        except cv2.error as e:
            img, error = None, e
        finally:
            if saved is not None:
                _flush_stderr()
                os.dup2(saved, 2)
                os.close(saved)
        captured.seek(0)
        lines = captured.read().splitlines(keepends=True)
    chatter = [ln for ln in lines if ln.lstrip().startswith(_DECODER_CHATTER)]
    # OpenCV's log lines end in a blank line: with chatter, blank lines are taken as its own
    passed_on = b"".join(ln for ln in lines if ln not in chatter and (ln.strip() or not chatter))
    if passed_on:
        os.write(2, passed_on)
    if error is not None:
        if "CV_IO_MAX_IMAGE_PIXELS" in str(error):
            raise ImageError(f"{path}: image too large to decode (over OpenCV's limit of 2^30 pixels)")
        raise ImageError(f"{path}: not a readable image ({first_line(error)})")
    complaints = [c for c in (_decoder_complaint(ln) for ln in chatter) if c]
    if img is None and complaints:
        raise ImageError(f"{path}: not a readable image ({complaints[0]})")
    return img


def _flush_stderr() -> None:
    if sys.stderr is not None:  # None under pythonw
        sys.stderr.flush()


def _decoder_complaint(line: bytes) -> str | None:
    """The reason in a decoder's error line (libpng's ``libpng error: ...``, OpenCV's
    ``[ERROR:..] ... error: (-2:...) reason in function ...``); None for warnings."""
    text = line.decode("utf-8", "replace").strip()
    if text.startswith("libpng error"):
        return text
    if text.startswith("[ERROR:"):
        return text.rsplit("error:", 1)[-1].strip()[:300] if "error:" in text else text.split("]", 1)[-1].strip()
    return None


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
    # One decode: IMREAD_ANYDEPTH keeps 16-bit, IMREAD_ANYCOLOR keeps grey images grey, and
    # OpenCV applies the EXIF orientation (IMREAD_UNCHANGED would skip it; alpha is dropped
    # later anyway).
    img = _decode_quietly(data, path)
    if img is None:
        raise ImageError(f"{path}: not a readable image (unknown format or truncated file)")
    return image_from_array(img, str(path), max_size)
