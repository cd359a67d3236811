"""Data source 3 (SfM pseudo ground truth): gauge-invariant checks, pair selection and a
real pycolmap reconstruction of the bundled example pair."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from llha_cli.data.sfm import (
    SceneCameras,
    SfmConfig,
    check_against_gt,
    is_downscaled_copy,
    relative_pose,
    scene_images,
    scene_usable,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "leuven"


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(deg)
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _random_cameras(n, rng):
    return [(_rot(rng.normal(size=3), rng.uniform(5, 40)), rng.normal(size=3)) for _ in range(n)]


def _write_gt(path: Path, cams):
    images = {
        f"{i}.jpg": {"K": np.diag([500.0, 500.0, 1.0]).tolist(), "R": R.tolist(), "t": t.tolist()}
        for i, (R, t) in enumerate(cams)
    }
    path.write_text(json.dumps({"images": images}))


def test_relative_pose_convention():
    rng = np.random.default_rng(0)
    (R1, t1), (R2, t2) = _random_cameras(2, rng)
    R, t = relative_pose(R1, t1, R2, t2)
    X = rng.normal(size=3)
    x1, x2 = R1 @ X + t1, R2 @ X + t2
    assert np.allclose(R @ x1 + np.linalg.norm(t2 - R @ t1) * t, x2)  # x2 = R x1 + |t| t_hat
    assert np.isclose(np.linalg.norm(t), 1.0)


def test_gt_check_is_gauge_invariant_and_catches_a_wrong_pose(tmp_path):
    rng = np.random.default_rng(1)
    cams = _random_cameras(6, rng)
    _write_gt(tmp_path / "gt.json", cams)
    # the same cameras in another world frame and scale (what SfM returns): X = s Q X' + c
    Q, c, s = _rot([1, 2, 3], 70), rng.normal(size=3), 3.7
    scene = SceneCameras("s", tmp_path, tmp_path)
    for i, (R, t) in enumerate(cams):
        scene.R[f"{i}.jpg"], scene.t[f"{i}.jpg"] = R @ Q, s * (t + R @ c)  # x_cam * s unchanged in direction
    g = check_against_gt(scene, tmp_path / "gt.json")
    assert g["pairs"] == 15
    assert g["rot_err_median_deg"] < 1e-6 and g["t_err_median_deg"] < 1e-4
    scene.R["0.jpg"] = _rot([0, 1, 0], 10) @ scene.R["0.jpg"]  # one camera 10 degrees off
    g = check_against_gt(scene, tmp_path / "gt.json")
    assert g["rot_err_p90_deg"] == pytest.approx(10.0, abs=1e-6)


def test_scene_images_subsampling(tmp_path):
    (tmp_path / "images").mkdir()
    for i in range(10):
        (tmp_path / "images" / f"{i:02d}.jpg").touch()
    (tmp_path / "images" / "notes.txt").touch()
    names = scene_images(tmp_path, 4)
    assert names == ["00.jpg", "03.jpg", "06.jpg", "09.jpg"]
    assert len(scene_images(tmp_path, 40)) == 10


def test_scene_usable_rules():
    cfg = SfmConfig()
    assert scene_usable({"n_input": 10, "n_registered": 9, "mean_reprojection_px": 0.8}, cfg) == (True, "")
    assert not scene_usable({"n_input": 10, "n_registered": 3, "mean_reprojection_px": 0.8}, cfg)[0]
    assert not scene_usable({"n_input": 10, "n_registered": 10, "mean_reprojection_px": 3.0}, cfg)[0]
    assert not scene_usable({"n_input": 10, "n_registered": 0}, cfg)[0]
    ok = {"n_input": 10, "n_registered": 10, "mean_reprojection_px": 0.5}
    assert scene_usable({**ok, "gt_check": {"pairs": 45, "rot_err_median_deg": 1.0}}, cfg)[0]
    usable, why = scene_usable({**ok, "gt_check": {"pairs": 45, "rot_err_median_deg": 100.0}}, cfg)
    assert not usable and "GT" in why


def test_every_image_by_default_and_cameras_per_image(tmp_path):
    from llha_cli.data.sfm import cameras_per_image

    (tmp_path / "images").mkdir()
    for i in range(50):
        (tmp_path / "images" / f"{i:02d}.jpg").write_bytes(b"")
    assert len(scene_images(tmp_path, SfmConfig().max_images)) == 50
    assert not cameras_per_image(tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "intrinsics_prior.json").write_text(json.dumps({"per_image": True, "f": None}))
    assert cameras_per_image(tmp_path)


def _orbit_scene(root: Path, n_views=6) -> tuple[Path, list]:
    """A rendered multi-view scene (textured with the bundled example photos) with its
    true cameras in the ``../shared/data/scenes`` layout."""
    import cv2
    from helpers import render_orbit

    from llha_cli.data.rendered import TextureBank

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    images, poses = render_orbit(np.random.default_rng(0), TextureBank(EXAMPLE), n_views, K, (640, 480))
    scene = root / "orbit"
    (scene / "images").mkdir(parents=True)
    (scene / "meta").mkdir()
    gt = {}
    for i, (img, (R, t)) in enumerate(zip(images, poses)):
        cv2.imwrite(str(scene / "images" / f"{i:02d}.png"), img)
        gt[f"{i:02d}.png"] = {"K": K.tolist(), "R": R.tolist(), "t": t.tolist()}
    (scene / "meta" / "gt_cameras.json").write_text(json.dumps({"images": gt}))
    (scene / "meta" / "intrinsics_prior.json").write_text(json.dumps({"f": 500.0, "cx": 320.0, "cy": 240.0}))
    return scene, poses


def test_build_on_a_rendered_multiview_scene(tmp_path):
    pytest.importorskip("pycolmap")
    from llha_cli.data.build import build_sfm
    from llha_cli.data.records import load_cache

    _, poses = _orbit_scene(tmp_path / "scenes")
    cfg = SfmConfig(threads=1)
    lines = []
    info = build_sfm(tmp_path / "out", tmp_path / "scenes", cfg, log=lines.append)
    entry = info["scenes"][0]
    assert entry["used"] and entry["n_registered"] >= 5
    # the recovered cameras agree with the true ones (this is the check run on real scenes)
    assert entry["gt_check"]["rot_err_median_deg"] < 1.0
    assert entry["gt_check"]["t_err_median_deg"] < 5.0
    assert any("registered" in line and "vs GT" in line for line in lines)
    recs = load_cache(tmp_path / "out")
    assert len(recs) == info["pairs"] >= 3
    for rec in recs:
        assert rec.source == "sfm" and rec.side.shape == (len(rec), 5)  # ratio, mutual, frame change (version 3)
        i, j = (int(rec.meta[k][:2]) for k in ("image1", "image2"))
        R_true, _ = relative_pose(*poses[i], *poses[j])
        err = math.degrees(math.acos(np.clip((np.trace(rec.R.T @ R_true) - 1) / 2, -1, 1)))
        assert err < 1.0  # labels come from a pose that is right
        assert rec.labels("both", 3.0).mean() > 0.05  # and NN matching finds real inliers under it

    # a second build reuses the cached reconstruction and the finished shards
    def stamps():
        files = [tmp_path / "out" / "sfm" / "orbit" / "summary.json", *sorted((tmp_path / "out").glob("shard_*.npz"))]
        return [f.stat().st_mtime_ns for f in files]

    before = stamps()
    again = build_sfm(tmp_path / "out", tmp_path / "scenes", cfg, log=lines.append)
    assert again["pairs"] == info["pairs"] and stamps() == before
    # other reconstruction settings are never mixed with the cached ones
    with pytest.raises(ValueError, match="other settings"):
        build_sfm(tmp_path / "out", tmp_path / "scenes", SfmConfig(threads=1, max_features=1024), log=lines.append)

    # hand-held degraded copies: the same pairs and poses, pixel labels at the copies' resolution
    hh = build_sfm(
        tmp_path / "hh", tmp_path / "scenes", SfmConfig(threads=1, degrade="handheld"), tmp_path / "out" / "sfm",
        log=lines.append,
    )  # fmt: skip
    assert hh["pairs"] == info["pairs"] and hh["settings"]["degrade"] == "handheld"
    assert "degrade" not in info["settings"]  # folders built before the option keep their settings
    assert "verification_seed" not in info["settings"]  # COLMAP's default verification seed, as before 0.23
    degraded = load_cache(tmp_path / "hh")
    scales = {round(r.K1[0, 0] / c.K1[0, 0], 6) for r, c in zip(degraded, recs)}
    assert max(scales) <= 1.0 and min(scales) < 1.0  # some copies were downscaled (640 px -> 480-640)
    for rec, clean in zip(degraded, recs):
        np.testing.assert_allclose(rec.R, clean.R)
        # the keypoints map back through the full-size camera (unscaled, a 0.8 copy's would miss by tens of px)
        assert rec.labels("both", 3.0).sum() >= 20


def test_which_sizes_are_downscaled_copies():
    assert is_downscaled_copy((320, 240), (640, 480))
    assert is_downscaled_copy((525, 699), (525, 700))  # a portrait photo just above the target: one axis rounds back
    assert not is_downscaled_copy((480, 640), (640, 480))  # rotated, not scaled
    assert not is_downscaled_copy((700, 525), (640, 480))  # never upscaled
    assert not is_downscaled_copy((320, 200), (640, 480))  # another aspect


def test_cli_reports_bad_scene_folders_in_one_line(tmp_path, run_cli):
    (tmp_path / "empty").mkdir()
    for extra, needle in (([], "needs --scenes"), (["--scenes", tmp_path / "empty"], "no scene folders")):
        out = run_cli("data", "build", tmp_path / "d", "--source", "sfm", *extra)
        assert out.returncode == 2 and needle in out.stderr and "Traceback" not in out.stderr


def test_a_cached_reconstruction_is_reused_only_with_its_focal_prior_setting():
    from dataclasses import asdict

    from llha_cli.data.sfm import SfmConfig, _reconstruction_settings

    old = {k: v for k, v in asdict(SfmConfig()).items() if k != "use_focal_prior"}  # a cache from before the field
    assert _reconstruction_settings(old) == _reconstruction_settings(asdict(SfmConfig()))
    assert _reconstruction_settings(old) != _reconstruction_settings(asdict(SfmConfig(use_focal_prior=False)))
    assert _reconstruction_settings(asdict(SfmConfig(max_keypoints=8000))) == _reconstruction_settings(old)
    before_023 = {k: v for k, v in asdict(SfmConfig()).items() if k != "verification_seed"}
    assert _reconstruction_settings(before_023) == _reconstruction_settings(asdict(SfmConfig()))
    assert _reconstruction_settings(before_023) != _reconstruction_settings(asdict(SfmConfig(verification_seed=3)))
