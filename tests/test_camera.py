import struct

import cv2
import numpy as np
import pytest

from llha_cli.camera import (
    IntrinsicsError,
    default_intrinsics,
    load_intrinsics,
    prior_intrinsics,
    read_intrinsics_file,
)
from llha_cli.exif import FULL_FRAME_DIAGONAL_MM, read_exif_focal

K_REF = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])


def test_text_matrix_file(tmp_path):
    p = tmp_path / "K.txt"
    p.write_text("# intrinsics\n500 0 320\n0 510 240\n0 0 1\n")
    intr = load_intrinsics(p)
    np.testing.assert_array_equal(intr.K, K_REF)
    assert intr.source == "file" and intr.origin == str(p) and intr.distortion is None


def test_nine_numbers_on_one_line(tmp_path):
    p = tmp_path / "K9.txt"
    p.write_text("500, 0, 320, 0, 510, 240, 0, 0, 1\n")
    np.testing.assert_array_equal(read_intrinsics_file(p).K, K_REF)


@pytest.mark.parametrize("text", ["500,510,320,240", "500 0 320 0 510 240 0 0 1", "[500, 510, 320, 240]"])
def test_inline(text):
    intr = load_intrinsics(text)
    np.testing.assert_array_equal(intr.K, K_REF)
    assert intr.source == "inline"


def test_array_input():
    intr = load_intrinsics(K_REF)
    np.testing.assert_array_equal(intr.K, K_REF)
    assert intr.source == "inline"


def test_opencv_yaml_with_distortion(tmp_path):
    p = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", K_REF)
    fs.write("distortion_coefficients", np.array([[0.1, -0.05, 0.001, 0.002, 0.0]]))
    fs.release()
    intr = load_intrinsics(p)
    np.testing.assert_allclose(intr.K, K_REF)
    np.testing.assert_allclose(intr.distortion, [0.1, -0.05, 0.001, 0.002, 0.0])


def test_opencv_yaml_plain_sequence_node(tmp_path):
    p = tmp_path / "k.yaml"
    p.write_text("%YAML:1.0\nK: [500, 0, 320, 0, 510, 240, 0, 0, 1]\n")
    np.testing.assert_allclose(load_intrinsics(p).K, K_REF)


def test_opencv_xml(tmp_path):
    p = tmp_path / "calib.xml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("K", K_REF)
    fs.release()
    np.testing.assert_allclose(load_intrinsics(p).K, K_REF)


COLMAP_TXT = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
1 SIMPLE_PINHOLE 640 480 500 320.5 240.5
2 PINHOLE 640 480 500 510 320.5 240.5
3 SIMPLE_RADIAL 640 480 500 320.5 240.5 0.01
4 RADIAL 640 480 500 320.5 240.5 0.01 -0.002
5 OPENCV 640 480 500 510 320.5 240.5 -0.2 0.05 0.001 -0.002
6 FULL_OPENCV 640 480 500 510 320.5 240.5 0 0 0 0 0 0 0 0
"""


@pytest.fixture
def colmap_file(tmp_path):
    p = tmp_path / "cameras.txt"
    p.write_text(COLMAP_TXT)
    return p


@pytest.mark.parametrize(
    "cid,model,fy,dist",
    [
        (1, "SIMPLE_PINHOLE", 500, None),
        (2, "PINHOLE", 510, None),
        (3, "SIMPLE_RADIAL", 500, [0.01, 0, 0, 0]),
        (4, "RADIAL", 500, [0.01, -0.002, 0, 0]),
        (5, "OPENCV", 510, [-0.2, 0.05, 0.001, -0.002]),
    ],
)
def test_colmap_models(colmap_file, cid, model, fy, dist):
    intr = load_intrinsics(colmap_file, camera_id=cid)
    # COLMAP's pixel centres are at +0.5: principal point (320.5, 240.5) is OpenCV's (320, 240)
    np.testing.assert_allclose(intr.K, [[500, 0, 320], [0, fy, 240], [0, 0, 1]])
    assert intr.model == model and intr.camera_id == cid and intr.size == (640, 480)
    if dist is None:
        assert intr.distortion is None
    else:
        np.testing.assert_allclose(intr.distortion, dist)


def test_colmap_default_is_first_camera(colmap_file):
    intr = load_intrinsics(colmap_file)
    assert intr.camera_id == 1
    assert any("--camera-id" in n for n in intr.notes)  # several cameras: says which was used


def test_colmap_opencv_undistortion_matches_cv2(colmap_file):
    intr = load_intrinsics(colmap_file, camera_id=5)
    pts = np.array([[100.0, 50.0], [600.0, 400.0], [320.0, 240.0]])
    K = np.array([[500, 0, 320], [0, 510, 240], [0, 0, 1.0]])
    dist = np.array([-0.2, 0.05, 0.001, -0.002])
    expected = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    undistorted = intr.undistort(pts)
    np.testing.assert_allclose(undistorted, expected, atol=0.01)  # cv2's default stops after 5 iterations
    # and it really is the inverse of the distortion model
    x = (undistorted - K[:2, 2]) / [500, 510]
    r2 = (x**2).sum(1)
    radial = 1 + dist[0] * r2 + dist[1] * r2**2
    xd = x[:, 0] * radial + 2 * dist[2] * x[:, 0] * x[:, 1] + dist[3] * (r2 + 2 * x[:, 0] ** 2)
    yd = x[:, 1] * radial + dist[2] * (r2 + 2 * x[:, 1] ** 2) + 2 * dist[3] * x[:, 0] * x[:, 1]
    np.testing.assert_allclose(np.c_[xd * 500 + 320, yd * 510 + 240], pts, atol=1e-6)


def test_intrinsics_scale_to_image_size(colmap_file):
    intr = load_intrinsics(colmap_file, camera_id=2).for_image_size(320, 240)
    np.testing.assert_allclose(intr.K, [[250, 0, 159.75], [0, 255, 119.75], [0, 0, 1]])
    assert any("scaled" in n for n in intr.notes)


# ------------------------------------------------------------------ errors ---


@pytest.mark.parametrize(
    "content,needle",
    [
        ("focal length five hundred\n", "not an intrinsics file"),
        ("500 0 320\n0 500 240\n0 0 0\n", "not an intrinsics matrix"),
        ("1 2 3\n2 4 6\n0 0 1\n", "not an intrinsics matrix"),
        ("-500 0 320\n0 500 240\n0 0 1\n", "non-positive focal"),
        ("500 0 320 0 500 240\n", "got 6"),
        ("500 0 320\n0 500 240\n1 0 1\n", "not an intrinsics matrix"),
    ],
)
def test_bad_text_files(tmp_path, content, needle):
    p = tmp_path / "K.txt"
    p.write_text(content)
    with pytest.raises(IntrinsicsError, match=needle) as e:
        load_intrinsics(p)
    assert str(p) in str(e.value)


def test_missing_and_directory(tmp_path):
    with pytest.raises(IntrinsicsError, match="not found"):
        load_intrinsics(tmp_path / "nothere.txt")
    with pytest.raises(IntrinsicsError, match="directory"):
        read_intrinsics_file(tmp_path)


@pytest.mark.parametrize(
    "text,needle",
    [
        ("500,510,320,240,1", "got 5"),
        ("0,500,320,240", "non-positive"),
        ("0.1,0.1,320,240", "implausible intrinsics"),  # normalised units, not pixels
        ("1e300,1e300,320,240", "implausible intrinsics"),  # would overflow every later product
        ("500,500,1e200,240", "implausible intrinsics"),
    ],
)
def test_bad_inline(text, needle):
    with pytest.raises(IntrinsicsError, match=needle) as e:
        load_intrinsics(text, what="--K2")
    assert "--K2" in str(e.value)


def test_colmap_errors(colmap_file, tmp_path):
    with pytest.raises(IntrinsicsError, match="unsupported COLMAP camera model 'FULL_OPENCV'"):
        load_intrinsics(colmap_file, camera_id=6)
    with pytest.raises(IntrinsicsError, match="no camera with id 9"):
        load_intrinsics(colmap_file, camera_id=9)
    p = tmp_path / "cams.txt"
    p.write_text("1 PINHOLE 640 480 500 510 320\n")
    with pytest.raises(IntrinsicsError, match="needs 4 parameters"):
        load_intrinsics(p)
    p.write_text("1 PINHOLE 640 480 500 -510 320 240\n")
    with pytest.raises(IntrinsicsError, match="non-positive"):
        load_intrinsics(p)


def test_yaml_errors(tmp_path):
    p = tmp_path / "bad.yml"
    p.write_text("%YAML:1.0\nsomething_else: 3\n")
    with pytest.raises(IntrinsicsError, match="no camera_matrix"):
        load_intrinsics(p)
    p.write_text("%YAML:1.0\nK: [1, 2\n")
    with pytest.raises(IntrinsicsError, match=str(p)):
        load_intrinsics(p)


# -------------------------------------------------------------------- EXIF ---


def _jpeg_with_exif(tmp_path, entries: list[tuple[int, int, bytes]], size=(300, 200)) -> str:
    """A JPEG whose APP1 Exif sub-IFD holds ``entries`` (tag, type, packed value)."""
    n = len(entries)
    exif_ifd = 8 + 18  # after the header and a one-entry IFD0
    data_start = exif_ifd + 2 + 12 * n + 4
    body, extra = b"", b""
    for tag, typ, value in entries:
        if len(value) <= 4:
            body += struct.pack("<HHI", tag, typ, 1) + value.ljust(4, b"\0")
        else:
            body += struct.pack("<HHII", tag, typ, 1, data_start + len(extra))
            extra += value
    tiff = b"II" + struct.pack("<HI", 42, 8)
    tiff += struct.pack("<H", 1) + struct.pack("<HHII", 0x8769, 4, 1, exif_ifd) + struct.pack("<I", 0)
    tiff += struct.pack("<H", n) + body + struct.pack("<I", 0) + extra
    app1 = b"\xff\xe1" + struct.pack(">H", len(tiff) + 8) + b"Exif\0\0" + tiff
    ok, jpg = cv2.imencode(".jpg", np.full((size[1], size[0], 3), 128, np.uint8))
    path = tmp_path / "exif.jpg"
    path.write_bytes(jpg.tobytes()[:2] + app1 + jpg.tobytes()[2:])
    return str(path)


def test_exif_35mm_equivalent(tmp_path):
    path = _jpeg_with_exif(tmp_path, [(0xA405, 3, struct.pack("<H", 28))])
    assert read_exif_focal(path).focal_35mm == 28
    intr = default_intrinsics(path, 300, 200)
    assert intr.source == "exif"
    assert intr.K[0, 0] == pytest.approx(28 * np.hypot(300, 200) / FULL_FRAME_DIAGONAL_MM)
    np.testing.assert_allclose(intr.K[:2, 2], [149.5, 99.5])
    assert cv2.imread(path) is not None  # still a valid JPEG


def test_exif_focal_plane_resolution(tmp_path):
    entries = [
        (0x920A, 5, struct.pack("<II", 50, 10)),  # 5 mm
        (0xA20E, 5, struct.pack("<II", 200, 1)),  # 200 px / mm
        (0xA210, 3, struct.pack("<H", 4)),
    ]  # unit: mm
    intr = default_intrinsics(_jpeg_with_exif(tmp_path, entries), 300, 200)
    assert intr.source == "exif" and intr.K[0, 0] == pytest.approx(1000.0)


def test_no_exif_gives_prior(tmp_path):
    p = tmp_path / "plain.png"
    cv2.imwrite(str(p), np.zeros((200, 300), np.uint8))
    intr = default_intrinsics(p, 300, 200)
    assert intr.source == "prior" and intr.K[0, 0] == pytest.approx(360.0)
    assert intr.notes and "--K" in intr.notes[0]
    np.testing.assert_allclose(prior_intrinsics(300, 200).K, intr.K)


def test_example_has_exif_focal(example_dir):
    intr = default_intrinsics(example_dir / "leuvenA.jpg", 751, 563)
    K = load_intrinsics(example_dir / "K.txt").K
    assert intr.source == "exif" and abs(intr.K[0, 0] / K[0, 0] - 1) < 0.1
