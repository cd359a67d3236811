"""Build a cached dataset of records: seeded, sharded, resumable."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .records import PairRecord, dataset_statistics, load_cache, save_shard

SOURCES = ("synthetic", "rendered")


def shard_rng(seed: int, source: str, shard: int) -> np.random.Generator:
    """Each shard has its own stream, so a resumed build gives the same data."""
    tag = sum(ord(c) * 31**i for i, c in enumerate(source)) % (2**31)
    return np.random.default_rng([seed, tag, shard])


def build_sharded(
    folder: str | Path,
    info: dict,
    match_keys: tuple[str, ...],
    make_pair: Callable[[np.random.Generator], PairRecord],
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The build loop every source shares: ``info["pairs"]`` records in shards of
    ``info["shard_size"]``, shard ``s`` drawn from ``shard_rng(seed, source, s)``.
    Finished shards are skipped, so an interrupted build resumes and gives the same
    data; a folder built with other ``match_keys`` values is refused."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    info_path = folder / "info.json"
    if info_path.exists():
        old = json.loads(info_path.read_text())
        if {k: old.get(k) for k in match_keys} != {k: info[k] for k in match_keys}:
            raise ValueError(f"{folder}: holds a dataset built with other settings ({old}); use another folder")
    info_path.write_text(json.dumps(info, indent=1, default=list))
    pairs, shard_size = info["pairs"], info["shard_size"]
    for s in range(-(-pairs // shard_size)):
        path = folder / f"shard_{s:05d}.npz"
        count = min(shard_size, pairs - s * shard_size)
        if path.exists():
            if progress:
                progress(count)
            continue
        rng = shard_rng(info["seed"], info["source"], s)
        recs: list[PairRecord] = []
        for _ in range(count):
            recs.append(make_pair(rng))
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
    return build_sharded(folder, info, ("source", "seed", "shard_size"), lambda rng: generate_pair(rng, cfg), progress)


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
    info = {"source": "rendered", "pairs": pairs, "seed": seed, "shard_size": shard_size,
            "texture_files": len(bank), "textures_dir": str(textures_dir), "config": cfg.__dict__}
    return build_sharded(folder, info, ("source", "seed", "shard_size", "texture_files"),
                         lambda rng: generate_rendered_pair(rng, bank, cfg), progress)


def statistics_of(folder: str | Path, max_pairs: int | None = 2000, rule: str = "spec") -> dict:
    return dataset_statistics(load_cache(folder, max_pairs), rule)
