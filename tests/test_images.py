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


def test_a_corrupt_png_is_one_error_and_nothing_else_on_stderr(tmp_path, texture, capfd):
    png = bytearray(cv2.imencode(".png", texture)[1].tobytes())
    start = png.index(b"IDAT") + 8
    png[start : start + 64] = bytes(range(64))  # compressed data broken, chunk structure intact
    (tmp_path / "bad.png").write_bytes(bytes(png))
    with pytest.raises(ImageError, match="bad.png: not a readable image") as e:
        load_image(tmp_path / "bad.png")
    assert "\n" not in str(e.value)
    assert capfd.readouterr().err == ""  # libpng's own complaint is in the error, not on stderr
