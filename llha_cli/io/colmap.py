"""Export to a COLMAP database: keypoints, descriptors, raw matches and two-view geometry."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..camera import COLMAP_MODELS, Intrinsics
from ..defaults import (
    COLMAP_CAMERA_MODELS,
    COLMAP_INLIER_SOURCES,
    COLMAP_PIXEL_SHIFT,
    DEFAULT_COLMAP_CAMERA_MODEL,
    MAPPING_DATABASE_INLIERS,
    MIN_MAPPING_INLIERS,
)
from ..errors import LlhaError
from ..geometry import fundamental_from_essential

if TYPE_CHECKING:
    from ..scoring import PairResult

SQLITE_HEADER = b"SQLite format 3\x00"
COLMAP_PAIR_ID_FACTOR = 2147483647


class ColmapDatabaseError(LlhaError, OSError):
    """A COLMAP database that cannot be opened or written, or would become inconsistent."""


COLMAP_CONFIG_CALIBRATED = 2
COLMAP_SCHEMA = (
    """CREATE TABLE IF NOT EXISTS cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
        model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB,
        prior_focal_length INTEGER NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
        name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL,
        CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),
        FOREIGN KEY(camera_id) REFERENCES cameras(camera_id))""",
    "CREATE UNIQUE INDEX IF NOT EXISTS index_name ON images(name)",
    """CREATE TABLE IF NOT EXISTS keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL,
        cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)""",
    """CREATE TABLE IF NOT EXISTS descriptors (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL,
        cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)""",
    """CREATE TABLE IF NOT EXISTS matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL,
        cols INTEGER NOT NULL, data BLOB)""",
    """CREATE TABLE IF NOT EXISTS two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL,
        rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL,
        F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB)""",
    # COLMAP >= 3.12 registers images through rigs and frames; older versions ignore these
    """CREATE TABLE IF NOT EXISTS rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
        ref_sensor_id INTEGER NOT NULL, ref_sensor_type INTEGER NOT NULL)""",
    "CREATE UNIQUE INDEX IF NOT EXISTS rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type)",
    """CREATE TABLE IF NOT EXISTS rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL,
        sensor_type INTEGER NOT NULL, sensor_from_rig BLOB,
        FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE)""",
    "CREATE UNIQUE INDEX IF NOT EXISTS rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type)",
    """CREATE TABLE IF NOT EXISTS frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
        rig_id INTEGER NOT NULL, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE)""",
    """CREATE TABLE IF NOT EXISTS frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL,
        sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL,
        FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE)""",
    "CREATE UNIQUE INDEX IF NOT EXISTS frame_sensor_assignment ON frame_data(data_id, sensor_type)",
)
COLMAP_SENSOR_CAMERA = 0
# The inlier matches of pairs a rotation-cycle check took out of the mapping (ColmapDatabase.set_unlinked):
# COLMAP reads no table it does not know, and a later check can put them back
UNLINKED_TABLE = "llha_unlinked_inliers"
# Per pair, the inlier settings (source, logit cut) its two-view inliers were written with, so that a
# --resume with other settings rewrites exactly the pairs it would otherwise keep, even after an
# interrupted resume left some of each (ColmapDatabase.inlier_settings_changed)
PAIR_SETTINGS_TABLE = "llha_pair_inlier_settings"
# llha 0.29 recorded the settings once per database: read for the pairs that have no row of their own
DATABASE_SETTINGS_TABLE = "llha_inlier_settings"


def colmap_pair_id(image_id1: int, image_id2: int) -> int:
    """COLMAP's pair id: ``min * 2147483647 + max``."""
    a, b = sorted((int(image_id1), int(image_id2)))
    return a * COLMAP_PAIR_ID_FACTOR + b


def check_camera_model(camera_model: str) -> None:
    """ValueError unless ``camera_model`` is one of :data:`~llha_cli.defaults.COLMAP_CAMERA_MODELS`."""
    if camera_model not in COLMAP_CAMERA_MODELS:
        raise ValueError(f"COLMAP camera model {camera_model!r}: choose from {', '.join(COLMAP_CAMERA_MODELS)}")


def colmap_camera_params(intr: Intrinsics, camera_model: str = DEFAULT_COLMAP_CAMERA_MODEL) -> tuple[int, np.ndarray]:
    """(COLMAP model id, float64 params) of intrinsics, principal point in COLMAP's
    convention (+0.5). ``camera_model`` (:data:`~llha_cli.defaults.COLMAP_CAMERA_MODELS`):
    ``radial`` writes a camera given without distortion and with one focal length (inline or
    3 x 3 K, EXIF, the prior) as SIMPLE_RADIAL with k1 = 0, so COLMAP's bundle adjustment
    can estimate the lens's radial distortion; ``as-given`` writes it as PINHOLE. A camera
    read from a COLMAP file keeps its model; one with distortion is written with it."""
    check_camera_model(camera_model)
    K = intr.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_SHIFT, K[1, 2] + COLMAP_PIXEL_SHIFT
    d = np.zeros(4) if intr.distortion is None else np.r_[np.ravel(intr.distortion), np.zeros(4)][:4]
    model = intr.model if intr.model in COLMAP_MODELS else "PINHOLE"
    undistorted_pinhole = intr.camera_id is None and intr.distortion is None and model == "PINHOLE"
    if camera_model == "radial" and undistorted_pinhole and abs(fx - fy) <= 1e-9 * fx:
        model = "SIMPLE_RADIAL"
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") and abs(fx - fy) > 1e-9 * fx:
        model = "OPENCV"
    if intr.distortion is not None and np.ravel(intr.distortion)[4:].any():
        model = "OPENCV"  # coefficients beyond (k1, k2, p1, p2) have no COLMAP counterpart here
    params = {
        "SIMPLE_PINHOLE": [fx, cx, cy],
        "PINHOLE": [fx, fy, cx, cy],
        "SIMPLE_RADIAL": [fx, cx, cy, d[0]],
        "RADIAL": [fx, cx, cy, d[0], d[1]],
        "OPENCV": [fx, fy, cx, cy, d[0], d[1], d[2], d[3]],
    }[model]
    return COLMAP_MODELS[model][0], np.asarray(params, np.float64)


def _quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, np.float64)
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


COLMAP_CORE_TABLES = {"cameras", "images", "keypoints", "matches", "two_view_geometries"}


def check_sqlite_file(path: str | Path) -> None:
    """Raise :class:`ColmapDatabaseError` when ``path`` is a non-empty file that is not an
    SQLite database (a new or empty file is fine: the schema is created)."""
    path = Path(path)
    if path.is_file() and path.stat().st_size > 0:
        with open(path, "rb") as f:
            if f.read(16) != SQLITE_HEADER:
                raise ColmapDatabaseError(
                    f"{path}: not an SQLite database (refusing to overwrite it); "
                    "give a new file name or an existing COLMAP database"
                )


class ColmapDatabase:
    """A COLMAP database opened for adding llha results (created with COLMAP's schema
    when the file is new; existing tables and images are reused).

    Keypoints are stored in COLMAP's pixel convention (+0.5) as float32 N x 2, descriptors
    as uint8 N x 128, matches as uint32 M x 2, E / F / H / qvec / tvec as float64 (COLMAP
    reads them as doubles).
    """

    def __init__(
        self,
        path: str | Path,
        camera_model: str = DEFAULT_COLMAP_CAMERA_MODEL,
        inlier_min_logit: float | None = None,
        inlier_source: str = MAPPING_DATABASE_INLIERS,
    ):
        check_camera_model(camera_model)
        if inlier_source not in COLMAP_INLIER_SOURCES:
            raise ValueError(f"inlier_source {inlier_source!r}: choose from {', '.join(COLMAP_INLIER_SOURCES)}")
        self.path = Path(path)
        self.camera_model = camera_model
        self.inlier_min_logit = inlier_min_logit  # database_inliers: which inliers the mapper gets
        self.inlier_source = inlier_source  # ... and where they come from (pair_inliers)
        check_sqlite_file(self.path)
        try:
            self.db = sqlite3.connect(str(self.path))
            tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if tables and not tables & COLMAP_CORE_TABLES:
                self.db.close()
                listed = ", ".join(sorted(tables)[:5]) + (", ..." if len(tables) > 5 else "")
                raise ColmapDatabaseError(
                    f"{self.path}: an SQLite database of something else (tables {listed}); refusing to add COLMAP's"
                    " tables to it: give a new file name or an existing COLMAP database"
                )
            for stmt in COLMAP_SCHEMA:
                self.db.execute(stmt)
            # made here, committed, not with a pair's first write: a rollback of that would take it away
            columns = "pair_id INTEGER PRIMARY KEY NOT NULL, settings TEXT"
            self.db.execute(f"CREATE TABLE IF NOT EXISTS {PAIR_SETTINGS_TABLE} ({columns})")
            self.db.commit()
            self._columns = {
                t: [r[1] for r in self.db.execute(f"PRAGMA table_info({t})")]
                for t in ("cameras", "images", "descriptors", "two_view_geometries")
            }
            self._has_unlinked = UNLINKED_TABLE in tables  # set_unlinked's table (the schema does not make it)
            self._database_inlier_settings = None  # llha 0.29's one record for every pair (None: none)
            if DATABASE_SETTINGS_TABLE in tables:
                row = self.db.execute(f"SELECT value FROM {DATABASE_SETTINGS_TABLE} WHERE key = 'inliers'").fetchone()
                self._database_inlier_settings = None if row is None else json.loads(row[0])
        except sqlite3.DatabaseError as e:
            raise ColmapDatabaseError(f"{self.path}: not a usable COLMAP database ({e})") from None
        self.replaced: list[tuple[str, int]] = []  # (image name, its match lists dropped) for images re-keypointed

    @property
    def inlier_settings(self) -> dict:
        """How this session writes the two-view inliers: ``{"source", "min_logit"}`` (``min_logit``
        None for every inlier)."""
        logit = self.inlier_min_logit
        return {"source": self.inlier_source, "min_logit": None if logit is None or logit == -np.inf else logit}

    def written_inlier_settings(self, name1: str, name2: str) -> dict | None:
        """The inlier settings the pair's two-view inliers were written with: its own record, else
        the database's (llha 0.29), else None (unknown: a database from before llha 0.29 or from
        elsewhere; or any: an unverified pair, written without inliers)."""
        pid = self._pair_id(name1, name2)
        if pid is not None:
            row = self.db.execute(f"SELECT settings FROM {PAIR_SETTINGS_TABLE} WHERE pair_id = ?", (pid,)).fetchone()
            if row is not None:
                return json.loads(row[0])
        return self._database_inlier_settings

    def inlier_settings_changed(self, name1: str, name2: str) -> bool:
        """Whether the pair's two-view inliers were written with other inlier settings than this
        session's (False when unknown)."""
        written = self.written_inlier_settings(name1, name2)
        return written is not None and written != self.inlier_settings

    def _save_inlier_settings(self, pair_id: int, settings: dict | None) -> None:
        self.db.execute(
            f"INSERT OR REPLACE INTO {PAIR_SETTINGS_TABLE} (pair_id, settings) VALUES (?, ?)",
            (pair_id, json.dumps(settings)),
        )

    @property
    def notes(self) -> list[str]:
        """What this session changed in what the database held: one line, or none."""
        if not self.replaced:
            return []
        dropped = sum(n for _, n in self.replaced)
        which = f"{self.replaced[0][0]} had" if len(self.replaced) == 1 else f"{len(self.replaced)} images had"
        return [
            f"{self.path}: {which} other keypoints (other settings before); replaced them and dropped "
            f"{dropped} earlier match list(s) that indexed the old ones"
        ]

    def __enter__(self) -> "ColmapDatabase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.db.commit()
        self.db.close()

    def camera_id(self, intr: Intrinsics, width: int, height: int) -> int:
        """An existing camera with the same model, size and parameters, or a new one."""
        model, params = colmap_camera_params(intr, self.camera_model)
        for cid, *row in self.db.execute("SELECT camera_id, model, width, height, params FROM cameras"):
            if _same_camera(row, model, width, height, params):
                return int(cid)
        prior = 1 if intr.source in ("file", "inline", "exif") else 0
        cur = self.db.execute(
            "INSERT INTO cameras (model, width, height, params, prior_focal_length) VALUES (?, ?, ?, ?, ?)",
            (model, width, height, params.tobytes(), prior),
        )
        return int(cur.lastrowid)

    def image_id(self, name: str, intr: Intrinsics, width: int, height: int) -> int:
        """The image called ``name`` (reused, camera kept), or a new one with a camera for ``intr``."""
        row = self.db.execute("SELECT image_id, camera_id FROM images WHERE name = ?", (name,)).fetchone()
        if row is not None:
            self._check_camera(name, int(row[1]), intr, width, height)
            return int(row[0])
        cid = self.camera_id(intr, width, height)
        image_id = int(self.db.execute("INSERT INTO images (name, camera_id) VALUES (?, ?)", (name, cid)).lastrowid)
        # a trivial rig per camera and a frame per image, as COLMAP's own feature extractor writes
        row = self.db.execute(
            "SELECT rig_id FROM rigs WHERE ref_sensor_id = ? AND ref_sensor_type = ?", (cid, COLMAP_SENSOR_CAMERA)
        ).fetchone()
        rig_id = (
            row[0]
            if row
            else self.db.execute(
                "INSERT INTO rigs (ref_sensor_id, ref_sensor_type) VALUES (?, ?)", (cid, COLMAP_SENSOR_CAMERA)
            ).lastrowid
        )
        frame_id = self.db.execute("INSERT INTO frames (rig_id) VALUES (?)", (rig_id,)).lastrowid
        self.db.execute(
            "INSERT INTO frame_data (frame_id, data_id, sensor_id, sensor_type) VALUES (?, ?, ?, ?)",
            (frame_id, image_id, cid, COLMAP_SENSOR_CAMERA),
        )
        return image_id

    def _check_camera(self, name: str, camera_id: int, intr: Intrinsics, width: int, height: int) -> None:
        """The image's camera must be the one this result was computed with: otherwise the
        stored two-view geometries and the camera would disagree."""
        model, params = colmap_camera_params(intr, self.camera_model)
        row = self.db.execute(
            "SELECT model, width, height, params FROM cameras WHERE camera_id = ?", (camera_id,)
        ).fetchone()
        if row is None:
            return
        if _same_camera(row, model, width, height, params):
            return
        old = np.frombuffer(row[3], np.float64) if row[3] else np.zeros(0)
        names = {v[0]: k for k, v in COLMAP_MODELS.items()}
        raise ColmapDatabaseError(
            f"{self.path}: image {name!r} is stored with camera {camera_id} ({names.get(int(row[0]), row[0])} "
            f"{np.round(old, 3).tolist()}), this result used other intrinsics ({names[model]} "
            f"{np.round(params, 3).tolist()}, --colmap-camera {self.camera_model}); use a new database or the same "
            "K and --colmap-camera"
        )

    def has_pair(self, name1: str, name2: str) -> bool:
        """Both images with keypoints, and the pair's matches and two-view geometry."""
        ids = []
        for name in (name1, name2):
            row = self.db.execute(
                "SELECT i.image_id FROM images i JOIN keypoints k ON k.image_id = i.image_id WHERE i.name = ?", (name,)
            ).fetchone()
            if row is None:
                return False
            ids.append(int(row[0]))
        pid = colmap_pair_id(*ids)
        return all(
            self.db.execute(f"SELECT 1 FROM {table} WHERE pair_id = ?", (pid,)).fetchone() is not None
            for table in ("matches", "two_view_geometries")
        )

    def set_features(self, image_id: int, keypoints: np.ndarray, descriptors: np.ndarray | None = None) -> None:
        """Store llha's keypoints (N x 2, OpenCV pixels) and descriptors (N x 128). When the
        image already had different keypoints, its matches and geometries, which index
        those, are deleted."""
        kp = (np.asarray(keypoints, np.float32) + np.float32(COLMAP_PIXEL_SHIFT)).astype(np.float32)
        row = self.db.execute("SELECT rows, cols, data FROM keypoints WHERE image_id = ?", (image_id,)).fetchone()
        if row is not None:
            old = np.frombuffer(row[2], np.float32).reshape(row[0], row[1]) if row[2] else np.zeros((0, 2))
            if old.shape[0] == len(kp) and old.shape[1] >= 2 and np.array_equal(old[:, :2], kp):
                return
            lo = image_id * COLMAP_PAIR_ID_FACTOR
            cond = (
                "pair_id BETWEEN ? AND ? OR pair_id % ? = ?",
                (lo, lo + COLMAP_PAIR_ID_FACTOR - 1, COLMAP_PAIR_ID_FACTOR, image_id),
            )
            n = self.db.execute(f"SELECT COUNT(*) FROM matches WHERE {cond[0]}", cond[1]).fetchone()[0]
            self.db.execute(f"DELETE FROM matches WHERE {cond[0]}", cond[1])
            self.db.execute(f"DELETE FROM two_view_geometries WHERE {cond[0]}", cond[1])
            self.db.execute(f"DELETE FROM {PAIR_SETTINGS_TABLE} WHERE {cond[0]}", cond[1])
            name = self.db.execute("SELECT name FROM images WHERE image_id = ?", (image_id,)).fetchone()
            self.replaced.append((name[0] if name else f"image {image_id}", int(n)))
        self.db.execute(
            "INSERT OR REPLACE INTO keypoints (image_id, rows, cols, data) VALUES (?, ?, ?, ?)",
            (image_id, len(kp), 2, np.ascontiguousarray(kp).tobytes()),
        )
        if descriptors is not None:
            desc = np.clip(np.round(np.asarray(descriptors)), 0, 255).astype(np.uint8)
            cols = ["image_id", "rows", "cols", "data"]
            values = [image_id, len(desc), desc.shape[1], np.ascontiguousarray(desc).tobytes()]
            if "type" in self._columns["descriptors"]:  # COLMAP >= 3.13 records the feature type (SIFT = 0)
                cols.append("type")
                values.append(0)
            self.db.execute(
                f"INSERT OR REPLACE INTO descriptors ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})", values
            )

    def add_pair(
        self,
        image_id1: int,
        image_id2: int,
        matches: np.ndarray,
        inliers: np.ndarray,
        E: np.ndarray,
        F_colmap: np.ndarray,
        R: np.ndarray,
        t: np.ndarray,
        config: int = COLMAP_CONFIG_CALIBRATED,
        by_inlier_settings: bool = True,
    ) -> None:
        """Raw matches and the two-view geometry of a pair (image 1 -> image 2 as given;
        swapped into COLMAP's id order when ``image_id1 > image_id2``); ``config``: COLMAP's
        configuration type (:data:`llha_cli.two_view.COLMAP_CONFIGS`). ``by_inlier_settings``:
        whether :attr:`inlier_settings` chose ``inliers`` (recorded for the pair; False: the same
        under any settings, as an unverified pair's none)."""
        matches = np.asarray(matches, np.int64)
        inl = matches[np.asarray(inliers, bool)]
        E, F, R, t = (np.asarray(a, np.float64) for a in (E, F_colmap, R, t))
        if image_id1 > image_id2:
            matches, inl = matches[:, ::-1], inl[:, ::-1]
            E, F = E.T, F.T
            R, t = R.T, -R.T @ t
        pid = colmap_pair_id(image_id1, image_id2)
        m = np.ascontiguousarray(matches, np.uint32)
        self.db.execute(
            "INSERT OR REPLACE INTO matches (pair_id, rows, cols, data) VALUES (?, ?, ?, ?)",
            (pid, len(m), 2, m.tobytes()),
        )
        i = np.ascontiguousarray(inl, np.uint32)
        cols = ["pair_id", "rows", "cols", "data", "config", "F", "E", "H", "qvec", "tvec"]
        values = [
            pid,
            len(i),
            2,
            i.tobytes(),
            int(config),
            np.ascontiguousarray(F).tobytes(),
            np.ascontiguousarray(E).tobytes(),
            np.eye(3).tobytes(),
            _quaternion_wxyz(R).tobytes(),
            np.ascontiguousarray(t.reshape(3)).tobytes(),
        ]
        have = set(self._columns["two_view_geometries"])
        keep = [k for k, c in enumerate(cols) if c in have]
        self._save_inlier_settings(pid, self.inlier_settings if by_inlier_settings else None)
        if self._has_unlinked:  # a rewritten pair is no longer one a check took out
            self.db.execute(f"DELETE FROM {UNLINKED_TABLE} WHERE pair_id = ?", (pid,))
        self.db.execute(
            f"INSERT OR REPLACE INTO two_view_geometries ({', '.join(cols[k] for k in keep)}) "
            f"VALUES ({', '.join('?' * len(keep))})",
            [values[k] for k in keep],
        )

    def _pair_id(self, name1: str, name2: str) -> int | None:
        ids = [self.db.execute("SELECT image_id FROM images WHERE name = ?", (n,)).fetchone() for n in (name1, name2)]
        return None if None in ids else colmap_pair_id(int(ids[0][0]), int(ids[1][0]))

    def set_unlinked(self, pairs) -> int:
        """Take exactly ``pairs`` (``(name1, name2)``) out of the mapping: their inlier
        matches move to :data:`UNLINKED_TABLE` and the two-view geometry keeps its pose
        with none, so COLMAP's mapper does not build on them (as on a pair that fails its
        verification). Pairs an earlier call took out and ``pairs`` does not name get their
        inliers back. Returns how many pairs are out; committed."""
        pairs = list(pairs)
        if not pairs and not self._has_unlinked:
            return 0  # nothing out, nothing to put back: the database stays as COLMAP writes it
        try:
            self.db.execute(f"CREATE TABLE IF NOT EXISTS {UNLINKED_TABLE} (pair_id INTEGER PRIMARY KEY NOT NULL, "
                            "rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB)")  # fmt: skip
            self.db.execute(
                f"UPDATE two_view_geometries SET (rows, cols, data) = (SELECT u.rows, u.cols, u.data FROM "
                f"{UNLINKED_TABLE} u WHERE u.pair_id = two_view_geometries.pair_id) "
                f"WHERE pair_id IN (SELECT pair_id FROM {UNLINKED_TABLE})"
            )
            self.db.execute(f"DELETE FROM {UNLINKED_TABLE}")
            n = 0
            for pid in dict.fromkeys(self._pair_id(a, b) for a, b in pairs):  # a pair named twice counts once
                if pid is None:
                    continue
                self.db.execute(
                    f"INSERT INTO {UNLINKED_TABLE} (pair_id, rows, cols, data) "
                    "SELECT pair_id, rows, cols, data FROM two_view_geometries WHERE pair_id = ?",
                    (pid,),
                )
                n += self.db.execute(
                    "UPDATE two_view_geometries SET rows = 0, data = ? WHERE pair_id = ?", (b"", pid)
                ).rowcount
            self.db.commit()
            self._has_unlinked = True
        except sqlite3.DatabaseError as e:
            self.db.rollback()
            raise ColmapDatabaseError(f"{self.path}: cannot write to the COLMAP database ({e})") from None
        return n

    def add_result(
        self,
        result,
        name1: str,
        name2: str,
        descriptors1: np.ndarray | None = None,
        descriptors2: np.ndarray | None = None,
        inliers: np.ndarray | None = None,
    ) -> tuple[int, int]:
        """Images (by name), keypoints, raw matches and the two-view geometry of one
        :class:`~llha_cli.pipeline.MatchResult`; committed. Returns the two image ids.
        ``inliers``: :func:`pair_inliers` of :attr:`inlier_source` when already computed (M bool;
        a batch fits them where the pair ran), before the logit cut. The geometry written (E, F,
        configuration, pose) is the pose's either way."""
        try:
            id1 = self.image_id(name1, result.intrinsics1, *result.image_size1)
            id2 = self.image_id(name2, result.intrinsics2, *result.image_size2)
            if id1 == id2:
                raise ColmapDatabaseError(f"{self.path}: both images are named {name1!r}")
            self.set_features(id1, result.keypoints1, descriptors1)
            self.set_features(id2, result.keypoints2, descriptors2)
            F = colmap_fundamental(result.E, result.intrinsics1.K, result.intrinsics2.K)
            config = result.geometry.colmap_config if result.geometry is not None else COLMAP_CONFIG_CALIBRATED
            # an unverified pair keeps its raw matches but no inlier matches, as COLMAP stores a pair
            # that fails its own verification: the mapper does not build on it
            verified = getattr(result, "verified", True)
            if verified:
                if inliers is None:
                    inliers = pair_inliers(result, self.inlier_source)
                elif len(inliers) != len(result.matches):
                    raise ValueError(f"{len(inliers)} inliers given for {len(result.matches)} matches")
                inliers = database_inliers(inliers, result.scores, self.inlier_min_logit)
            else:
                inliers = np.zeros(len(result.matches), bool)
            self.add_pair(id1, id2, result.matches, inliers, result.E, F, result.R, result.t, config, verified)
            self.db.commit()
        except sqlite3.DatabaseError as e:
            self.db.rollback()
            raise ColmapDatabaseError(f"{self.path}: cannot write to the COLMAP database ({e})") from None
        except ColmapDatabaseError:
            self.db.rollback()
            raise
        return id1, id2


def _same_camera(row, model: int, width: int, height: int, params: np.ndarray) -> bool:
    """Whether a ``cameras`` row (model, width, height, params blob) is this camera."""
    m, w, h, blob = row
    if (m, w, h) != (model, width, height) or blob is None:
        return False
    old = np.frombuffer(blob, np.float64)
    return old.shape == params.shape and bool(np.allclose(old, params, rtol=1e-9, atol=1e-9))


def fundamental_inliers(
    result: "PairResult", threshold_px: float, seed: int = 0, max_iterations: int | None = None
) -> np.ndarray:
    """The matches (M bool) of a pair ``result`` within ``threshold_px`` (Sampson, pixels) of a
    fundamental matrix fitted to its network-kept matches (PoseLib, PROSAC by score, at most
    ``max_iterations``): inliers that do not depend on the focal length the pose assumed. On the
    keypoints as detected (lens distortion, when given, is not removed: COLMAP's own F does the
    same). ``result.inliers`` when the fit fails (fewer than 8 kept matches, degenerate)."""
    from ..robust import fundamental_matrix

    kept = np.flatnonzero(np.asarray(result.network_inliers, bool))
    m = np.asarray(result.matches)[kept]
    pts1 = np.asarray(result.keypoints1, np.float64)[m[:, 0]]
    pts2 = np.asarray(result.keypoints2, np.float64)[m[:, 1]]
    scores = np.asarray(result.scores, np.float64)[kept]
    fit = fundamental_matrix(pts1, pts2, threshold_px, seed, scores=scores, max_iterations=max_iterations)
    if fit is None:
        return np.asarray(result.inliers, bool)
    out = np.zeros(len(result.matches), bool)
    out[kept[fit[1]]] = True
    return out


def pair_inliers(result: "PairResult", source: str = MAPPING_DATABASE_INLIERS) -> np.ndarray:
    """A pair's inliers (M bool) from ``source`` (:data:`~llha_cli.defaults.COLMAP_INLIER_SOURCES`):
    ``pose``, the pose's; ``fundamental``, :func:`fundamental_inliers` at the pose's own threshold,
    seed and iteration cap (``result.settings``), so a batch's workers and the database agree."""
    if source not in COLMAP_INLIER_SOURCES:
        raise ValueError(f"inlier source {source!r}: choose from {', '.join(COLMAP_INLIER_SOURCES)}")
    if source == "pose":
        return np.asarray(result.inliers, bool)
    from ..matcher_config import default_ransac_threshold_px

    s = result.settings
    threshold = s.get("ransac_threshold_px") or default_ransac_threshold_px(s.get("robust", "auto"))
    return fundamental_inliers(result, float(threshold), int(s.get("seed", 0)), s.get("ransac_iterations"))


def database_inliers(inliers: np.ndarray, logits: np.ndarray, min_logit: float | None) -> np.ndarray:
    """The inlier matches a COLMAP database gets for a pair: its ``inliers`` (M bool, :func:`pair_inliers`)
    whose network ``logits`` (M) are above ``min_logit``, or all of them when None or when
    fewer than :data:`~llha_cli.defaults.MIN_MAPPING_INLIERS` are (so no pair loses its
    link). The pose itself, and the result files, keep every inlier."""
    inliers = np.asarray(inliers, bool)
    if min_logit is None:
        return inliers
    strong = inliers & (np.asarray(logits, np.float64) > float(min_logit))
    return strong if int(strong.sum()) >= MIN_MAPPING_INLIERS else inliers


def colmap_fundamental(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F for COLMAP's keypoint convention (principal point +0.5), unit Frobenius norm."""
    s = COLMAP_PIXEL_SHIFT
    shift = np.array([[0, 0, s], [0, 0, s], [0, 0, 0]])
    return fundamental_from_essential(E, np.asarray(K1) + shift, np.asarray(K2) + shift)
