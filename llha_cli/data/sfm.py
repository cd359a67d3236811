"""Data source 3: real photo collections with structure-from-motion pseudo ground truth.

For each scene folder (``images/`` plus optional ``meta/intrinsics_prior.json`` and
``meta/gt_cameras.json``, the layout of the project's development scene collections):

1. :func:`reconstruct_scene` recovers the cameras with pycolmap (its SIFT, exhaustive
   matching, incremental mapping), one SIMPLE_RADIAL camera per scene seeded with the
   focal prior when there is one. The result is cached in a work folder.
2. :func:`check_against_gt` compares the recovered relative poses with the scene's
   ground truth where it exists (this is how we know the pseudo ground truth is good).
3. :func:`select_pairs` keeps co-visible pairs: enough shared 3-D points and a median
   triangulation angle large enough for the pose to be defined.
4. :func:`record_from_sfm_pair` runs *our* protocol on each pair (OpenCV SIFT 2000 +
   nearest neighbour, no ratio filter) and labels it with the SfM pose. Keypoints are
   normalised through the SfM camera (so lens distortion is removed), ``K`` in the record
   is its pinhole part (for pixel-scaled labels). Keypoints (pixel centres at integers)
   move by +0.5 px into COLMAP's convention before its camera model normalises them. Data
   version 1 (before llha 0.15, which trained every checkpoint so far) left that shift
   out, a bias in the labels of 0.25 px with OpenCV's own offset in its keypoints (0.5 px
   had it not been there), well inside the 1.5-3 px training labels.

pycolmap is a training-only extra (``pip install "llha[train]"``); this module imports
it lazily so the rest of the package works without it.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text
from ..defaults import COLMAP_PIXEL_SHIFT, DEFAULT_MAX_KEYPOINTS
from ..features import match_nearest_neighbour, side_information
from ..geometry import camera_matrix_to_size, keypoints_to_size
from ..images import IMAGE_SUFFIXES
from .records import PairRecord, make_record

# 1: keypoints went to COLMAP's camera model without COLMAP_PIXEL_SHIFT (before 0.15); 2: side information
# (ratio, mutual) only (before 0.18); 3: and each match's keypoint frame change (N x 5 side information)
SFM_DATA_VERSION = 3


@dataclass(frozen=True)
class SfmConfig:
    """How scenes are reconstructed and which pairs are kept."""

    max_images: int = 0  # per scene, evenly spaced in name order; 0 = every image (matching is quadratic)
    max_features: int = 4096  # pycolmap SIFT features per image, for the reconstruction only
    refine_focal: bool = True  # let bundle adjustment refine the prior focal length
    use_focal_prior: bool = True  # meta/intrinsics_prior.json's focal; False: COLMAP's own guess, as for a new user
    init_min_tri_angle: float = 16.0  # COLMAP's default for the initial pair, degrees
    min_registered_fraction: float = 0.5  # scenes registering fewer images are skipped
    max_reprojection_px: float = 1.5  # scenes with a worse mean reprojection error are skipped
    max_gt_rotation_deg: float = 3.0  # scenes with GT cameras: median relative-rotation error allowed
    min_covisible: int = 50  # shared 3-D points for a pair to count as co-visible
    min_triangulation_deg: float = 2.0  # median angle between the two rays of shared points
    pairs_per_scene: int = 1000  # at most this many pairs per scene (random, seeded)
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS  # our protocol's SIFT budget per image
    descriptors: str = "sift"  # the records' nearest neighbours on SIFT or RootSIFT (features.DESCRIPTOR_KINDS)
    degrade: str = "none"  # "handheld": SIFT on downscaled, blurred, noisy copies of the photos (data.degrade)
    threads: int = 2
    seed: int = 0
    verification_seed: int = -1  # COLMAP's two-view verification RANSAC seed (-1: COLMAP's own default stream)


@dataclass
class SceneCameras:
    """A reconstructed scene: per registered image its pinhole ``K`` (3 x 3), ``R`` (3 x 3),
    ``t`` (3) with ``x_cam = R X + t``, and the scene summary."""

    scene: str
    images_dir: Path
    model_dir: Path
    K: dict[str, np.ndarray] = field(default_factory=dict)
    R: dict[str, np.ndarray] = field(default_factory=dict)
    t: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict = field(default_factory=dict)


def _pycolmap():
    try:
        import pycolmap
    except ImportError:
        raise ValueError('the sfm source needs pycolmap: pip install "llha[train]"') from None
    return pycolmap


def list_scenes(root: str | Path) -> list[Path]:
    """Scene folders under ``root`` (each with an ``images/`` folder), sorted by name;
    ``root`` may itself be one scene."""
    root = Path(root)
    if (root / "images").is_dir():
        return [root]
    scenes = sorted(p for p in root.iterdir() if (p / "images").is_dir()) if root.is_dir() else []
    if not scenes:
        raise ValueError(f"{root}: no scene folders with an images/ subfolder")
    return scenes


def scene_images(scene_dir: Path, max_images: int) -> list[str]:
    """Image names of a scene, evenly subsampled to at most ``max_images`` (deterministic)."""
    names = sorted(p.name for p in (scene_dir / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if 0 < max_images < len(names):
        idx = np.round(np.linspace(0, len(names) - 1, max_images)).astype(int)
        names = [names[i] for i in idx]
    return names


def _intrinsics_prior(scene_dir: Path) -> dict:
    p = scene_dir / "meta" / "intrinsics_prior.json"
    return json.loads(p.read_text()) if p.exists() else {}


def focal_prior(scene_dir: Path) -> dict | None:
    """``meta/intrinsics_prior.json`` when it gives a focal length (pixels), else None."""
    d = _intrinsics_prior(scene_dir)
    return d if d.get("f") else None


def cameras_per_image(scene_dir: Path) -> bool:
    """Whether the scene's photos come from many cameras (``"per_image": true`` in
    ``meta/intrinsics_prior.json``, e.g. internet photos): then every image gets its own
    camera and focal length."""
    return bool(_intrinsics_prior(scene_dir).get("per_image"))


def reconstruct_scene(
    scene_dir: str | Path, work_dir: str | Path, cfg: SfmConfig = SfmConfig(), log: Callable[[str], None] = print
) -> SceneCameras:
    """Reconstruct one scene with pycolmap, or load the cached result from ``work_dir``.

    The largest model is kept. ``summary.json`` in ``work_dir`` records images in and
    registered, points, mean reprojection error, the prior and final focal, seconds per
    stage, and (with ground truth) :func:`check_against_gt`."""
    pycolmap = _pycolmap()
    pycolmap.logging.minloglevel = 1  # warnings and errors only: INFO is thousands of lines per scene
    scene_dir, work_dir = Path(scene_dir), Path(work_dir)
    summary_path, model_dir = work_dir / "summary.json", work_dir / "model"
    if summary_path.exists():
        old = json.loads(summary_path.read_text())
        finished = model_dir.exists() or not old.get("n_registered")
        if finished and _reconstruction_settings(old.get("config", {})) == _reconstruction_settings(asdict(cfg)):
            return load_scene(scene_dir, work_dir)
    if work_dir.exists():  # interrupted, or made with other settings: start this scene again
        shutil.rmtree(work_dir)
    work_dir.mkdir(parents=True)
    names = scene_images(scene_dir, cfg.max_images)
    prior = focal_prior(scene_dir) if cfg.use_focal_prior else None
    if len(names) < 2:  # nothing to reconstruct (and pycolmap reads every image when given none)
        summary = {"scene": scene_dir.name, "n_input": len(names), "n_registered": 0, "config": asdict(cfg)}
        atomic_write_text(summary_path, json.dumps(summary, indent=1))
        return load_scene(scene_dir, work_dir, summary)
    db = work_dir / "database.db"
    times = {}

    per_image = cameras_per_image(scene_dir)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    if prior and not per_image:
        cx, cy = _principal_point(prior, scene_dir / "images" / names[0])
        reader.camera_params = f"{prior['f']},{cx},{cy},0"
    extract = pycolmap.FeatureExtractionOptions()
    extract.num_threads = cfg.threads
    extract.use_gpu = False
    extract.sift.max_num_features = cfg.max_features
    t0 = time.perf_counter()
    mode = pycolmap.CameraMode.PER_IMAGE if per_image else pycolmap.CameraMode.SINGLE
    pycolmap.extract_features(
        db,
        scene_dir / "images",
        image_names=names,
        camera_mode=mode,
        reader_options=reader,
        extraction_options=extract,
        device=pycolmap.Device.cpu,
    )
    times["extract_s"] = time.perf_counter() - t0
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = cfg.threads
    match.use_gpu = False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = cfg.verification_seed
    t0 = time.perf_counter()
    pycolmap.match_exhaustive(db, matching_options=match, verification_options=verification, device=pycolmap.Device.cpu)
    times["match_s"] = time.perf_counter() - t0
    summary = {
        "scene": scene_dir.name,
        "n_input": len(names),
        "n_registered": 0,
        "per_image_cameras": per_image,
        "prior_focal": prior and prior["f"],
        "prior_source": prior and prior.get("source"),
        "times": times,
        "config": asdict(cfg),
        "attempts": [],
    }
    # COLMAP's defaults first; when too few images register, relax the initial-pair test
    # (forward motion, small baselines), then also drop the focal prior (EXIF can be wrong).
    best = None
    for attempt, (relaxed, use_prior) in enumerate(((False, True), (True, True), (True, False))):
        if not use_prior and not prior:  # nothing to drop
            continue
        if not use_prior:
            _drop_focal_prior(pycolmap, db)
        t0 = time.perf_counter()
        models = _incremental_mapping(
            pycolmap,
            db,
            scene_dir / "images",
            work_dir / f"sparse{attempt}",
            cfg,
            len(names),
            relaxed,
            refine_focal=cfg.refine_focal or not (prior and use_prior),
        )
        times[f"map{attempt}_s"] = time.perf_counter() - t0
        rec = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
        n_reg = rec.num_reg_images() if rec is not None else 0
        summary["attempts"].append(
            {"relaxed_init": relaxed, "focal_prior": bool(prior and use_prior), "n_registered": n_reg}
        )
        if rec is not None and (best is None or n_reg > best.num_reg_images()):
            best = rec
        if best is not None and best.num_reg_images() >= cfg.min_registered_fraction * len(names):
            break
    if best is not None:
        model_dir.mkdir()
        best.write(model_dir)
        cams = list(best.cameras.values())
        summary.update(
            n_registered=best.num_reg_images(),
            n_points3D=best.num_points3D(),
            mean_reprojection_px=best.compute_mean_reprojection_error(),
            focal=[c.mean_focal_length() for c in cams],
            camera_params=[list(c.params) for c in cams],
        )
    for d in work_dir.glob("sparse*"):
        shutil.rmtree(d, ignore_errors=True)
    scene = load_scene(scene_dir, work_dir, summary)
    gt = scene_dir / "meta" / "gt_cameras.json"
    if gt.exists() and scene.R:
        summary["gt_check"] = check_against_gt(scene, gt)
    atomic_write_text(summary_path, json.dumps(summary, indent=1))  # last: its presence marks the scene finished
    log(describe_scene(summary))
    return scene


def _reconstruction_settings(cfg: dict) -> dict:
    """The config fields a cached reconstruction depends on (missing = the default,
    which older caches used)."""
    keys = (
        "max_images",
        "max_features",
        "refine_focal",
        "use_focal_prior",
        "init_min_tri_angle",
        "min_registered_fraction",
        "seed",
        "verification_seed",
    )
    default = asdict(SfmConfig())
    return {k: cfg.get(k, default[k]) for k in keys}


def _principal_point(prior: dict, first_image: Path) -> tuple[float, float]:
    """The prior's principal point, else the centre of the scene's first image."""
    if prior.get("cx") is not None and prior.get("cy") is not None:
        return float(prior["cx"]), float(prior["cy"])
    import cv2

    img = cv2.imread(str(first_image), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{first_image}: not a readable image")
    return img.shape[1] / 2.0, img.shape[0] / 2.0


def _incremental_mapping(
    pycolmap, db: Path, images: Path, out: Path, cfg: SfmConfig, n_images: int, relaxed: bool, refine_focal: bool
) -> dict:
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = cfg.threads
    opts.random_seed = cfg.seed
    opts.ba_refine_focal_length = refine_focal
    opts.mapper.init_min_tri_angle = cfg.init_min_tri_angle / (4 if relaxed else 1)
    if relaxed:
        opts.mapper.init_max_forward_motion = 0.99
    opts.min_model_size = min(opts.min_model_size, n_images)  # small collections are still useful
    out.mkdir(parents=True, exist_ok=True)
    return pycolmap.incremental_mapping(db, images, out, opts)


def _drop_focal_prior(pycolmap, db: Path) -> None:
    """Mark the database cameras' focal lengths as guesses, so mapping estimates them."""
    database = pycolmap.Database.open(db) if hasattr(pycolmap.Database, "open") else pycolmap.Database(db)
    try:
        for cam in database.read_all_cameras():
            cam.has_prior_focal_length = False
            database.update_camera(cam)
    finally:
        database.close()


def load_scene(scene_dir: str | Path, work_dir: str | Path, summary: dict | None = None) -> SceneCameras:
    """Read a reconstruction cached by :func:`reconstruct_scene`."""
    scene_dir, work_dir = Path(scene_dir), Path(work_dir)
    if summary is None:
        summary = json.loads((work_dir / "summary.json").read_text())
    out = SceneCameras(scene_dir.name, scene_dir / "images", work_dir / "model", summary=summary)
    if not summary.get("n_registered"):
        return out
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(work_dir / "model")
    for image in rec.images.values():
        if not image.has_pose:
            continue
        cam = image.camera
        pose = image.cam_from_world()
        out.K[image.name] = np.array(
            [[cam.focal_length_x, 0, cam.principal_point_x], [0, cam.focal_length_y, cam.principal_point_y], [0, 0, 1]],
            float,
        )
        out.R[image.name] = np.asarray(pose.rotation.matrix(), float)
        out.t[image.name] = np.asarray(pose.translation, float)
    return out


def relative_pose(R1, t1, R2, t2) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 2 relative to camera 1 (``x2 = R x1 + t``), ``t`` of unit length."""
    R = R2 @ R1.T
    t = t2 - R @ t1
    return R, t / max(np.linalg.norm(t), 1e-12)


def _angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def _gt_pose(entry: dict) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(entry["R"], float), np.asarray(entry["t"], float)


def check_against_gt(scene: SceneCameras, gt_path: str | Path) -> dict:
    """Relative-pose errors of the reconstruction against ``gt_cameras.json`` over all
    pairs of images registered in both: rotation (deg) and translation direction (deg),
    median and 90th percentile, plus the GT focal for comparison."""
    gt = json.loads(Path(gt_path).read_text())["images"]
    names = sorted(n for n in scene.R if n in gt)
    rot, tra = [], []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            Rs, ts = relative_pose(scene.R[a], scene.t[a], scene.R[b], scene.t[b])
            Rg, tg = relative_pose(*_gt_pose(gt[a]), *_gt_pose(gt[b]))
            rot.append(_angle_deg(Rs.T @ Rg))
            tra.append(math.degrees(math.acos(np.clip(float(ts @ tg), -1.0, 1.0))))
    if not rot:
        return {"pairs": 0}
    gt_f = float(np.median([np.asarray(gt[n]["K"])[0, 0] for n in names]))
    return {
        "pairs": len(rot),
        "rot_err_median_deg": float(np.median(rot)),
        "rot_err_p90_deg": float(np.percentile(rot, 90)),
        "t_err_median_deg": float(np.median(tra)),
        "t_err_p90_deg": float(np.percentile(tra, 90)),
        "gt_focal": gt_f,
    }


def describe_scene(s: dict) -> str:
    """One line per scene for logs and the build report."""
    line = f"{s['scene']}: {s.get('n_registered', 0)}/{s['n_input']} registered"
    if len(s.get("attempts", ())) > 1:
        line += f" (mapping attempt {len(s['attempts'])})"
    if s.get("n_registered"):
        line += f", {s['n_points3D']} points, reproj {s['mean_reprojection_px']:.2f} px, f {np.median(s['focal']):.0f}"
        line += f" (median of {len(s['focal'])} cameras)" if len(s["focal"]) > 1 else ""
        line += f" (prior {s['prior_focal']:.0f})" if s.get("prior_focal") else " (no prior)"
    g = s.get("gt_check")
    if g and g.get("pairs"):
        line += (
            f"; vs GT over {g['pairs']} pairs: rot {g['rot_err_median_deg']:.2f} deg median, "
            f"t {g['t_err_median_deg']:.1f} deg"
        )
    return line


def scene_usable(s: dict, cfg: SfmConfig) -> tuple[bool, str]:
    """Whether a reconstruction is trusted as pseudo ground truth, and why not."""
    if s["n_input"] < 2:
        return False, "fewer than 2 images"
    if not s.get("n_registered"):
        return False, "nothing registered"
    if s["n_registered"] < cfg.min_registered_fraction * s["n_input"]:
        return False, f"only {s['n_registered']}/{s['n_input']} registered"
    if s["mean_reprojection_px"] > cfg.max_reprojection_px:
        return False, f"mean reprojection error {s['mean_reprojection_px']:.2f} px"
    g = s.get("gt_check") or {}
    if g.get("pairs") and g["rot_err_median_deg"] > cfg.max_gt_rotation_deg:
        return False, f"median rotation error {g['rot_err_median_deg']:.1f} deg against the scene's GT cameras"
    return True, ""


def select_pairs(scene: SceneCameras, cfg: SfmConfig, rng: np.random.Generator) -> list[tuple[str, str, int, float]]:
    """Co-visible pairs ``(name1, name2, shared points, median triangulation angle deg)``:
    at least ``min_covisible`` shared 3-D points and a median ray angle of at least
    ``min_triangulation_deg``; at most ``pairs_per_scene``, drawn with ``rng``."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(scene.model_dir)
    xyz = {pid: np.asarray(p.xyz) for pid, p in rec.points3D.items()}
    tracks, centers = {}, {}
    for image in rec.images.values():
        if image.has_pose:
            tracks[image.name] = {p.point3D_id for p in image.points2D if p.has_point3D()}
            centers[image.name] = np.asarray(image.projection_center())
    names = sorted(tracks)
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            shared = tracks[a] & tracks[b]
            if len(shared) < cfg.min_covisible:
                continue
            X = np.stack([xyz[p] for p in shared])
            r1, r2 = X - centers[a], X - centers[b]
            cos = np.sum(r1 * r2, 1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1) + 1e-12)
            angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))
            if angle >= cfg.min_triangulation_deg:
                out.append((a, b, len(shared), angle))
    if len(out) > cfg.pairs_per_scene:
        keep = np.sort(rng.choice(len(out), cfg.pairs_per_scene, replace=False))
        out = [out[k] for k in keep]
    return out


def normalize_with_camera(camera, keypoints: np.ndarray) -> np.ndarray:
    """Pixel keypoints (N x 2) to undistorted normalised coordinates through a pycolmap camera."""
    if len(keypoints) == 0:
        return np.zeros((0, 2))
    return np.asarray(camera.cam_from_img(np.asarray(keypoints, np.float64)), np.float64).reshape(-1, 2)


def record_from_sfm_pair(
    scene: SceneCameras, cameras: dict, name1: str, name2: str, cache, meta: dict | None = None
) -> PairRecord:
    """Our SIFT + NN protocol on one pair, labelled with the SfM relative pose.
    ``cameras`` maps image name to its pycolmap camera; ``cache`` is a
    :class:`~llha_cli.feature_cache.FeatureCache`. Features of a downscaled copy of an
    image (a cache with ``degrade``) are mapped back through the full-size camera, and the
    record's ``K`` is the copy's, so pixel labels are at the resolution SIFT saw."""
    f1, f2 = cache.get(scene.images_dir / name1), cache.get(scene.images_dir / name2)
    m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    normalised, Ks = [], []
    for f, name, idx in ((f1, name1, m.idx1), (f2, name2, m.idx2)):
        cam = cameras[name]
        full = (cam.width, cam.height)
        if tuple(f.image_size) != full and not (cache.degrade != "none" and is_downscaled_copy(f.image_size, full)):
            raise ValueError(
                f"{scene.images_dir / name}: read as {f.image_size[0]}x{f.image_size[1]} but pycolmap "
                f"saw {cam.width}x{cam.height} (EXIF rotation?); store the pixels upright"
            )
        colmap_px = keypoints_to_size(f.keypoints[idx], f.image_size, full) + COLMAP_PIXEL_SHIFT
        normalised.append(normalize_with_camera(cam, colmap_px))
        Ks.append(camera_matrix_to_size(scene.K[name], full, f.image_size))
    corr = np.concatenate(normalised, 1).reshape(-1, 4)
    R, t = relative_pose(scene.R[name1], scene.t[name1], scene.R[name2], scene.t[name2])
    meta = {"scene": scene.scene, "image1": name1, "image2": name2, **(meta or {})}
    return make_record(
        corr, side_information(m, f1.scale_angle, f2.scale_angle), R, t, Ks[0], Ks[1], source="sfm", meta=meta
    )


def is_downscaled_copy(size: tuple[int, int], full_size: tuple[int, int]) -> bool:
    """Whether an image of ``size`` (w, h) is a downscaled copy of one of ``full_size``: no
    axis larger, and both axes scaled alike to within a pixel of the copy (rounding)."""
    (w, h), (fw, fh) = size, full_size
    if w > fw or h > fh:
        return False
    return abs(w / fw - h / fh) * min(w, h) <= 1.0


def scene_cameras_by_name(scene: SceneCameras) -> dict:
    """Image name to pycolmap camera, for :func:`record_from_sfm_pair`."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(scene.model_dir)
    return {im.name: rec.cameras[im.camera_id] for im in rec.images.values() if im.has_pose}
