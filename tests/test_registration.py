"""Registration: the robust 2D fits, the corner metric, the overlays, and the end-to-end
``Matcher.register`` / ``llha register`` on a warp with exact truth."""

import json

import cv2
import numpy as np
import pytest

from llha_cli.registration import checkerboard, corner_error, fit_affine, fit_homography, transfer_error, warp_onto

H_TRUE = np.array([[0.95, 0.12, 20.0], [-0.1, 1.02, -15.0], [2e-5, -3e-5, 1.0]])


def _points(rng, H, n=200, outliers=100):
    src = rng.uniform(0, 600, (n + outliers, 2))
    p = np.c_[src, np.ones(len(src))] @ H.T
    dst = p[:, :2] / p[:, 2:]
    dst[n:] = rng.uniform(0, 600, (outliers, 2))
    return src, dst


@pytest.mark.parametrize("fit, H", [(fit_homography, H_TRUE), (fit_affine, np.vstack([H_TRUE[:2], [0, 0, 1]]))])
def test_fits_recover_the_transform_despite_outliers(fit, H):
    rng = np.random.default_rng(0)
    src, dst = _points(rng, H)
    est, inliers = fit(src, dst, 2.0)
    assert corner_error(est, H, 640, 480) < 0.05
    assert inliers[:200].all() and inliers[200:].mean() < 0.05
    assert transfer_error(est, src[:200], dst[:200]).max() < 0.05


def test_fits_return_none_on_too_few_or_degenerate_points():
    assert fit_homography(np.zeros((3, 2)), np.zeros((3, 2)), 2.0) is None
    assert fit_affine(np.zeros((2, 2)), np.zeros((2, 2)), 2.0) is None
    assert corner_error(np.eye(3), np.eye(3), 100, 100) == 0.0


def test_checkerboard_alternates_squares():
    a = np.zeros((100, 100, 3), np.uint8)
    b = np.full((100, 100, 3), 200, np.uint8)
    cb = checkerboard(a, b, tile=25)
    assert cb[10, 10, 0] == 200 and cb[10, 35, 0] == 0 and cb[35, 10, 0] == 0 and cb[35, 35, 0] == 200
    with pytest.raises(ValueError):
        checkerboard(a, b[:50], tile=25)
    assert warp_onto(b, np.eye(3), (100, 100)).shape == b.shape


@pytest.fixture(scope="module")
def warped_example(example_dir, tmp_path_factory):
    img = cv2.imread(str(example_dir / "leuvenA.jpg"))
    h, w = img.shape[:2]
    folder = tmp_path_factory.mktemp("reg")
    cv2.imwrite(str(folder / "src.png"), img)
    cv2.imwrite(str(folder / "dst.png"), cv2.warpPerspective(img, H_TRUE, (w, h)))
    return folder / "src.png", folder / "dst.png", (w, h)


def test_matcher_register_finds_the_warp(warped_example):
    from llha_cli.pipeline import Matcher

    src, dst, (w, h) = warped_example
    for model in ("homography", "affine"):
        r = Matcher(max_keypoints=1000).register(src, dst, model)
        assert r.model == model and r.H.shape == (3, 3) and r.num_inliers > 100
        assert r.inliers[~r.network_inliers].sum() == 0  # fitted to the network-kept matches
        limit = 1.0 if model == "homography" else 30.0  # the truth is projective: an affine fit is approximate
        assert corner_error(r.H, H_TRUE, w, h) < limit, model
    assert set(r.to_dict()) >= {"transform", "counts", "matches", "inliers", "settings", "timings"}


@pytest.mark.parametrize("threshold", [-1.0, 0.0, float("nan"), "2", True])
def test_register_refuses_a_threshold_that_is_no_pixel_distance(warped_example, threshold):
    from llha_cli.errors import ConfigError
    from llha_cli.pipeline import Matcher

    src, dst, _ = warped_example
    with pytest.raises(ConfigError, match="threshold_px .*: must be a positive number of pixels"):
        Matcher(max_keypoints=200).register(src, dst, "homography", threshold_px=threshold)


def test_cli_register_writes_json_warp_and_checkerboard(run_cli, warped_example, tmp_path):
    src, dst, (w, h) = warped_example
    proc = run_cli(
        "register",
        src,
        dst,
        "--model",
        "homography",
        "--out",
        tmp_path / "r.json",
        "--warp",
        tmp_path / "w.png",
        "--checkerboard",
        tmp_path / "c.png",
        "--tile",
        32,
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc == json.loads((tmp_path / "r.json").read_text())
    assert corner_error(np.array(doc["transform"]["H"]), H_TRUE, w, h) < 1.0
    for name in ("w.png", "c.png"):
        assert cv2.imread(str(tmp_path / name)).shape == (h, w, 3)
    bad = run_cli("register", src, dst, "--model", "similarity")
    assert bad.returncode == 2 and "similarity" in bad.stderr and "Traceback" not in bad.stderr


def test_batch_registers_pairs_with_either_engine(run_cli, warped_example, tmp_path):
    src, dst, (w, h) = warped_example
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{src} {dst}\n{src} {src}\n")
    out = tmp_path / "out"
    proc = run_cli("batch", "--pairs", pairs, "--out-dir", out, "--register", "homography", "-q")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert [s["model"] for s in lines] == ["homography", "homography"]
    assert corner_error(np.array(lines[0]["H"]), H_TRUE, w, h) < 1.0
    assert corner_error(np.array(lines[1]["H"]), np.eye(3), w, h) < 0.5
    doc = json.loads((out / lines[0]["result"]).read_text())
    assert doc["transform"]["H"] == lines[0]["H"]
    again = run_cli("batch", "--pairs", pairs, "--out-dir", out, "--register", "homography", "-q", "--resume")
    assert again.returncode == 0 and all(
        json.loads(x)["resumed"] for x in (out / "summary.jsonl").read_text().splitlines()
    )
    matched = run_cli("batch", "--pairs", pairs, "--out-dir", out, "-q", "--resume")  # another kind: recomputed
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert matched.returncode == 0 and not any(s["resumed"] for s in lines) and "pose_method" in lines[0]
    bad = run_cli(
        "batch", "--pairs", pairs, "--out-dir", out, "--register", "homography", "--colmap-db", tmp_path / "db.db"
    )
    assert bad.returncode == 2 and "--colmap-db" in bad.stderr


def test_model_names_are_one_list():
    from llha_cli.defaults import REGISTRATION_MODELS
    from llha_cli.registration import TRANSFORMS

    assert tuple(TRANSFORMS) == REGISTRATION_MODELS


def test_match_and_register_documents_share_one_header(example_dir):
    """One result type: the same header fields (version, kind, sizes, weights, settings,
    counts, verified, warnings, timings) whatever the payload."""
    from llha_cli import Matcher

    m = Matcher()
    a, b = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg"
    match_doc = m.match(a, b, example_dir / "K.txt").to_dict(arrays=False)
    reg_doc = m.register(a, b).to_dict(arrays=False)
    from llha_cli.scoring import PairResult

    header = set(PairResult.HEADER_KEYS)
    assert header <= set(match_doc) and header <= set(reg_doc)
    assert (match_doc["kind"], reg_doc["kind"]) == ("match", "register")
    for key in ("llha_version", "weights"):
        assert match_doc[key] == reg_doc[key]
    assert match_doc["image1"] == reg_doc["image1"]  # processed_size included
    assert set(reg_doc) - header == {"transform"} and {"pose", "geometry", "intrinsics"} <= set(match_doc) - header
