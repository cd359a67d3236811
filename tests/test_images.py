"""llha_cli.images: every format and depth to 8-bit grey, sizes, and one-line errors."""

import cv2
import numpy as np
import pytest
from conftest import random_texture

from llha_cli.images import IMAGE_SUFFIXES, ImageError, image_from_array, load_image


@pytest.fixture(scope="module")
def texture():
    return random_texture(120, 160, seed=1)


def test_16_bit_and_8_bit_give_the_same_grey(tmp_path, texture):
    cv2.imwrite(str(tmp_path / "a8.png"), texture)
    cv2.imwrite(str(tmp_path / "a16.png"), texture.astype(np.uint16) * 257)
    a8, a16 = load_image(tmp_path / "a8.png"), load_image(tmp_path / "a16.png")
    np.testing.assert_array_equal(a8.gray, a16.gray)
    assert a8.gray.dtype == np.uint8 and a8.size == (160, 120) and a8.original_size == (160, 120)


def test_alpha_and_float_arrays(texture):
    bgra = np.dstack([texture] * 3 + [np.full_like(texture, 7)])
    np.testing.assert_array_equal(image_from_array(bgra).gray, texture)
    as_float = image_from_array(texture.astype(np.float32) / 255.0)
    assert np.abs(as_float.gray.astype(int) - texture).max() <= 1


def test_downscale_keeps_the_original_size(texture):
    img = image_from_array(texture, max_size=80)
    assert img.size == (80, 60) and img.original_size == (160, 120)


def test_exif_orientation_is_applied(tmp_path, texture):
    """A JPEG whose EXIF says "rotate 90 CW" (orientation 6) comes out rotated."""
    ok, jpg = cv2.imencode(".jpg", texture, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    jpg = jpg.tobytes()
    # APP1 Exif: little-endian TIFF, one IFD entry, tag 0x0112 (orientation) = 6
    tiff = b"II*\x00\x08\x00\x00\x00" + b"\x01\x00" + b"\x12\x01\x03\x00\x01\x00\x00\x00\x06\x00\x00\x00" + b"\x00" * 4
    app1 = b"Exif\x00\x00" + tiff
    data = jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:]
    (tmp_path / "rot.jpg").write_bytes(data)
    img = load_image(tmp_path / "rot.jpg")
    assert img.size == (120, 160)  # width and height swapped


@pytest.mark.parametrize(
    "content, needle",
    [
        (b"", "empty file"),
        (None, "truncated JPEG"),  # a real JPEG cut in half
        (b"\x89PNG\r\n\x1a\n broken", "truncated PNG"),
        (b"plain text, not an image", "not a readable image"),
    ],
)
def test_bad_files_are_one_line_errors_naming_the_file(tmp_path, texture, content, needle):
    if content is None:
        jpg = cv2.imencode(".jpg", texture)[1].tobytes()
        content = jpg[: len(jpg) // 2]
    path = tmp_path / "x.png"
    path.write_bytes(content)
    with pytest.raises(ImageError, match=needle) as e:
        load_image(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_too_small_and_not_an_image_array():
    with pytest.raises(ImageError, match="too small"):
        image_from_array(np.zeros((4, 4), np.uint8))
    with pytest.raises(ImageError, match="not an image array"):
        image_from_array(np.zeros((10, 10, 2), np.uint8))


@pytest.mark.parametrize(
    "arr, needle",
    [
        (np.full((20, 20), "a"), "dtype <U1: pixels must be real numbers"),
        (np.ones((20, 20), complex), "dtype complex128"),
        ([[1, 2], [3]], "not an image array"),  # ragged
        (np.where(np.eye(20) > 0, np.nan, 0.5), "non-finite pixel values"),
        (np.where(np.eye(20) > 0, np.inf, 0.5), "non-finite pixel values"),
    ],
)
def test_arrays_that_are_not_images_are_named(arr, needle):
    with np.errstate(all="raise"), pytest.raises(ImageError, match=needle) as e:
        image_from_array(arr, name="mine")
    assert str(e.value).startswith("mine: ")


def test_suffixes_are_lower_case():
    assert all(s == s.lower() and s.startswith(".") for s in IMAGE_SUFFIXES)


def test_a_jpeg_with_data_after_its_end_marker_loads(tmp_path, texture):
    """A phone's motion photo appends a video after the image; stray scan markers in it are not the image's."""
    jpg = cv2.imencode(".jpg", texture)[1].tobytes()
    (tmp_path / "tail.jpg").write_bytes(jpg + b"\x00\x00\xff\xda" + bytes(range(256)) * 2)
    np.testing.assert_array_equal(load_image(tmp_path / "tail.jpg").gray, load_image_bytes(tmp_path, jpg).gray)


def load_image_bytes(tmp_path, data: bytes):
    (tmp_path / "plain.jpg").write_bytes(data)
    return load_image(tmp_path / "plain.jpg")


def test_a_truncated_jpeg_behind_a_complete_thumbnail_is_still_truncated(tmp_path, texture):
    thumb = cv2.imencode(".jpg", texture[:32, :32])[1].tobytes()  # a whole JPEG, end marker included
    app1 = b"Exif\x00\x00" + thumb
    jpg = cv2.imencode(".jpg", texture)[1].tobytes()
    data = jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:]
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) - 200])
    with pytest.raises(ImageError, match="truncated JPEG"):
        load_image(tmp_path / "cut.jpg")


def _png(width: int, height: int, raw: bytes, interlaced: bool = False, colour_type: int = 0) -> bytes:
    """A PNG built by hand (8-bit): ``raw`` is the filtered scanlines, compressed as one IDAT."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour_type, 0, 0, int(interlaced))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def test_an_interlaced_png_of_odd_size_loads(tmp_path):
    """Adam7's seven passes, each row with its filter byte: the size check must count them as libpng does."""
    from llha_cli.image_files import png_raw_size

    w, h = 37, 21
    need = png_raw_size(w, h, 8, 0, True)
    (tmp_path / "i.png").write_bytes(_png(w, h, bytes(need), interlaced=True))
    assert load_image(tmp_path / "i.png").size == (w, h)
    (tmp_path / "short.png").write_bytes(_png(w, h, bytes(need - 1), interlaced=True))
    with pytest.raises(ImageError, match=f"short.png: truncated PNG image data \\({need - 1} of the {need} bytes"):
        load_image(tmp_path / "short.png")


@pytest.mark.parametrize(
    "damage, needle",
    [
        ("crc", "corrupt PNG file \\(chunk 'IDAT' fails its CRC\\)"),
        ("inflate", "corrupt PNG image data"),
        ("claims", "truncated PNG image data \\(1220 of the 900030000 bytes its 30000x30000 header needs\\)"),
    ],
)
def test_a_broken_png_is_one_error_and_nothing_on_stderr(tmp_path, capfd, damage, needle):
    """libpng prints its own complaint to stderr: such a file is refused before it reaches libpng."""
    import zlib

    raw = bytes(20 * (1 + 60))
    png = bytearray(_png(60, 20, raw))
    at = png.index(b"IDAT") + 4
    if damage == "crc":
        png[at + 3] ^= 0xFF
    elif damage == "inflate":  # the stream broken, the CRC made to match: only inflating finds it
        body = bytearray(zlib.compress(raw))
        body[2:8] = b"\xff" * 6
        png = bytearray(_png(60, 20, b"")[: png.index(b"IDAT") - 4])
        png += len(body).to_bytes(4, "big") + b"IDAT" + body + zlib.crc32(b"IDAT" + body).to_bytes(4, "big")
        png += (0).to_bytes(4, "big") + b"IEND" + zlib.crc32(b"IEND").to_bytes(4, "big")
    else:
        png = bytearray(_png(30000, 30000, raw))
    (tmp_path / "bad.png").write_bytes(bytes(png))
    with pytest.raises(ImageError, match=f"bad.png: {needle}") as e:
        load_image(tmp_path / "bad.png")
    assert "\n" not in str(e.value)
    assert capfd.readouterr().err == ""


def test_header_size_reads_jpeg_and_png_without_decoding(tmp_path, texture):
    from llha_cli.image_files import header_size
    from llha_cli.self_calibration import camera_key

    jpg = cv2.imencode(".jpg", texture)[1].tobytes()
    thumb = cv2.imencode(".jpg", texture[:32, :48])[1].tobytes()  # a thumbnail's frame header comes first in the file
    app1 = b"Exif\x00\x00" + thumb
    with_thumb = jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:]
    assert header_size(jpg) == header_size(with_thumb) == (160, 120)  # (width, height): the main image's
    assert header_size(cv2.imencode(".png", texture[:, :100])[1].tobytes()) == (100, 120)
    assert header_size(b"plain text") is None and header_size(jpg[:4]) is None
    cv2.imwrite(str(tmp_path / "a.bmp"), texture)  # other formats are decoded for their size
    (tmp_path / "a.jpg").write_bytes(with_thumb)
    assert camera_key(tmp_path / "a.jpg") == camera_key(tmp_path / "a.bmp") == (160, 120)
    tiff = b"II*\x00\x08\x00\x00\x00" + b"\x01\x00" + b"\x12\x01\x03\x00\x01\x00\x00\x00\x06\x00\x00\x00" + b"\x00" * 4
    app1 = b"Exif\x00\x00" + tiff  # orientation 6: the image decodes turned by 90 degrees
    (tmp_path / "rot.jpg").write_bytes(jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:])
    assert camera_key(tmp_path / "rot.jpg") == load_image(tmp_path / "rot.jpg").size == (120, 160)
    assert camera_key(tmp_path / "missing.jpg") is None
    import struct
    import zlib

    png = cv2.imencode(".png", texture)[1].tobytes()
    exif = tiff  # orientation 6 in a PNG's eXIf chunk, which the decoder applies too
    chunk = struct.pack(">I", len(exif)) + b"eXIf" + exif + struct.pack(">I", zlib.crc32(b"eXIf" + exif))
    (tmp_path / "rot.png").write_bytes(png[:33] + chunk + png[33:])
    assert camera_key(tmp_path / "rot.png") == load_image(tmp_path / "rot.png").size
    bmp = bytearray(cv2.imencode(".bmp", texture)[1].tobytes())
    bmp[18:26] = struct.pack("<ii", 40000, 40000)  # a header no decoder takes: no size, no exception
    (tmp_path / "huge.bmp").write_bytes(bytes(bmp))
    assert camera_key(tmp_path / "huge.bmp") is None
