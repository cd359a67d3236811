"""The cases of issue 17, each as the user met it: a one-line error naming the file or
option, or a correct result with a warning; never a traceback, an overwritten input or a
silently wrong answer."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys

import cv2
import numpy as np
import pytest
from conftest import REPO, _cli_env, random_texture


def _one_line_error(proc, *needles):
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    for n in needles:
        assert n in errors[0], proc.stderr


@pytest.fixture(scope="module")
def leuven(example_dir):
    return example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"


@pytest.mark.parametrize("robust", ["none", "ransac", "magsac", "auto"])
def test_the_same_photo_twice_is_panoramic_with_a_warning(run_cli, leuven, robust):
    a, _, K = leuven  # case 1: no essential matrix fits (no baseline); a pure rotation does
    proc = run_cli("match", a, a, "--K", K, "--robust", robust, "--json", "-q")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["geometry"]["config"] == "panoramic" and not doc["geometry"]["translation_determined"]
    assert doc["pose"]["rotation_angle_deg"] < 0.5
    assert any("undetermined" in w for w in doc["warnings"])


def test_unrelated_photos_are_not_verified(run_cli, leuven, tmp_path):
    a, _, K = leuven  # case 2
    other = tmp_path / "texture.png"
    cv2.imwrite(str(other), random_texture(563, 751, seed=5))
    db = tmp_path / "u.db"
    proc = run_cli("match", a, other, "--K", K, "--json", "-q", "--colmap-db", db)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["verified"] is False and doc["geometry"]["config"] == "degenerate"
    assert any("not verified" in w for w in doc["warnings"])
    con = sqlite3.connect(db)
    assert con.execute("SELECT rows, config FROM two_view_geometries").fetchone() == (0, 1)  # no inliers, degenerate
    con.close()
    reg = run_cli("register", a, other, "--json", "-q")
    assert reg.returncode == 0 and json.loads(reg.stdout)["verified"] is False
    good = json.loads(run_cli("match", *leuven[:2], "--K", K, "--json", "-q").stdout)
    assert good["verified"] is True and good["geometry"]["config"] != "degenerate"


@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--keep-logit", "nan", "--keep-logit nan"),  # case 3
        ("--keep-logit", "inf", "--keep-logit inf"),
        ("--threshold", "nan", "--keep-logit nan"),  # the deprecated spelling is checked the same way
        ("--ransac-threshold", "nan", "--ransac-threshold nan"),
        ("--seed", "99999999999999999999", "--seed"),  # case 4
        ("--seed", "-1", "--seed"),
    ],
)
def test_out_of_range_options_are_one_line_errors(run_cli, leuven, option, value, needle):
    a, b, K = leuven
    _one_line_error(run_cli("match", a, b, "--K", K, option, value), needle)


def test_an_unknown_colmap_inlier_source_is_one_line(run_cli, leuven, tmp_path):
    a, b, K = leuven
    out = tmp_path / "out"
    proc = run_cli("batch", a.parent, "--out-dir", out, "--colmap-db", tmp_path / "db.db",
                   "--colmap-inliers", "essential")  # fmt: skip
    _one_line_error(proc, "--colmap-inliers 'essential'", "fundamental")
    assert not (tmp_path / "db.db").exists() and not out.exists()


def test_stdout_on_a_full_disk_is_one_line(leuven):
    a, b, K = leuven  # case 5
    if not __import__("os").path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "llha_cli", "match", str(a), str(b), "--K", str(K), "--json", "-q"],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            env=_cli_env(),
            cwd=REPO,
            timeout=120,
        )
    _one_line_error(proc, "stdout")


@pytest.mark.parametrize("option", ["--draw", "--colmap-db"])
def test_an_output_that_is_an_input_is_refused(run_cli, leuven, tmp_path, option):
    a, b, K = leuven  # case 6
    b2 = tmp_path / "b.jpg"
    shutil.copy(b, b2)
    before = b2.read_bytes()
    _one_line_error(run_cli("match", a, b2, "--K", K, option, b2), str(b2), "input image")
    assert b2.read_bytes() == before


def test_a_far_off_principal_point_is_warned(run_cli, leuven):
    a, b, _ = leuven  # case 11
    proc = run_cli("match", a, b, "--K", "651,651,5000,-3000", "--json")
    assert proc.returncode == 0, proc.stderr
    assert any("principal point" in w for w in json.loads(proc.stdout)["warnings"])


def test_colmap_camera_and_geometry_always_agree(run_cli, leuven, tmp_path):
    a, b, K = leuven  # case 12
    db = tmp_path / "m.db"
    assert run_cli("match", a, b, "--K", K, "--colmap-db", db, "-q").returncode == 0
    _one_line_error(
        run_cli("match", a, b, "--K", "700,700,375,281", "--colmap-db", db, "-q"), str(db), "other intrinsics"
    )
    con = sqlite3.connect(db)
    params = np.frombuffer(con.execute("SELECT params FROM cameras").fetchone()[0], np.float64)
    con.close()
    K0 = np.loadtxt(K)
    assert np.isclose(params[0], K0[0, 0])  # the first camera, still with the geometry it was stored with


def test_nan_weights_are_named_as_corrupt(run_cli, leuven, tmp_path, test_weights):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    with safe_open(str(test_weights), "np") as f:
        meta = f.metadata()
    tensors = {
        k: np.full_like(v, np.nan) if v.dtype.kind == "f" else v for k, v in load_file(str(test_weights)).items()
    }
    bad = tmp_path / "nan.safetensors"
    save_file(tensors, str(bad), metadata=meta)  # case 13
    a, b, K = leuven
    _one_line_error(run_cli("match", a, b, "--K", K, "--weights", bad), str(bad), "NaN")


def test_colmap_camera_setting(run_cli, leuven, tmp_path):
    a, b, K = leuven
    db = tmp_path / "m.db"
    _one_line_error(
        run_cli("match", a, b, "--K", K, "--colmap-db", db, "--colmap-camera", "fisheye"), "--colmap-camera"
    )
    assert not db.exists()
    assert run_cli("match", a, b, "--K", K, "--colmap-db", db, "--colmap-camera", "as-given", "-q").returncode == 0
    con = sqlite3.connect(db)
    assert con.execute("SELECT model FROM cameras").fetchone()[0] == 1  # PINHOLE, as given
    con.close()


def test_a_non_sqlite_colmap_db_is_not_replaced(run_cli, leuven, tmp_path):
    a, b, K = leuven
    db = tmp_path / "x.db"
    db.write_bytes(b"x")
    _one_line_error(run_cli("match", a, b, "--K", K, "--colmap-db", db, "-q"), str(db), "not an SQLite")
    assert db.read_bytes() == b"x"


def test_a_2x2_matrix_is_not_read_as_fx_fy_cx_cy(run_cli, leuven, tmp_path):
    a, b, _ = leuven
    k = tmp_path / "K.txt"
    k.write_text("700 0\n0 700\n")
    _one_line_error(run_cli("match", a, b, "--K", k), str(k), "3x3")


def test_a_broken_yaml_K_names_the_file_without_opencv_text(run_cli, leuven, tmp_path):
    a, b, _ = leuven
    k = tmp_path / "K.yaml"
    k.write_text("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: [3\n")
    proc = run_cli("match", a, b, "--K", k)
    _one_line_error(proc, str(k))
    assert "Assertion" not in proc.stderr and "OpenCV(" not in proc.stderr


def test_torch_backend_without_torch_names_the_extra(leuven):
    a, b, K = leuven  # a light install: what users run needs no torch, asking for it says which extra
    code = (
        "import sys\n"
        "import llha_cli.checkpoint as c\n"
        "c.torch_available = lambda: False  # as in an install without the train extra\n"
        "from llha_cli.cli import main\n"
        "sys.argv = ['llha'] + sys.argv[1:]\n"
        "main()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, "match", str(a), str(b), "--K", str(K), "--backend", "torch"],
        capture_output=True,
        text=True,
        env=_cli_env(),
        cwd=REPO,
        timeout=120,
    )
    _one_line_error(proc, "--backend torch", "llha[train]")


def test_old_option_names_work_for_one_release_with_a_deprecation_line(run_cli, leuven):
    a, b, K = leuven
    new = run_cli("register", a, b, "--transform-threshold", "3", "--keep-logit", "0", "--json", "-q")
    old = run_cli("register", a, b, "--threshold-px", "3", "--threshold", "0", "--json")
    assert new.returncode == old.returncode == 0, old.stderr
    assert "--transform-threshold" in old.stderr and "--keep-logit" in old.stderr and "deprecated" in old.stderr
    assert json.loads(new.stdout)["transform"] == json.loads(old.stdout)["transform"]
