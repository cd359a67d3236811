"""Build a cached dataset of records: seeded, sharded, resumable."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text
from ..defaults import OPENCV_SIFT_OFFSET_PX
from .records import (
    FALSE_PRIOR_LABEL_PX,
    PairRecord,
    dataset_statistics,
    load_cache,
    load_shard,
    save_shard,
    with_prior_residual,
)

SOURCES = ("synthetic", "rendered", "sfm")


def shard_rng(seed: int, source: str, shard: int) -> np.random.Generator:
    """Each shard has its own stream, so a resumed build gives the same data."""
    tag = sum(ord(c) * 31**i for i, c in enumerate(source)) % (2**31)
    return np.random.default_rng([seed, tag, shard])


def refuse_other_settings(folder: Path, expected: dict) -> None:
    """Raise ``ValueError`` when ``folder`` holds a dataset whose ``info.json`` differs
    from ``expected`` in any of its keys."""
    info_path = folder / "info.json"
    if info_path.exists():
        old = json.loads(info_path.read_text())
        if {k: old.get(k) for k in expected} != expected:
            raise ValueError(f"{folder}: holds a dataset built with other settings ({old}); use another folder")


def _records_in_shard(path: Path) -> int | None:
    """How many records the shard at ``path`` holds; None when there is none readable."""
    try:
        with np.load(path) as z:
            return len(z["counts"])
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def build_sharded(
    folder: str | Path,
    info: dict,
    match_keys: tuple[str, ...],
    make_pair: Callable[[np.random.Generator, int], PairRecord],
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The build loop every source shares: ``info["pairs"]`` records in shards of
    ``info["shard_size"]``, shard ``s`` drawn from ``shard_rng(seed, source, s)``;
    ``make_pair(rng, i)`` makes record ``i``.
    Finished shards are skipped, so an interrupted build resumes and gives the same
    data (and a build for more pairs extends one for fewer, as a fresh build would); a
    folder built with other ``match_keys`` values is refused."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    refuse_other_settings(folder, {k: info[k] for k in match_keys})
    atomic_write_text(folder / "info.json", json.dumps(info, indent=1, default=list))
    pairs, shard_size = info["pairs"], info["shard_size"]
    for s in range(-(-pairs // shard_size)):
        path = folder / f"shard_{s:05d}.npz"
        count = min(shard_size, pairs - s * shard_size)
        if _records_in_shard(path) == count:  # a shard built for fewer pairs (a smaller --pairs) is rebuilt
            if progress:
                progress(count)
            continue
        rng = shard_rng(info["seed"], info["source"], s)
        recs: list[PairRecord] = []
        for k in range(count):
            recs.append(make_pair(rng, s * shard_size + k))
            if progress:
                progress(1)
        save_shard(recs, path)
    return info


def build_synthetic(
    folder: str | Path,
    pairs: int,
    seed: int = 0,
    shard_size: int = 250,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write ``pairs`` geometric synthetic records into ``folder`` (skips finished shards)."""
    from .synthetic import SyntheticConfig, generate_pair

    cfg = SyntheticConfig()
    info = {"source": "synthetic", "pairs": pairs, "seed": seed, "shard_size": shard_size, "config": cfg.__dict__}
    return build_sharded(
        folder, info, ("source", "seed", "shard_size"), lambda rng, _: generate_pair(rng, cfg), progress
    )


def build_rendered(
    folder: str | Path,
    pairs: int,
    textures_dir: str | Path,
    seed: int = 0,
    shard_size: int = 100,
    progress: Callable[[int], None] | None = None,
    cfg=None,
) -> dict:
    """Write ``pairs`` rendered-scene records (real SIFT + NN on scenes textured with the
    photos under ``textures_dir``) into ``folder``; skips finished shards, so an
    interrupted build resumes where it stopped and gives the same data."""
    from .rendered import RenderConfig, TextureBank, generate_rendered_pair

    cfg = cfg or RenderConfig()
    bank = TextureBank(textures_dir)
    info = {
        "source": "rendered",
        "pairs": pairs,
        "seed": seed,
        "shard_size": shard_size,
        "texture_files": len(bank),
        "sift_offset_px": OPENCV_SIFT_OFFSET_PX,  # 0.15: a 0.14 folder (no such key) is not resumed
        "textures_dir": str(textures_dir),
        "config": cfg.__dict__,
    }
    return build_sharded(
        folder,
        info,
        ("source", "seed", "shard_size", "texture_files", "sift_offset_px"),
        lambda rng, _: generate_rendered_pair(rng, bank, cfg),
        progress,
    )


def build_sfm(
    folder: str | Path,
    scenes_root: str | Path,
    cfg=None,
    work_dir: str | Path | None = None,
    shard_size: int = 100,
    progress: Callable[[int], None] | None = None,
    set_total: Callable[[int], None] | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Reconstruct every scene under ``scenes_root`` with pycolmap (cached per scene in
    ``work_dir``, default ``folder/sfm``), keep the trusted ones, select co-visible pairs
    and write their SIFT + NN records labelled with the SfM poses. Resumable at two
    levels: finished scenes and finished shards are reused. ``info.json`` keeps the
    per-scene report (registered images, reprojection error, check against GT)."""
    from ..feature_cache import FeatureCache
    from .sfm import (
        SFM_DATA_VERSION,
        SfmConfig,
        describe_scene,
        list_scenes,
        reconstruct_scene,
        record_from_sfm_pair,
        scene_cameras_by_name,
        scene_usable,
        select_pairs,
    )

    cfg = cfg or SfmConfig()
    folder = Path(folder)
    work_dir = Path(work_dir) if work_dir else folder / "sfm"
    # folders from before an option had its default and keep matching their settings
    settings = {
        k: v
        for k, v in cfg.__dict__.items()
        if k != "threads" and (k, v) not in (("descriptors", "sift"), ("degrade", "none"), ("verification_seed", -1))
    }
    fixed = {
        "source": "sfm",
        "seed": cfg.seed,
        "shard_size": shard_size,
        "scenes_root": str(scenes_root),
        "settings": settings,
        "sift_offset_px": OPENCV_SIFT_OFFSET_PX,  # 0.15: a 0.14 folder (no such key) is not resumed
        "data_version": SFM_DATA_VERSION,
    }
    refuse_other_settings(folder, fixed)  # before reconstructing anything
    scenes = list_scenes(scenes_root)
    jobs, report = [], []
    for i, scene_dir in enumerate(scenes):
        log(f"[{i + 1}/{len(scenes)}] {scene_dir.name}: reconstructing (cached after the first run)")
        scene = reconstruct_scene(scene_dir, work_dir / scene_dir.name, cfg, log=lambda _: None)
        ok, why = scene_usable(scene.summary, cfg)
        pairs = select_pairs(scene, cfg, shard_rng(cfg.seed, "sfm", i)) if ok else []
        entry = {
            **{k: v for k, v in scene.summary.items() if k != "config"},
            "used": ok,
            "why_not": why,
            "pairs": len(pairs),
        }
        report.append(entry)
        log(f"  {describe_scene(scene.summary)}; " + (f"{len(pairs)} pairs" if ok else f"skipped: {why}"))
        jobs += [(scene, a, b, {"covisible": n, "triangulation_deg": ang}) for a, b, n, ang in pairs]
    if not jobs:
        raise ValueError(f"{scenes_root}: no scene gave usable pairs")
    if set_total:
        set_total(len(jobs))
    # work_dir / ".features": no scene can be named so
    cache = FeatureCache(work_dir / ".features", cfg.max_keypoints, cfg.descriptors, cfg.degrade, cfg.seed)
    cameras = {}

    def make_pair(_rng, index):
        scene, a, b, meta = jobs[index]
        if scene.scene not in cameras:
            cameras[scene.scene] = scene_cameras_by_name(scene)
        return record_from_sfm_pair(scene, cameras[scene.scene], a, b, cache, meta)

    info = {**fixed, "pairs": len(jobs), "config": cfg.__dict__, "scenes": report}
    return build_sharded(folder, info, ("pairs", *fixed), make_pair, progress)


def add_prior_residuals(
    src: str | Path,
    dst: str | Path,
    progress: Callable[[], None] | None = None,
    set_total: Callable[[int], None] | None = None,
    false_prior: bool = False,
) -> int:
    """Copy the dataset ``src`` to ``dst`` with the prior pose's residual in every record's side
    information (:func:`~llha_cli.data.records.with_prior_residual`, with ``false_prior`` the
    false matches' prior too), shard for shard: a shard
    already in ``dst`` is kept (resumable). ``info.json`` records the prior's settings.
    Returns the number of pairs; ``progress`` is called once per shard."""
    from .. import prior_pose

    src, dst = Path(src), Path(dst)
    shards = sorted(src.glob("shard_*.npz"))
    if not shards:
        raise FileNotFoundError(f"{src}: no dataset shards (build one with `llha data build`)")
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: the copy must go to another folder than {src}")
    dst.mkdir(parents=True, exist_ok=True)
    info = json.loads((src / "info.json").read_text()) if (src / "info.json").exists() else {}
    info["prior_pose"] = {"source": str(src.resolve()), "min_inliers": prior_pose.PRIOR_MIN_INLIERS,
                          "false_label_px": FALSE_PRIOR_LABEL_PX, "threshold_px": prior_pose.PRIOR_THRESHOLD_PX,
                          "refine_scale_px": prior_pose.PRIOR_REFINE_SCALE_PX, "seed": prior_pose.PRIOR_SEED,
                          "iterations": prior_pose.PRIOR_ITERATIONS, "clip_px": prior_pose.PRIOR_CLIP_PX,
                          "false_prior": false_prior}  # fmt: skip
    refuse_other_settings(dst, {"prior_pose": info["prior_pose"]})  # resuming: the same prior only
    atomic_write_text(dst / "info.json", json.dumps(info, indent=1, default=list))
    if set_total is not None:
        set_total(len(shards))
    pairs = 0
    for shard in shards:
        out = dst / shard.name
        if out.exists():
            with np.load(out) as z:  # the shard's pair count, not its arrays
                pairs += len(z["counts"])
        else:
            records = [with_prior_residual(r, false_prior) for r in load_shard(shard)]
            save_shard(records, out)
            pairs += len(records)
        if progress is not None:
            progress()
    return pairs


def statistics_of(folder: str | Path, max_pairs: int | None = 2000, rule: str = "spec") -> dict:
    return dataset_statistics(load_cache(folder, max_pairs), rule)


def statistics_of_pairs_file(
    path: str | Path, max_pairs: int | None = 2000, rule: str = "spec", feature_cache: str | Path | None = None
) -> dict:
    """:func:`~llha_cli.data.records.dataset_statistics` of a GT ``pairs.jsonl`` (SIFT + NN
    run on its first ``max_pairs`` pairs)."""
    from ..feature_cache import FeatureCache
    from .realpairs import read_pairs_jsonl, record_from_gt_pair

    cache = FeatureCache(feature_cache)
    return dataset_statistics([record_from_gt_pair(p, cache) for p in read_pairs_jsonl(path)[:max_pairs]], rule)
