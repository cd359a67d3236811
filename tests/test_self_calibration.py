"""llha_cli.self_calibration: focal lengths for a folder of photos without intrinsics, one per
camera, as ``llha batch --colmap-db`` measures them and writes them to the database."""

import itertools
import json
import sqlite3
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from conftest import EXAMPLE_DIR
from helpers import batch_summary, render_orbit

from llha_cli.batch import mapping_pairs
from llha_cli.defaults import SELF_CALIBRATION_PAIRS
from llha_cli.io.colmap import colmap_pair_id
from llha_cli.matcher_config import MatcherConfig
from llha_cli.self_calibration import calibration_pairs, estimate_focal_factor, spread_pairs

FOCAL, SIZE = 500.0, (640, 480)  # a factor of 0.78 of the long side, where the prior assumes 1.2


def _render_folder(folder, general_motion: bool, focal: float = FOCAL, size=SIZE, prefix: str = "", seed: int = 0):
    """Six renderings of one textured scene with f = ``focal``: cameras on an arc all looking at
    its centre (their optical axes meet: the focal length is not determined), or moved and
    aimed off-centre at random (general motion)."""
    from llha_cli.data.rendered import RenderConfig, TextureBank, _pose, _scene_boxes, _View

    K = np.array([[focal, 0, (size[0] - 1) / 2], [0, focal, (size[1] - 1) / 2], [0, 0, 1]])
    if not general_motion:
        images, _ = render_orbit(np.random.default_rng(seed), TextureBank(EXAMPLE_DIR), 6, K, size)
    else:
        rng = np.random.default_rng(seed)
        quads, _, _ = _scene_boxes(rng, TextureBank(EXAMPLE_DIR), RenderConfig())
        images = []
        for i in range(6):
            a = np.radians(10 * i)
            C = np.array([7 * np.sin(a), -1.5, -7 * np.cos(a)]) + rng.uniform(-1, 1, 3)
            R, t = _pose(C, np.array([0.0, -0.5, 0.0]) + rng.uniform(-1.5, 1.5, 3), np.radians(rng.uniform(-10, 10)))
            images.append(np.clip(_View(quads, R, t, K, *size).render(quads, rng), 0, 255).astype(np.uint8))
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"{prefix}{i:02d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def general_folder(tmp_path_factory):
    return _render_folder(tmp_path_factory.mktemp("general"), general_motion=True)


def test_spread_pairs_keeps_the_ends_and_the_order():
    assert spread_pairs(list(range(100)), 5) == [0, 25, 50, 74, 99]
    assert spread_pairs([1, 2], 8) == [1, 2]


def test_calibration_pairs_leave_out_pairs_with_their_own_K(general_folder):
    from dataclasses import replace

    from llha_cli.camera import prior_intrinsics
    from llha_cli.exif import ExifFocal

    pairs = mapping_pairs(general_folder)
    assert len(calibration_pairs(pairs, 8)) == 8 and len(calibration_pairs(pairs)) == min(
        len(pairs), SELF_CALIBRATION_PAIRS
    )
    with_K = [replace(p, K1=prior_intrinsics(*SIZE)) for p in pairs]
    assert calibration_pairs(with_K) == []
    assert not ExifFocal().has_focal and ExifFocal(focal_35mm=28.0).has_focal  # an EXIF block without a focal


def test_the_folder_focal_length_is_measured(general_folder):
    est = estimate_focal_factor(MatcherConfig(uncalibrated="prior"), mapping_pairs(general_folder))
    assert est.factor is not None and len(est.estimates) >= 3 and est.tried == min(15, SELF_CALIBRATION_PAIRS)
    assert abs(est.factor * max(SIZE) - FOCAL) / FOCAL < 0.1, est
    again = estimate_focal_factor(MatcherConfig(uncalibrated="prior"), mapping_pairs(general_folder))
    assert again == est  # deterministic


def test_an_orbit_that_does_not_determine_the_focal_length_keeps_the_prior(tmp_path):
    folder = _render_folder(tmp_path, general_motion=False)
    est = estimate_focal_factor(MatcherConfig(uncalibrated="prior"), mapping_pairs(folder))
    assert est.factor is None and (est.spread > 0.15 or len(est.estimates) < 3), est


def test_estimates_outside_the_plausible_range_do_not_count(monkeypatch):
    # fits that agree on a degenerate focal length (an orbit can) are not a calibration
    import llha_cli.pipeline
    import llha_cli.self_calibration
    from llha_cli.self_calibration import SELF_CALIBRATION_FACTOR_RANGE

    class FakeMatcher:
        factor = 0.15

        def __init__(self, config):
            assert config.sift_contrast == 1e-5  # the fit keeps the threshold it was measured with
            assert config.candidates == "all"  # and every candidate

        def match_features(self, a, b):
            K = np.diag([self.factor * 100.0, self.factor * 100.0, 1.0])
            return SimpleNamespace(verified=True, intrinsics1=SimpleNamespace(source="estimated", K=K),
                                   image_size1=(100, 80), rotation_angle_deg=10.0)  # fmt: skip

    monkeypatch.setattr(llha_cli.pipeline, "Matcher", FakeMatcher)
    monkeypatch.setattr(llha_cli.self_calibration, "fit_features", lambda config, pairs, features: str)
    pairs = [SimpleNamespace(path1=f"{i}.png", path2=f"{i + 1}.png") for i in range(8)]
    config = MatcherConfig(uncalibrated="prior", sift_contrast=0.01, candidates="mutual-or-ratio")
    assert FakeMatcher.factor < SELF_CALIBRATION_FACTOR_RANGE[0]
    est = estimate_focal_factor(config, pairs)
    assert est.factor is None and est.estimates == () and est.tried == 8
    FakeMatcher.factor = 0.6
    assert estimate_focal_factor(config, pairs).factor == pytest.approx(0.6)


def test_the_batch_extracts_each_image_once_for_the_fits_and_its_pairs(general_folder, tmp_path, monkeypatch):
    from helpers import batch_documents

    import llha_cli.extraction
    import llha_cli.shared_features
    from llha_cli import Matcher
    from llha_cli.batch import run_batch
    from llha_cli.self_calibration import LEGACY_CALIBRATION_PAIRS, folder_calibration, shares_batch_features
    from llha_cli.shared_features import SharedFeatures

    config = MatcherConfig(uncalibrated="prior", max_keypoints=3000)
    assert shares_batch_features(config) and not shares_batch_features(config.replace(sift_contrast=0.01))
    pairs = mapping_pairs(general_folder)
    calls = []

    def counted(img, *args, **kwargs):
        calls.append(str(img))
        return extract_features(img, *args, **kwargs)

    extract_features = llha_cli.extraction.extract_features
    monkeypatch.setattr(llha_cli.shared_features, "extract_features", counted)
    monkeypatch.setattr(llha_cli.extraction, "extract_features", counted)  # the batch's own (Matcher.extract)
    (tmp_path / "shared").mkdir()
    (tmp_path / "own").mkdir()
    (tmp_path / "old").mkdir()
    shared = SharedFeatures(pairs, config.extraction)
    cal, _ = folder_calibration(config, pairs, tmp_path / "shared", features=shared)
    fitted = set(calls)
    assert cal.single_camera and cal.cameras[0].estimate.factor is not None and len(calls) == len(fitted) > 0
    alone, _ = folder_calibration(config, pairs, tmp_path / "own")
    assert alone == cal  # the fits see the same features without the batch's
    assert cal.cameras[0].estimate.tried == min(len(pairs), SELF_CALIBRATION_PAIRS)
    fewer, reused = folder_calibration(config, pairs, tmp_path / "own", features=shared, n_pairs=3)
    assert fewer.cameras[0].estimate.tried == 3 and not reused  # other pairs: measured again, not the saved file
    old, _ = folder_calibration(config, pairs, tmp_path / "old", features=shared, n_pairs=LEGACY_CALIBRATION_PAIRS)
    again, reused = folder_calibration(config, pairs, tmp_path / "old", features=shared)
    assert reused and again == old  # a folder of llha 0.34 (8 pairs a camera) keeps the cameras its database holds
    calls.clear()
    matcher = Matcher(cal.apply(config))
    assert matcher.config.prior_focal_factor == round(cal.cameras[0].estimate.factor, 6)
    run_batch(matcher, pairs, tmp_path / "shared", workers=1, processes=False, features=shared)
    assert fitted.isdisjoint(calls) and len(calls) == 6 - len(fitted)  # the rest once each
    run_batch(matcher, pairs, tmp_path / "own", workers=1, processes=False)
    assert batch_documents(tmp_path / "shared") == batch_documents(tmp_path / "own")


def _db_focal(db) -> list[float]:
    con = sqlite3.connect(db)
    rows = con.execute("SELECT params FROM cameras").fetchall()
    con.close()
    return [float(np.frombuffer(r[0], np.float64)[0]) for r in rows]


def _linked_pairs(db) -> int:
    """Pairs with inlier matches in a COLMAP database (what the mapper builds on)."""
    con = sqlite3.connect(db)
    n = con.execute("SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()[0]
    con.close()
    return n


def test_batch_colmap_db_writes_the_measured_focal_length(run_cli, general_folder, tmp_path):
    proc = run_cli("batch", general_folder, "--out-dir", tmp_path / "a", "--colmap-db", tmp_path / "a.db")
    assert proc.returncode == 0, proc.stderr
    assert "self-calibration: focal length" in proc.stderr
    focals = _db_focal(tmp_path / "a.db")
    assert len(focals) == 1 and abs(focals[0] - FOCAL) / FOCAL < 0.1, focals  # one camera for the folder
    # the rotation-cycle check read every verified pair's triplets: right poses close them (the widest pair,
    # 68 deg at 68 inliers, misses by 6 deg in two of its three), and what it took out has no inliers in the database
    check = json.loads((tmp_path / "a" / "cycle_check.json").read_text())
    assert check["tolerance_deg"] == 5.0 and check["verified_pairs"] >= 10 and check["triplets"] >= 10, check
    assert len(check["unlinked"]) <= 2, check
    con = sqlite3.connect(tmp_path / "a.db")
    ids = dict(con.execute("SELECT name, image_id FROM images"))
    rows = dict(con.execute("SELECT pair_id, rows FROM two_view_geometries"))
    con.close()
    for a, b in check["unlinked"]:
        assert rows[colmap_pair_id(ids[a], ids[b])] == 0
    assert sum(n > 0 for n in rows.values()) == check["verified_pairs"] - len(check["unlinked"])
    assert ("rotation cycles" in proc.stderr) == bool(check["unlinked"])
    # a rerun into the folder reuses the estimate: every pair resumes and the database keeps its camera
    again = run_cli("batch", general_folder, "--out-dir", tmp_path / "a", "--colmap-db", tmp_path / "a.db", "--resume")
    assert again.returncode == 0 and "reused from" in again.stderr, again.stderr
    assert all(line["resumed"] for line in batch_summary(tmp_path / "a")) and _db_focal(tmp_path / "a.db") == focals
    # a tight tolerance on the resumed pairs takes more out; the check off puts every one back
    tight = run_cli("batch", general_folder, "--out-dir", tmp_path / "a", "--colmap-db", tmp_path / "a.db",
                    "--resume", "--cycle-check", "0.5")  # fmt: skip
    out = json.loads((tmp_path / "a" / "cycle_check.json").read_text())["unlinked"]
    assert tight.returncode == 0 and len(out) > len(check["unlinked"]) and "rotation cycles" in tight.stderr
    assert _linked_pairs(tmp_path / "a.db") == check["verified_pairs"] - len(out)
    off = run_cli("batch", general_folder, "--out-dir", tmp_path / "a", "--colmap-db", tmp_path / "a.db",
                  "--resume", "--cycle-check", "0")  # fmt: skip
    assert off.returncode == 0 and not (tmp_path / "a" / "cycle_check.json").exists()
    assert _linked_pairs(tmp_path / "a.db") == check["verified_pairs"]
    off = run_cli(
        "batch", general_folder, "--out-dir", tmp_path / "b", "--colmap-db", tmp_path / "b.db", "--no-self-calibrate",
    )  # fmt: skip
    assert off.returncode == 0 and "self-calibration" not in off.stderr
    assert _db_focal(tmp_path / "b.db") == [pytest.approx(1.2 * max(SIZE))]
    # at the 1.2 x guess the rotations are bent: the check reads none of the pairs, and every verified one is linked
    unchecked = json.loads((tmp_path / "b" / "cycle_check.json").read_text())
    assert unchecked["verified_pairs"] == 0 and unchecked["unlinked"] == [], unchecked
    assert unchecked["unmeasured_pairs"] == _linked_pairs(tmp_path / "b.db")
    assert "were not checked" in off.stderr and _linked_pairs(tmp_path / "b.db") > 0


def test_a_non_sqlite_database_is_refused_before_the_self_calibration(run_cli, general_folder, tmp_path):
    db = tmp_path / "notes.db"
    db.write_text("my notes")
    proc = run_cli("batch", general_folder, "--out-dir", tmp_path / "out", "--colmap-db", db)
    assert proc.returncode != 0 and "not an SQLite database" in proc.stderr and "Traceback" not in proc.stderr
    assert "self-calibration" not in proc.stderr and db.read_text() == "my notes"


def _synthetic_fits(K, centres, rotations, noise_px=0.3, seed=0):
    """Pixel matches of 300 points seen by cameras ``x = R (X - C)`` and each pair's fundamental
    matrix fitted on them, as ``estimate_focal_by_cycles`` hands them over."""
    from llha_cli.robust import fundamental_matrix

    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, -2, 6], [2, 2, 10], (300, 3))
    pix = []
    for R, C in zip(rotations, centres):
        x = (K @ (R @ (X - C).T)).T
        pix.append(x[:, :2] / x[:, 2:] + rng.normal(0, noise_px, (len(X), 2)))
    fits = {}
    for i, j in itertools.combinations(range(len(pix)), 2):
        F, inl = fundamental_matrix(pix[i], pix[j], 1.5, seed=0)
        fits[(str(i), str(j))] = (F, pix[i][inl], pix[j][inl])
    return fits


def _look_at(C, target):
    z = (target - C) / np.linalg.norm(target - C)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def test_rotation_cycles_measure_the_focal_length_of_an_orbit():
    from llha_cli.rotation_cycles import triplets
    from llha_cli.self_calibration import focal_from_rotation_cycles

    K = np.array([[FOCAL, 0, 319.5], [0, FOCAL, 239.5], [0, 0, 1]])
    target = np.array([0.0, 0.0, 8.0])
    angles = np.radians([-30, -15, 0, 15, 30])  # cameras on an arc, all aimed at one point (two views cannot tell f)
    centres = [target + 8 * np.array([np.sin(a), 0.0, -np.cos(a)]) for a in angles]
    fits = _synthetic_fits(K, centres, [_look_at(C, target) for C in centres])
    est = focal_from_rotation_cycles(fits, triplets(fits), SIZE)
    assert est.factor is not None and est.triplets == 10, est.refusal
    assert est.factor * max(SIZE) == pytest.approx(FOCAL, rel=0.03)


def test_rotation_cycles_refuse_when_the_rotations_do_not_depend_on_the_focal_length():
    from llha_cli.rotation_cycles import triplets
    from llha_cli.self_calibration import focal_from_rotation_cycles

    K = np.array([[FOCAL, 0, 319.5], [0, FOCAL, 239.5], [0, 0, 1]])
    centres = [np.array([0.3 * i, 0.1 * i, 0.5 * i]) for i in range(5)]  # translation only: R = I under any f
    fits = _synthetic_fits(K, centres, [np.eye(3)] * 5)
    est = focal_from_rotation_cycles(fits, triplets(fits), SIZE)
    assert est.factor is None and est.refusal, est


def _orbit_fits(focal: float, prefix: str) -> dict:
    """:func:`_synthetic_fits` of five cameras on an arc aimed at one point, with focal length
    ``focal``, the images named ``prefix`` + index."""
    K = np.array([[focal, 0, 319.5], [0, focal, 239.5], [0, 0, 1]])
    target = np.array([0.0, 0.0, 8.0])
    centres = [target + 8 * np.array([np.sin(a), 0.0, -np.cos(a)]) for a in np.radians([-30, -15, 0, 15, 30])]
    fits = _synthetic_fits(K, centres, [_look_at(C, target) for C in centres])
    return {(prefix + a, prefix + b): fit for (a, b), fit in fits.items()}


def test_rotation_cycles_refuse_image_groups_of_two_cameras_of_one_size():
    from llha_cli.rotation_cycles import triplets
    from llha_cli.self_calibration import MAX_CYCLE_GROUP_RATIO, focal_from_rotation_cycles

    groups = [[f"a{i}" for i in range(5)], [f"b{i}" for i in range(5)]]
    one = {**_orbit_fits(FOCAL, "a"), **_orbit_fits(FOCAL, "b")}  # two orbits of one camera
    est = focal_from_rotation_cycles(one, triplets(one), SIZE, groups)
    assert est.factor is not None, est.refusal
    assert len(est.group_factors) == 2 and est.group_ratio <= MAX_CYCLE_GROUP_RATIO
    assert est.factor * max(SIZE) == pytest.approx(FOCAL, rel=0.03)
    two = {**_orbit_fits(FOCAL, "a"), **_orbit_fits(1.8 * FOCAL, "b")}  # the same size, 1.8 x the focal length
    est = focal_from_rotation_cycles(two, triplets(two), SIZE, groups)
    assert est.factor is None and "more than 1.5x apart" in est.refusal, est
    a, b = est.group_factors  # each group alone still finds its own camera
    assert a * max(SIZE) == pytest.approx(FOCAL, rel=0.05) and b * max(SIZE) == pytest.approx(1.8 * FOCAL, rel=0.05)
    assert focal_from_rotation_cycles(two, triplets(two), SIZE).factor is not None  # without the groups: one answer


def test_rotation_cycles_refuse_a_focal_length_only_one_image_group_finds():
    from llha_cli.rotation_cycles import triplets
    from llha_cli.self_calibration import focal_from_rotation_cycles

    rng = np.random.default_rng(1)
    fits = _orbit_fits(FOCAL, "a")
    noise = {}  # a second group of wrong fits (random rank-2 matrices): its triplets close at no focal length
    for (a, b), (_, x1, x2) in _orbit_fits(FOCAL, "b").items():
        if a < "b4" and b < "b4":  # 4 images, 4 triplets: fewer than the good group's 10
            U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
            noise[(a, b)] = (U @ np.diag([1.0, 0.5, 0.0]) @ Vt, x1, x2)
    both = {**fits, **noise}
    groups = [[f"a{i}" for i in range(5)], [f"b{i}" for i in range(4)]]
    alone = focal_from_rotation_cycles(fits, triplets(fits), SIZE, groups[:1])
    assert alone.factor is None and "1 image group(s)" in alone.refusal, alone  # one group never corroborates
    est = focal_from_rotation_cycles(both, triplets(both), SIZE, groups)
    assert est.factor is None and len(est.group_factors) == 1 and "1 image group(s)" in est.refusal, est
    assert focal_from_rotation_cycles(both, triplets(both), SIZE).factor is not None  # the joint minimum alone passes
    assert focal_from_rotation_cycles(fits, triplets(fits), SIZE).factor is not None  # without the group check


def test_an_orbit_folder_is_self_calibrated_by_rotation_cycles(tmp_path):
    from llha_cli.self_calibration import folder_calibration, load_folder_calibration

    (tmp_path / "orbit").mkdir()
    folder = _render_folder(tmp_path / "orbit", general_motion=False)
    cal, reused = folder_calibration(MatcherConfig(uncalibrated="prior"), mapping_pairs(folder), tmp_path)
    (cam,) = cal.cameras
    est = cam.estimate
    assert not reused and cam.camera == SIZE and cam.images == 6 and cal.single_camera
    assert est.method == "rotation cycles" and est.cycles is not None, est.summary
    assert est.pairs_refusal  # the pairs alone refused
    assert abs(est.factor * max(SIZE) - FOCAL) / FOCAL < 0.05, est.summary
    assert "rotation cycles" in est.summary
    back = load_folder_calibration(tmp_path).cameras[0].estimate  # kept beside the results with the cycles' curve
    assert (back.factor, back.method, back.cycles.factor, back.cycles.grid) == (
        est.factor,
        est.method,
        est.cycles.factor,
        est.cycles.grid,
    )


def test_a_saved_estimate_with_undetermined_cycle_errors_reads_back(tmp_path):
    from llha_cli.self_calibration import (
        CameraFocal,
        CycleFocal,
        FocalEstimate,
        FolderCalibration,
        load_folder_calibration,
        save_folder_calibration,
    )

    cycles = CycleFocal(0.7, (0.5, 0.7, 0.9), (float("nan"), 0.2, 0.6), 8, 3.0, (0.69, 0.72))
    est = FocalEstimate(0.7, (0.5, 0.9), 8, "rotation cycles", cycles)
    undetermined = CameraFocal((800, 600), 4, FocalEstimate(None, (), 3))
    cal = FolderCalibration((CameraFocal((640, 480), 6, est), undetermined), 11)
    text = save_folder_calibration(tmp_path, cal).read_text()
    assert "NaN" not in text and "null" in text  # standard JSON
    back = load_folder_calibration(tmp_path)
    (a, b) = back.cameras
    assert back.images == 11 and not back.single_camera
    assert (a.camera, a.images, b.camera) == ((640, 480), 6, (800, 600))
    assert a.estimate.factor == 0.7 and a.estimate.method == "rotation cycles" and a.estimate.cycles.triplets == 8
    assert np.isnan(a.estimate.cycles.errors[0]) and a.estimate.cycles.errors[1:] == (0.2, 0.6)
    assert a.estimate.cycles.group_factors == (0.69, 0.72)
    assert "rotation cycles of 8 image triplets" in a.estimate.summary and b.estimate.factor is None
    config = back.apply(MatcherConfig())  # the camera not determined keeps the prior
    assert config.camera_focal_factors == ((640, 480, 0.7),) and config.prior_focal_factor is None
    d = json.loads(text)  # a file of llha 0.33: its cycles have no group minima
    del d["cameras"][0]["cycles"]["group_factors"]
    (tmp_path / "self_calibration.json").write_text(json.dumps(d))
    old = load_folder_calibration(tmp_path).cameras[0].estimate
    assert old.factor == 0.7 and old.cycles.group_factors == () and old.cycles.triplets == 8
    (tmp_path / "self_calibration.json").write_text('{"cameras": [{"camera": [640, 480], "factor": 99}]}')
    assert load_folder_calibration(tmp_path) is None  # a damaged file is measured again


def test_a_saved_estimate_is_reused_only_for_the_settings_and_pairs_it_was_made_with(tmp_path):
    from llha_cli.engines.base import PairSpec
    from llha_cli.self_calibration import (
        CameraFocal,
        FocalEstimate,
        FolderCalibration,
        estimate_inputs,
        load_folder_calibration,
        save_folder_calibration,
    )

    pairs = [PairSpec("a.jpg", "b.jpg", tmp_path / "a.jpg", tmp_path / "b.jpg")]

    def inputs(max_keypoints, chosen):
        return estimate_inputs(MatcherConfig(max_keypoints=max_keypoints), {(640, 480): chosen})

    made = inputs(8000, pairs)
    cal = FolderCalibration((CameraFocal((640, 480), 2, FocalEstimate(0.7, (0.7, 0.7, 0.7), 8, "pairs", None)),), 2)
    save_folder_calibration(tmp_path, cal, made)
    assert load_folder_calibration(tmp_path, made) == cal  # a rerun with the same flags: the same value
    assert load_folder_calibration(tmp_path, inputs(4000, pairs)) is None
    other = [PairSpec("a.jpg", "c.jpg", tmp_path / "a.jpg", tmp_path / "c.jpg")]
    assert load_folder_calibration(tmp_path, inputs(8000, other)) is None
    # llha 0.32 kept one estimate for the folder: a rerun of a one-camera folder with its settings and pairs reuses it
    settings_032 = {k: v for k, v in made["settings"].items() if k != "camera_focal_factors"}  # as 0.32 wrote them
    old_made = {"settings": settings_032, "pairs": [["a.jpg", "b.jpg"]]}
    (tmp_path / "self_calibration.json").write_text(
        json.dumps({"factor": 0.6, "estimates": [0.6, 0.6, 0.6], "tried": 8, "made_with": old_made})
    )
    old = load_folder_calibration(tmp_path, made)
    assert old.single_camera and old.cameras[0].camera == (640, 480) and old.cameras[0].estimate.factor == 0.6
    assert old.apply(MatcherConfig()).prior_focal_factor == 0.6
    assert load_folder_calibration(tmp_path, inputs(4000, pairs)) is None


def test_a_folder_of_two_cameras_is_calibrated_per_camera(run_cli, general_folder, tmp_path):
    # the 640 x 480 camera at 0.78 x the long side beside an 800 x 600 one at 1.5: one estimate for the folder
    # would give both one focal length (or none, when the pairs' fits disagree)
    from dataclasses import replace

    from llha_cli.self_calibration import folder_calibration

    folder = tmp_path / "two"
    folder.mkdir()
    for p in general_folder.iterdir():
        (folder / f"a{p.name}").symlink_to(p)
    _render_folder(folder, general_motion=True, focal=1200.0, size=(800, 600), prefix="b", seed=1)
    config = MatcherConfig(uncalibrated="prior")
    pairs = mapping_pairs(folder)
    cal, _ = folder_calibration(config, pairs, tmp_path)
    assert [(c.camera, c.images) for c in cal.cameras] == [((640, 480), 6), ((800, 600), 6)] and cal.images == 12
    a, b = (c.estimate.factor for c in cal.cameras)
    assert abs(a * 640 - FOCAL) / FOCAL < 0.1 and abs(b * 800 - 1200) / 1200 < 0.1, cal
    assert cal.apply(config).camera_focal_factors == ((640, 480, round(a, 6)), (800, 600, round(b, 6)))
    # a rerun reuses the calibration; an image of a third size joined since keeps the prior, as in a fresh run
    cv2.imwrite(str(tmp_path / "c00.png"), np.zeros((300, 400), np.uint8))  # outside the folder the CLI runs on
    again, reused = folder_calibration(config, pairs + [replace(pairs[0], path2=tmp_path / "c00.png")], tmp_path)
    assert reused and again.images == 13 and not again.single_camera and again.apply(config) == cal.apply(config)
    proc = run_cli("batch", folder, "--out-dir", tmp_path / "out", "--colmap-db", tmp_path / "two.db",
                   "--cycle-check", "0")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "camera 640 x 480 px (6 images)" in proc.stderr and "camera 800 x 600 px (6 images)" in proc.stderr
    con = sqlite3.connect(tmp_path / "two.db")
    rows = con.execute("SELECT name, width, params FROM cameras JOIN images USING (camera_id)").fetchall()
    con.close()
    focal = {}
    for name, width, params in rows:  # the a* images are the 640 x 480 camera's
        assert name.startswith("a") == (width == 640)
        focal.setdefault(width, []).append(float(np.frombuffer(params, np.float64)[0]))
    assert focal[640] == pytest.approx([a * 640] * 6) and focal[800] == pytest.approx([b * 800] * 6), focal
