"""The library API on generated pairs (in-process; the CLI tests run the real command)."""

import json

import cv2
import numpy as np
import pytest

from llha_cli import Matcher, MatchResult, match_pair
from llha_cli.camera import load_intrinsics
from llha_cli.defaults import DEFAULT_ROBUST
from llha_cli.errors import ConfigError
from llha_cli.geometry import rotation_error_deg, translation_error_deg
from llha_cli.images import ImageError
from llha_cli.io.results import write_npz, write_result
from llha_cli.pipeline import PipelineError
from llha_cli.robust import poselib_available, resolve_robust

pytestmark = pytest.mark.usefixtures("single_thread_torch")


@pytest.fixture(scope="module")
def matcher(test_weights):
    # an untrained network: keep every match so the checks are about the geometry path
    return Matcher(test_weights, threshold=-1e9, max_keypoints=1000)


@pytest.fixture(scope="module")
def corner_result(matcher, corner_pair) -> MatchResult:
    return matcher.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])


def test_result_shapes_and_invariants(corner_result, corner_pair):
    r = corner_result
    n1, n2, m = len(r.keypoints1), len(r.keypoints2), len(r.matches)
    assert r.keypoints1.shape == (n1, 2) and r.keypoints2.shape == (n2, 2) and r.keypoints1.dtype == np.float32
    assert r.matches.shape == (m, 2) and m == n1 and r.matches[:, 1].max() < n2
    assert r.scores.shape == (m,) and r.network_inliers.shape == (m,) and r.inliers.shape == (m,)
    assert not np.any(r.inliers & ~r.network_inliers)  # final inliers lie within the kept set
    assert r.E.shape == r.F.shape == r.R.shape == (3, 3) and r.t.shape == (3,)
    assert np.linalg.norm(r.t) == pytest.approx(1) and np.linalg.norm(r.E) == pytest.approx(1)
    np.testing.assert_allclose(r.R @ r.R.T, np.eye(3), atol=1e-9)
    assert r.pose_method == resolve_robust(DEFAULT_ROBUST) and r.pose_fallback is None
    assert set(r.timings) == {"load", "sift", "matching", "network", "pose", "total"}
    assert r.intrinsics1.source == "inline" and r.intrinsics2 is r.intrinsics1
    assert r.image_size1 == (480, 360) and len(r.weights_sha256) == 64


def test_known_motion_recovered(corner_result, corner_pair):
    assert rotation_error_deg(corner_result.R, corner_pair["R"]) < 2.0
    assert translation_error_deg(corner_result.t, corner_pair["t"]) < 5.0
    assert corner_result.inlier_ratio > 0.3


def test_fundamental_matches_inliers(corner_result):
    r = corner_result
    inl = r.matches[r.inliers]
    p1 = np.c_[r.keypoints1[inl[:, 0]], np.ones(len(inl))]
    p2 = np.c_[r.keypoints2[inl[:, 1]], np.ones(len(inl))]
    Fp1 = p1 @ r.F.T
    dist = np.abs((p2 * Fp1).sum(1)) / np.hypot(Fp1[:, 0], Fp1[:, 1])  # point-to-epipolar-line, px
    assert np.median(dist) < 1.0


def test_to_dict_is_json(corner_result):
    doc = json.loads(json.dumps(corner_result.to_dict()))
    assert doc["counts"]["matches"] == len(doc["matches"]) == len(doc["scores"]) == len(doc["inliers"])
    assert doc["intrinsics"]["K1"]["source"] == "inline"
    assert "keypoints1" not in corner_result.to_dict(arrays=False)


def test_deterministic(matcher, corner_pair, corner_result):
    again = matcher.match(corner_pair["a"], corner_pair["b"], corner_pair["K"]).to_dict()
    first = corner_result.to_dict()
    first.pop("timings"), again.pop("timings")
    assert first == again


def test_downscale_reports_original_pixels(test_weights, corner_pair, corner_result):
    small = Matcher(test_weights, threshold=-1e9, max_keypoints=1000, max_size=240)
    r = small.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])
    assert r.processed_size1 == (240, 180) and r.image_size1 == (480, 360)
    assert r.keypoints1[:, 0].max() > 300  # original coordinates, not the 240-px image's
    np.testing.assert_array_equal(r.intrinsics1.K, corner_pair["K"])
    assert rotation_error_deg(r.R, corner_pair["R"]) < 3.0


def test_robust_network_uses_network_inliers(test_weights, corner_pair):
    r = Matcher(test_weights, robust="network", max_keypoints=500).match(
        corner_pair["a"], corner_pair["b"], corner_pair["K"]
    )
    assert r.pose_method == "network" and r.settings["robust"] == "network"
    np.testing.assert_array_equal(r.inliers, r.network_inliers)
    np.testing.assert_array_equal(r.network_inliers, r.scores > 0)


def test_robust_none_is_deterministic_and_within_the_kept_set(test_weights, corner_pair):
    m = Matcher(test_weights, robust="none", max_keypoints=500)
    a = m.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])
    b = m.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])
    assert a.pose_method == "none" and a.settings["robust"] == "none"
    assert np.array_equal(a.R, b.R) and np.array_equal(a.inliers, b.inliers)
    assert not np.any(a.inliers & ~a.network_inliers)


def test_fallback_when_network_keeps_nothing(test_weights, corner_pair):
    r = Matcher(test_weights, threshold=1e9, max_keypoints=500).match(
        corner_pair["a"], corner_pair["b"], corner_pair["K"]
    )
    used = resolve_robust(DEFAULT_ROBUST)
    assert r.pose_method == "none" and used in r.pose_fallback and r.num_network_inliers == 0
    assert any(used in w for w in r.warnings)


@pytest.mark.skipif(not poselib_available(), reason="poselib extra not installed")
def test_poselib(test_weights, corner_pair):
    r = Matcher(test_weights, robust="poselib", threshold=-1e9, max_keypoints=1000).match(
        corner_pair["a"], corner_pair["b"], corner_pair["K"]
    )
    assert r.pose_method == "poselib" and rotation_error_deg(r.R, corner_pair["R"]) < 2.0


def test_arrays_and_match_pair(test_weights, corner_pair):
    a = cv2.imread(str(corner_pair["a"]))
    b = cv2.imread(str(corner_pair["b"]), cv2.IMREAD_GRAYSCALE)
    r = match_pair(a, b, weights=test_weights, max_keypoints=300, threshold=-1e9, uncalibrated="prior")
    assert r.intrinsics1.source == "prior" and r.intrinsics1.K[0, 0] == pytest.approx(1.2 * 480)
    assert any("no intrinsics given" in w for w in r.warnings)


def test_separate_K2(matcher, corner_pair):
    K2 = corner_pair["K"].copy()
    K2[0, 0] = K2[1, 1] = 410
    r = matcher.match(corner_pair["a"], corner_pair["b"], corner_pair["K"], K2)
    assert r.intrinsics2.K[0, 0] == 410 and r.intrinsics1.K[0, 0] == 400


def test_pipeline_errors(matcher, tmp_path, bad_inputs, corner_pair):
    with pytest.raises(PipelineError, match="no keypoints"):
        matcher.extract(bad_inputs["black"])
    with pytest.raises(PipelineError, match="only 6 matches"):
        matcher.match(bad_inputs["oneblob"], corner_pair["a"])
    with pytest.raises(ImageError, match="truncated"):
        matcher.extract(bad_inputs["truncated"])
    with pytest.raises(ConfigError, match="the first argument is a MatcherConfig or a weights path, not int"):
        Matcher(5)
    with pytest.raises(ConfigError, match="robust method 'foo'"):
        Matcher(robust="foo")


def test_npz_without_pickle(corner_result, tmp_path):
    write_npz(tmp_path / "r.npz", corner_result)
    with np.load(tmp_path / "r.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["matches"], corner_result.matches)
        np.testing.assert_array_equal(z["inliers"], corner_result.inliers)
        assert json.loads(str(z["meta"]))["counts"]["inliers"] == corner_result.num_inliers
    write_result(tmp_path / "r.json", corner_result)
    assert json.loads((tmp_path / "r.json").read_text())["counts"] == corner_result.counts()
    assert not list(tmp_path.glob("*.tmp"))


def test_json_document_reads_back_to_the_results_arrays(corner_result, tmp_path):
    """The float32 arrays in float32's shortest form: read back as float32 they are the
    result's own bits; the rest of the document is what ``to_dict`` gives."""
    from llha_cli.io.results import dumps_json, result_document

    write_result(tmp_path / "r.json", corner_result)
    doc = json.loads((tmp_path / "r.json").read_text())
    for name in ("keypoints1", "keypoints2", "scores"):
        assert np.array_equal(np.asarray(doc[name], np.float32), getattr(corner_result, name))
    for name in ("matches", "network_inliers", "inliers"):
        assert np.array_equal(np.asarray(doc[name]), getattr(corner_result, name))
    lists = corner_result.to_dict()
    assert {k: v for k, v in doc.items() if k not in ("keypoints1", "keypoints2", "scores")} == {
        k: v for k, v in json.loads(json.dumps(lists)).items() if k not in ("keypoints1", "keypoints2", "scores")
    }
    assert dumps_json(result_document(corner_result)) == dumps_json(result_document(corner_result))
    assert json.loads(dumps_json({"x": float("nan"), "y": np.float32(np.inf)})) == {"x": None, "y": None}


def test_pairs_of_intrinsics_parse_once():
    K = load_intrinsics("400,400,239.5,179.5")
    assert load_intrinsics(K) is K


def test_a_model_reading_the_prior_pose_gets_it(tmp_path, corner_pair, monkeypatch):
    torch = pytest.importorskip("torch")
    pytest.importorskip("poselib")
    import llha_cli.pipeline as pipeline
    from llha_cli.checkpoint import save_model
    from llha_cli.model import build_model

    torch.manual_seed(0)
    weights = save_model(build_model("tiny", side_info="ratio+mutual+frame+prior"), tmp_path / "p.safetensors",
                         recipe="test")  # fmt: skip
    calls = []
    real = pipeline.prior_residual
    monkeypatch.setattr(pipeline, "prior_residual", lambda *a: calls.append(len(a[0])) or real(*a))
    m = Matcher(weights, threshold=-1e9, max_keypoints=1000)
    a = m.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])
    b = m.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])
    assert calls == [len(a.matches)] * 2  # every candidate measured against the prior pose
    assert np.array_equal(a.scores, b.scores) and np.array_equal(a.E, b.E)
