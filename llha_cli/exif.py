"""EXIF focal-length facts of JPEG and TIFF files: a small parser of the APP1 / TIFF
IFDs that needs no imaging library and never raises on odd files."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))


@dataclass(frozen=True)
class ExifFocal:
    """The EXIF facts that give a focal length in pixels (None where absent)."""

    focal_35mm: float | None = None
    focal_mm: float | None = None
    focal_plane_x_resolution: float | None = None  # pixels per resolution unit
    focal_plane_unit_mm: float | None = None
    pixel_size: tuple[int, int] | None = None  # PixelX/YDimension
    orientation: int | None = None  # 1-8; 5-8 turn the stored image by 90 degrees

    @property
    def has_focal(self) -> bool:
        """Whether these facts give a focal length (an EXIF block may hold none)."""
        return bool(self.focal_35mm and self.focal_35mm > 0) or bool(
            self.focal_mm and self.focal_plane_x_resolution and self.focal_plane_unit_mm
        )

    def focal_pixels(self, width: int, height: int) -> float | None:
        """The focal length in pixels of the (orientation-applied) ``width`` x ``height`` image."""
        if self.focal_35mm and self.focal_35mm > 0:
            # CIPA DC-008 defines the 35 mm equivalent by the diagonal
            return self.focal_35mm * float(np.hypot(width, height)) / FULL_FRAME_DIAGONAL_MM
        if self.focal_mm and self.focal_plane_x_resolution and self.focal_plane_unit_mm:
            f = self.focal_mm * self.focal_plane_x_resolution / self.focal_plane_unit_mm
            if self.pixel_size and max(self.pixel_size) > 0:
                f *= max(width, height) / max(self.pixel_size)
            return f
        return None


_EXIF_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 7: 1, 9: 4, 10: 8}
_RESOLUTION_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


def _parse_ifd(tiff: bytes, offset: int, endian: str) -> dict[int, object]:
    """Tag -> value (first value for SHORT / LONG / RATIONAL) of one TIFF IFD."""
    out: dict[int, object] = {}
    if offset + 2 > len(tiff):
        return out
    (count,) = struct.unpack_from(endian + "H", tiff, offset)
    for i in range(min(count, 512)):
        pos = offset + 2 + 12 * i
        if pos + 12 > len(tiff):
            break
        tag, typ, n = struct.unpack_from(endian + "HHI", tiff, pos)
        size = _EXIF_TYPE_SIZE.get(typ, 0) * n
        if size == 0:
            continue
        vpos = pos + 8 if size <= 4 else struct.unpack_from(endian + "I", tiff, pos + 8)[0]
        if vpos + _EXIF_TYPE_SIZE[typ] > len(tiff):
            continue
        if typ == 3:
            out[tag] = struct.unpack_from(endian + "H", tiff, vpos)[0]
        elif typ in (4, 9):
            out[tag] = struct.unpack_from(endian + ("I" if typ == 4 else "i"), tiff, vpos)[0]
        elif typ in (5, 10):
            num, den = struct.unpack_from(endian + ("II" if typ == 5 else "ii"), tiff, vpos)
            out[tag] = num / den if den else None
    return out


def _tiff_exif(tiff: bytes) -> ExifFocal | None:
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return None
    endian = "<" if tiff[:2] == b"II" else ">"
    (ifd0,) = struct.unpack_from(endian + "I", tiff, 4)
    tags = _parse_ifd(tiff, ifd0, endian)
    sub = tags.get(0x8769)
    if isinstance(sub, int):
        tags = {**tags, **_parse_ifd(tiff, sub, endian)}

    def num(tag):
        v = tags.get(tag)
        return float(v) if isinstance(v, (int, float)) and v > 0 else None

    px, py = tags.get(0xA002), tags.get(0xA003)
    unit = tags.get(0xA210, 2)  # the standard's default unit is the inch
    return ExifFocal(
        focal_35mm=num(0xA405),
        focal_mm=num(0x920A),
        focal_plane_x_resolution=num(0xA20E),
        focal_plane_unit_mm=_RESOLUTION_UNIT_MM.get(unit) if isinstance(unit, int) else None,
        pixel_size=(int(px), int(py)) if isinstance(px, int) and isinstance(py, int) else None,
        orientation=tags.get(0x0112) if isinstance(tags.get(0x0112), int) else None,
    )


EXIF_READ_BYTES = 1 << 18  # the metadata segments come first: a JPEG's EXIF lies in its first bytes


def read_exif_focal(path: str | Path) -> ExifFocal | None:
    """EXIF focal-length facts of a JPEG (APP1 segment) or TIFF file; None if there are none.
    A small own parser: no imaging library needed, never raises on odd files."""
    try:
        with open(path, "rb") as f:
            data = f.read(EXIF_READ_BYTES)
    except OSError:
        return None
    return exif_from_bytes(data)


def exif_from_bytes(data: bytes) -> ExifFocal | None:
    """:func:`read_exif_focal` of a file's first :data:`EXIF_READ_BYTES` bytes, already read."""
    try:
        if data[:2] == b"\xff\xd8":
            pos = 2
            while pos + 4 <= len(data) and data[pos] == 0xFF:
                marker = data[pos + 1]
                (length,) = struct.unpack_from(">H", data, pos + 2)
                if marker == 0xE1 and data[pos + 4 : pos + 10] == b"Exif\x00\x00":
                    return _tiff_exif(data[pos + 10 : pos + 2 + length])
                if marker in (0xDA, 0xD9):  # start of scan: no more metadata
                    break
                pos += 2 + length
            return None
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_exif(data)
    except struct.error:
        return None
    return None
