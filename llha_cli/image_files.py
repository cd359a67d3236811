"""Is an image file complete? Checks of the JPEG and PNG containers before decoding.

Some OpenCV builds decode a truncated JPEG as grey-filled, and libpng prints its complaints
to stderr itself, where no caller can catch them; so a file that would fail is named here
with the reason, and the decoder only sees files it reads.
"""

from __future__ import annotations

import zlib

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type: grey, RGB, palette, grey + alpha, RGBA
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))


def png_raw_size(width: int, height: int, bit_depth: int, colour_type: int, interlaced: bool) -> int | None:
    """Bytes of a PNG's decompressed image data (filter byte + packed pixels per row, per
    Adam7 pass when interlaced); None for a header no decoder reads."""
    channels = _PNG_CHANNELS.get(colour_type)
    if channels is None or bit_depth not in (1, 2, 4, 8, 16):
        return None
    bits = channels * bit_depth
    if not interlaced:
        return height * (1 + (width * bits + 7) // 8)
    total = 0
    for x0, y0, dx, dy in _ADAM7:
        w, h = (width - x0 + dx - 1) // dx, (height - y0 + dy - 1) // dy
        if w > 0 and h > 0:
            total += h * (1 + (w * bits + 7) // 8)
    return total


def png_problem(data: bytes) -> str | None:
    """Why libpng would refuse this PNG, or None: a chunk cut short or failing its CRC, no IEND, image
    data that does not inflate or holds fewer bytes than the header's size needs."""
    view = memoryview(data)  # the chunks' bodies and CRC spans as views, not copies of a large file
    pos, ihdr, idat = 8, None, []
    while True:
        if pos + 12 > len(data):
            return "truncated PNG file (no IEND chunk)"
        length = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        body = view[pos + 8 : pos + 8 + length]
        if len(body) < length or pos + 12 + length > len(data):
            return "truncated PNG file (no IEND chunk)"
        if zlib.crc32(view[pos + 4 : pos + 8 + length]) != int.from_bytes(
            data[pos + 8 + length : pos + 12 + length], "big"
        ):
            return f"corrupt PNG file (chunk {kind.decode('latin-1')!r} fails its CRC)"
        if kind == b"IHDR" and length == 13:
            ihdr = body
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if ihdr is None or not idat:
        return None  # not for this check: the decoder names it
    width, height = int.from_bytes(ihdr[0:4], "big"), int.from_bytes(ihdr[4:8], "big")
    need = png_raw_size(width, height, ihdr[8], ihdr[9], ihdr[12] == 1)
    if need is None:
        return None
    inflate, got = zlib.decompressobj(), 0
    try:
        for part in idat:  # counted in bounded pieces: a header may claim gigabytes
            got += len(inflate.decompress(part, 1 << 24))
            while inflate.unconsumed_tail and got < need:
                got += len(inflate.decompress(inflate.unconsumed_tail, 1 << 24))
            if got >= need:
                return None
    except zlib.error as e:
        return f"corrupt PNG image data ({e})"
    return f"truncated PNG image data ({got} of the {need} bytes its {width}x{height} header needs)"


def jpeg_scan_start(data: bytes) -> int | None:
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


_JPEG_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # SOF0-15 (not DHT, JPG, DAC)


def header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` a JPEG's frame header or a PNG's IHDR gives, before any EXIF
    orientation; None for other formats or a header that does not parse. ``data``: the
    file's first bytes (the JPEG frame header follows its metadata segments)."""
    if data[:3] == b"\xff\xd8\xff":
        i, n = 2, len(data)
        while i + 9 <= n and data[i] == 0xFF:
            marker = data[i + 1]
            if marker == 0xFF:
                i += 1
            elif marker in _JPEG_FRAME_MARKERS:
                height, width = int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(data[i + 7 : i + 9], "big")
                return (width, height) if width > 0 and height > 0 else None
            elif marker == 0xDA:
                return None
            elif marker == 0x01 or 0xD0 <= marker <= 0xD7:
                i += 2
            else:
                i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
        return None
    if data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR" and len(data) >= 24:
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return (width, height) if width > 0 and height > 0 else None
    return None


def incomplete_file(data: bytes) -> str | None:
    """Why this JPEG or PNG file cannot be decoded whole, or None (other formats: None).

    A JPEG is complete when an end-of-image marker follows its first scan (scan data cannot
    hold one), whatever comes after it (a phone's motion photo appends a video); a PNG when
    :func:`png_problem` finds nothing."""
    if data[:3] == b"\xff\xd8\xff":
        scan = jpeg_scan_start(data)
        if scan is not None and data.find(b"\xff\xd9", scan) == -1:
            return "truncated JPEG file (no end-of-image marker after the scan)"
    if data[:8] == PNG_SIGNATURE:
        return png_problem(data)
    return None
