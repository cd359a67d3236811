"""llha_cli.io.colmap: the COLMAP database export (keypoints, matches, two-view
geometries), as COLMAP and pycolmap read it, and what it refuses."""

import dataclasses
import sqlite3

import numpy as np
import pytest

from llha_cli import Matcher, MatchResult
from llha_cli.camera import Intrinsics
from llha_cli.io.colmap import (
    COLMAP_PAIR_ID_FACTOR,
    ColmapDatabase,
    ColmapDatabaseError,
    colmap_camera_params,
    colmap_pair_id,
    database_inliers,
    fundamental_inliers,
    pair_inliers,
)

pytestmark = pytest.mark.usefixtures("single_thread_torch")


@pytest.fixture(scope="module")
def corner_result(test_weights, corner_pair) -> MatchResult:
    # an untrained network keeping every match: the checks are about the export
    matcher = Matcher(test_weights, keep_logit=-1e9, max_keypoints=1000)
    return matcher.match(corner_pair["a"], corner_pair["b"], corner_pair["K"])


def test_colmap_database(corner_result, tmp_path):
    path = tmp_path / "db.db"
    with ColmapDatabase(path) as db:
        # image 2 first: the pair is stored swapped (image_id of "b" < image_id of "a")
        db.image_id("b.png", corner_result.intrinsics2, *corner_result.image_size2)
        id1, id2 = db.add_result(corner_result, "a.png", "b.png")
    assert (id1, id2) == (2, 1)
    con = sqlite3.connect(path)
    rows, cols, blob = con.execute("SELECT rows, cols, data FROM matches").fetchone()
    stored = np.frombuffer(blob, np.uint32).reshape(rows, cols)
    assert con.execute("SELECT pair_id FROM matches").fetchone()[0] == 1 * COLMAP_PAIR_ID_FACTOR + 2
    assert colmap_pair_id(2, 1) == colmap_pair_id(1, 2)
    np.testing.assert_array_equal(stored, corner_result.matches[:, ::-1])
    rows, cols, blob, config, F, E = con.execute(
        "SELECT rows, cols, data, config, F, E FROM two_view_geometries"
    ).fetchone()
    assert config == 2 and rows == corner_result.num_inliers
    inl = np.frombuffer(blob, np.uint32).reshape(rows, 2)
    kp = {
        i: np.frombuffer(b, np.float32).reshape(n, c)
        for i, n, c, b in con.execute("SELECT image_id, rows, cols, data FROM keypoints")
    }
    np.testing.assert_allclose(kp[2], corner_result.keypoints1 + 0.5)  # COLMAP pixel centres
    # F in the stored order maps image-1 ("b") points to epipolar lines in image 2 ("a")
    F = np.frombuffer(F, np.float64).reshape(3, 3)
    x1 = np.c_[kp[1][inl[:, 0]], np.ones(rows)]
    x2 = np.c_[kp[2][inl[:, 1]], np.ones(rows)]
    Fx1 = x1 @ F.T
    assert np.median(np.abs((x2 * Fx1).sum(1)) / np.hypot(Fx1[:, 0], Fx1[:, 1])) < 1.0
    cams = con.execute("SELECT model, width, height, params FROM cameras").fetchall()
    # K without distortion: SIMPLE_RADIAL (model 2) with k1 = 0, for COLMAP's bundle adjustment to refine
    assert len(cams) == 1 and cams[0][:3] == (2, 480, 360)
    np.testing.assert_allclose(np.frombuffer(cams[0][3]), [400, 240, 180, 0])
    assert con.execute("SELECT COUNT(*) FROM frame_data").fetchone()[0] == 2
    con.close()
    # a second write with the same keypoints keeps everything; images are reused by name
    with ColmapDatabase(path) as db:
        assert db.add_result(corner_result, "a.png", "b.png") == (2, 1) and not db.notes
    # other keypoints for image a (other settings): its match list goes, and the database says so in one line
    import dataclasses

    moved = dataclasses.replace(corner_result, keypoints1=corner_result.keypoints1 + 1.0)
    with ColmapDatabase(path) as db:
        db.add_result(moved, "a.png", "b.png")
        assert db.notes == [f"{path}: a.png had other keypoints (other settings before); replaced them and "
                            "dropped 1 earlier match list(s) that indexed the old ones"]  # fmt: skip


def test_database_inliers_keep_the_surest_unless_too_few_remain():
    inliers = np.r_[np.ones(30, bool), np.zeros(10, bool)]
    logits = np.r_[np.linspace(0, 5, 30), np.full(10, 9.0)]
    strong = database_inliers(inliers, logits, 2.0)
    assert strong.sum() == np.sum(logits[:30] > 2) >= 15 and not strong[30:].any()  # never an outlier
    assert np.array_equal(database_inliers(inliers, logits, None), inliers)
    assert np.array_equal(database_inliers(inliers, logits, float("-inf")), inliers)
    assert np.array_equal(database_inliers(inliers, logits, 4.5), inliers)  # 5 left: the pair keeps them all


def test_the_database_gets_the_strong_inliers_and_every_match(corner_result, tmp_path):
    t = float(np.median(corner_result.scores[corner_result.inliers]))
    want = database_inliers(corner_result.inliers, corner_result.scores, t)
    assert 15 <= want.sum() < corner_result.num_inliers
    with ColmapDatabase(tmp_path / "db.db", inlier_min_logit=t) as db:
        db.add_result(corner_result, "a.png", "b.png")
    con = sqlite3.connect(tmp_path / "db.db")
    assert con.execute("SELECT rows FROM two_view_geometries").fetchone()[0] == want.sum()
    assert con.execute("SELECT rows FROM matches").fetchone()[0] == corner_result.num_matches
    con.close()


def _two_view_matches(n_true=200, n_false=100, seed=0):
    """A result-like pair: ``n_true`` projections of random 3-D points into two cameras (f = 500),
    then ``n_false`` random pixel pairs; every match network-kept, the "pose" inliers the first 20."""
    from types import SimpleNamespace

    rng = np.random.default_rng(seed)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    X = np.c_[rng.uniform(-2, 2, (n_true, 2)), rng.uniform(4, 8, n_true)]
    a = np.radians(10)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    x1 = X @ K.T
    x2 = (X @ R.T + [-1.0, 0.1, 0.2]) @ K.T
    kp1 = np.r_[x1[:, :2] / x1[:, 2:], rng.uniform(0, [640, 480], (n_false, 2))]
    kp2 = np.r_[x2[:, :2] / x2[:, 2:], rng.uniform(0, [640, 480], (n_false, 2))]
    m = np.repeat(np.arange(n_true + n_false)[:, None], 2, 1)
    inliers = np.zeros(len(m), bool)
    inliers[:20] = True
    return SimpleNamespace(keypoints1=kp1, keypoints2=kp2, matches=m, scores=rng.normal(3, 1, len(m)),
                           network_inliers=np.ones(len(m), bool), inliers=inliers)  # fmt: skip


def test_fundamental_inliers_are_the_matches_on_the_epipolar_geometry():
    r = _two_view_matches()
    got = fundamental_inliers(r, 1.0, seed=0)
    assert got[:200].mean() > 0.95 and got[200:].mean() < 0.05  # whatever the pose's (20) inliers were
    assert np.array_equal(got, fundamental_inliers(r, 1.0, seed=0))  # seeded: the same every run
    r.network_inliers[:100] = False  # only network-kept matches can be inliers
    assert not fundamental_inliers(r, 1.0)[:100].any()
    r.network_inliers[:] = False
    r.network_inliers[:5] = True  # too few to fit: the pose's inliers
    assert np.array_equal(fundamental_inliers(r, 1.0), r.inliers)


def test_the_database_can_take_the_fundamental_inliers(corner_result, tmp_path):
    want = database_inliers(pair_inliers(corner_result, "fundamental"), corner_result.scores, 2.0)
    assert not np.array_equal(want, database_inliers(corner_result.inliers, corner_result.scores, 2.0))
    with ColmapDatabase(tmp_path / "db.db", inlier_min_logit=2.0, inlier_source="fundamental") as db:
        assert db.written_inlier_settings("a.png", "b.png") is None  # a new database
        assert not db.inlier_settings_changed("a.png", "b.png")
        db.add_result(corner_result, "a.png", "b.png")
    con = sqlite3.connect(tmp_path / "db.db")
    rows, blob = con.execute("SELECT rows, data FROM two_view_geometries").fetchone()
    con.close()
    np.testing.assert_array_equal(np.frombuffer(blob, np.uint32).reshape(rows, 2), corner_result.matches[want])
    # the database remembers how each pair's inliers were written: other settings are a change, the same are not
    with ColmapDatabase(tmp_path / "db.db", inlier_min_logit=2.0, inlier_source="fundamental") as db:
        assert db.written_inlier_settings("b.png", "a.png") == {"source": "fundamental", "min_logit": 2.0}
        assert not db.inlier_settings_changed("a.png", "b.png")
    with ColmapDatabase(tmp_path / "db.db", inlier_min_logit=2.0) as db:
        assert db.inlier_settings_changed("a.png", "b.png")
    with pytest.raises(ValueError, match="inlier_source"):
        ColmapDatabase(tmp_path / "other.db", inlier_source="essential")


def test_inlier_settings_are_recorded_per_pair(corner_result, tmp_path):
    # a --resume with new settings cut short leaves pairs of both: each pair's own record tells them apart
    with ColmapDatabase(tmp_path / "db.db") as db:
        db.add_result(corner_result, "a.png", "b.png")
        db.add_result(corner_result, "a.png", "c.png")
    with ColmapDatabase(tmp_path / "db.db", inlier_source="fundamental") as db:
        db.add_result(corner_result, "a.png", "c.png")  # ... and then interrupted
    with ColmapDatabase(tmp_path / "db.db", inlier_source="fundamental") as db:
        assert db.inlier_settings_changed("a.png", "b.png")
        assert not db.inlier_settings_changed("a.png", "c.png")
        assert db.written_inlier_settings("b.png", "c.png") is None  # no such pair
        db.set_features(db.image_id("c.png", corner_result.intrinsics2, *corner_result.image_size2),
                        corner_result.keypoints2[:-1])  # fmt: skip
        assert db.written_inlier_settings("a.png", "c.png") is None  # its rows went with the old keypoints


def test_an_unverified_pair_holds_no_inliers_under_any_settings(corner_result, tmp_path):
    geometry = dataclasses.replace(corner_result.geometry, verified=False)
    unverified = dataclasses.replace(corner_result, geometry=geometry)
    with ColmapDatabase(tmp_path / "db.db") as db:
        db.add_result(unverified, "a.png", "b.png")
    with ColmapDatabase(tmp_path / "db.db", inlier_source="fundamental", inlier_min_logit=1.0) as db:
        assert not db.inlier_settings_changed("a.png", "b.png")  # nothing for a resume to recompute


def test_a_failed_first_write_leaves_the_database_writable(corner_result, tmp_path):
    path = tmp_path / "db.db"
    ColmapDatabase(path).close()
    con = sqlite3.connect(path)  # the first pair's write fails (a full disk, a locked file) and is rolled back
    con.execute("CREATE TRIGGER refuse BEFORE INSERT ON two_view_geometries BEGIN SELECT RAISE(ABORT, 'full'); END")
    con.commit()
    con.close()
    with ColmapDatabase(path) as db:
        with pytest.raises(ColmapDatabaseError, match="full"):
            db.add_result(corner_result, "a.png", "b.png")
        db.db.execute("DROP TRIGGER refuse")
        db.add_result(corner_result, "a.png", "b.png")  # the cause gone, the next write goes through
        assert db.written_inlier_settings("a.png", "b.png") == db.inlier_settings


def test_a_database_of_llha_0_29_keeps_its_one_record(corner_result, tmp_path):
    with ColmapDatabase(tmp_path / "db.db") as db:
        db.add_result(corner_result, "a.png", "b.png")
    con = sqlite3.connect(tmp_path / "db.db")  # as 0.29 wrote it: one row for every pair, none per pair
    con.execute("DROP TABLE llha_pair_inlier_settings")
    con.execute("CREATE TABLE llha_inlier_settings (key TEXT PRIMARY KEY NOT NULL, value TEXT)")
    con.execute("""INSERT INTO llha_inlier_settings VALUES ('inliers', '{"source": "pose", "min_logit": null}')""")
    con.commit()
    con.close()
    with ColmapDatabase(tmp_path / "db.db", inlier_source="fundamental") as db:
        assert db.inlier_settings_changed("a.png", "b.png")
        db.add_result(corner_result, "a.png", "b.png")
        assert not db.inlier_settings_changed("a.png", "b.png")  # its own record now


def test_pairs_fit_their_database_inliers_where_they_run(corner_pair, test_weights):
    import pickle

    from llha_cli.engines.base import PairSpec, PairTask, run_pair
    from llha_cli.extraction import extract_pair

    matcher = Matcher(test_weights, keep_logit=-1e9, max_keypoints=1000, min_verified_inliers=0)
    f1, f2 = extract_pair(corner_pair["a"], corner_pair["b"], **matcher.config.extraction)
    pair = PairSpec("a.png", "b.png", corner_pair["a"], corner_pair["b"])
    task = pickle.loads(pickle.dumps(PairTask("match", database_inlier_source="fundamental")))  # to a process
    outcome = pickle.loads(pickle.dumps(run_pair(matcher, task, 0, pair, f1, f2, False)))  # and back
    if not outcome.result.verified:
        pytest.skip("the untrained test network's pair is not verified")
    np.testing.assert_array_equal(outcome.database_inliers, pair_inliers(outcome.result, "fundamental"))
    assert run_pair(matcher, PairTask("match"), 0, pair, f1, f2, False).database_inliers is None  # "pose": nothing


def test_colmap_database_reads_in_pycolmap(corner_result, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    path = tmp_path / "db.db"
    with ColmapDatabase(path) as db:
        db.add_result(
            corner_result,
            "a.png",
            "b.png",
            np.zeros((len(corner_result.keypoints1), 128)),
            np.zeros((len(corner_result.keypoints2), 128)),
        )
    db = pycolmap.Database.open(str(path)) if hasattr(pycolmap.Database, "open") else pycolmap.Database(str(path))
    try:
        n_keypoints = len(corner_result.keypoints1) + len(corner_result.keypoints2)
        assert db.num_images() == 2 and db.num_keypoints() == n_keypoints
        assert db.read_matches(1, 2).shape == (corner_result.num_matches, 2)
        tvg = db.read_two_view_geometry(1, 2)
        assert tvg.inlier_matches.shape[0] == corner_result.num_inliers
        np.testing.assert_allclose(tvg.E, corner_result.E, atol=1e-12)
        pose = getattr(tvg, "cam2_from_cam1", None)
        if pose is not None:
            np.testing.assert_allclose(pose.rotation.matrix(), corner_result.R, atol=1e-9)
    finally:
        db.close()


def test_has_pair_and_a_camera_that_would_disagree(corner_result, tmp_path):
    from dataclasses import replace

    path = tmp_path / "db.db"
    with ColmapDatabase(path) as db:
        assert not db.has_pair("a.png", "b.png")
        db.add_result(corner_result, "a.png", "b.png")
        assert db.has_pair("a.png", "b.png") and db.has_pair("b.png", "a.png")
        K = corner_result.intrinsics1.K.copy()
        K[0, 0] *= 1.1
        other = replace(corner_result, intrinsics1=replace(corner_result.intrinsics1, K=K))
        with pytest.raises(ColmapDatabaseError, match="other intrinsics"):
            db.add_result(other, "a.png", "b.png")
    con = sqlite3.connect(path)
    assert con.execute("SELECT COUNT(*) FROM cameras").fetchone()[0] == 1  # nothing of the refused write
    con.close()


def test_a_file_that_is_not_sqlite_is_refused_untouched(tmp_path):
    path = tmp_path / "notes.db"
    path.write_bytes(b"my notes")
    with pytest.raises(ColmapDatabaseError, match="not an SQLite database"):
        ColmapDatabase(path)
    assert path.read_bytes() == b"my notes"


def test_another_programs_sqlite_database_is_refused_untouched(tmp_path):
    path = tmp_path / "app.db"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE foo (x)")
    con.commit()
    con.close()
    before = path.read_bytes()
    with pytest.raises(ColmapDatabaseError, match="app.db: an SQLite database of something else \\(tables foo\\)"):
        ColmapDatabase(path)
    assert path.read_bytes() == before


def test_camera_models_written():
    K = np.array([[400.0, 0, 239.5], [0, 400, 179.5], [0, 0, 1]])
    given = Intrinsics(K, "inline", "--K")
    model, params = colmap_camera_params(given)
    assert model == 2 and params.tolist() == [400, 240, 180, 0]  # SIMPLE_RADIAL, k1 = 0
    model, params = colmap_camera_params(given, "as-given")
    assert model == 1 and params.tolist() == [400, 400, 240, 180]  # PINHOLE
    K2 = K.copy()
    K2[1, 1] = 410
    assert colmap_camera_params(Intrinsics(K2, "inline", "--K"))[0] == 1  # two focal lengths: PINHOLE
    from_colmap = Intrinsics(K, "file", "cameras.txt", model="PINHOLE", camera_id=1)
    assert colmap_camera_params(from_colmap)[0] == 1  # a COLMAP camera keeps its model
    radial = Intrinsics(K, "file", "calib.yaml", np.array([0.1, 0, 0, 0, 0]), "OPENCV")
    model, params = colmap_camera_params(radial)
    assert model == 4 and params[4] == 0.1  # distortion given: written with it
    with pytest.raises(ValueError, match="choose from"):
        colmap_camera_params(given, "fisheye")


def test_a_database_written_with_another_camera_setting_is_refused(corner_result, tmp_path):
    path = tmp_path / "db.db"
    with ColmapDatabase(path, "as-given") as db:
        db.add_result(corner_result, "a.png", "b.png")
    with ColmapDatabase(path) as db:
        with pytest.raises(ColmapDatabaseError, match=r"camera 1 \(PINHOLE .*other intrinsics \(SIMPLE_RADIAL"):
            db.add_result(corner_result, "a.png", "b.png")


def _inlier_rows(path) -> dict:
    con = sqlite3.connect(path)
    rows = dict(con.execute("SELECT pair_id, rows FROM two_view_geometries"))
    con.close()
    return rows


def test_pairs_taken_out_of_the_mapping_come_back_when_no_longer_named(corner_result, tmp_path):
    path = tmp_path / "db.db"
    with ColmapDatabase(path) as db:
        db.add_result(corner_result, "x.png", "y.png")
        assert db.set_unlinked([]) == 0  # nothing to do: no extra table in a database no check touched
    con = sqlite3.connect(path)
    assert "llha_unlinked_inliers" not in {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    con.close()
    path = tmp_path / "db2.db"
    with ColmapDatabase(path) as db:
        db.add_result(corner_result, "a.png", "b.png")
        db.add_result(corner_result, "a.png", "c.png")
        before = _inlier_rows(path)
        assert db.set_unlinked([("b.png", "a.png"), ("a.png", "missing.png")]) == 1  # either order; unknown: skipped
        after = _inlier_rows(path)
        ab = colmap_pair_id(1, 2)
        assert after[ab] == 0 and after[colmap_pair_id(1, 3)] == before[colmap_pair_id(1, 3)] > 0
        assert db.has_pair("a.png", "b.png")  # still in the database (a resume does not recompute it)
        assert db.set_unlinked([("a.png", "c.png")]) == 1  # a.png / b.png gets its inliers back
        again = _inlier_rows(path)
        assert again[ab] == before[ab] and again[colmap_pair_id(1, 3)] == 0
        db.add_result(corner_result, "a.png", "c.png")  # rewritten: no longer one a check took out
        assert db.set_unlinked([]) == 0 and _inlier_rows(path) == before
        assert db.set_unlinked([("a.png", "b.png"), ("b.png", "a.png")]) == 1  # a pair named twice counts once
    pycolmap = pytest.importorskip("pycolmap")  # the extra table does not stop COLMAP reading the database

    cdb = pycolmap.Database.open(str(path)) if hasattr(pycolmap.Database, "open") else pycolmap.Database(str(path))
    assert len(cdb.read_two_view_geometry(1, 2).inlier_matches) == 0
    assert len(cdb.read_two_view_geometry(1, 3).inlier_matches) == before[colmap_pair_id(1, 3)]
    cdb.close()
