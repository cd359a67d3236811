"""Pair selection that scales: how many of the co-visible pairs each pairing finds, and at
what cost, per scene and on all scenes pooled into one folder.

    python benchmarks/bench_retrieval.py --models DATA/sfm [--window 10] [--retrieval 20] [--pool-all]

``--models``: the ``sfm`` folder of ``llha data build DATA --source sfm`` (one COLMAP model
per scene of ``../shared/data/scenes``). Ground truth: the registered images of each model,
a pair co-visible when the images share at least 50 of its 3-D points. Pairings: a window
by name, retrieval alone (``--retrieval``, :mod:`llha_cli.retrieval`), both (llha batch
``--colmap-db``'s default above 100 images), against all pairs. Pooled: every scene's
images in one folder, retrieval over all of them (cross-scene pairs are wasted work);
the cost of the retrieval step at 50, 200 and all images. ``--pool-all``: the pooled
folder holds every image of the scene folders, not only the modelled ones (the others
count for "within a scene" and cost, the recall stays over the modelled pairs), at 50,
200, 1000 and all images.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from itertools import combinations
from pathlib import Path

import numpy as np

from llha_cli.retrieval import global_descriptors, retrieval_neighbours

SCENES = Path(__file__).resolve().parents[2] / "shared" / "data" / "scenes"
MIN_COVISIBLE = 50


def covisible_pairs(model_dir: Path) -> tuple[list[str], set[tuple[str, str]]]:
    """Registered image names (sorted) and the pairs sharing at least MIN_COVISIBLE points."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(model_dir))
    names = {i: im.name for i, im in rec.images.items()}
    shared = Counter()
    for p in rec.points3D.values():
        ids = sorted({e.image_id for e in p.track.elements})
        shared.update(combinations(ids, 2))
    pairs = {tuple(sorted((names[a], names[b]))) for (a, b), n in shared.items() if n >= MIN_COVISIBLE}
    return sorted(names.values()), pairs


def window_pairs(n: int, w: int) -> set[tuple[int, int]]:
    return {(i, j) for i in range(n) for j in range(i + 1, min(n, i + w + 1))}


def pooled_scores(chosen, images: list, covisible: set) -> tuple[float, float]:
    """(recall of the ``covisible`` (scene, name, name) pairs, % of the pairs within one scene)
    of index pairs ``chosen`` into ``images`` ((scene, path) tuples)."""
    same = [(images[i][0], *sorted((images[i][1].name, images[j][1].name)))
            for i, j in chosen if images[i][0] == images[j][0]]  # fmt: skip
    return len(set(same) & covisible) / max(1, len(covisible)), 100 * len(same) / max(1, len(chosen))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, required=True, help="the sfm/ folder of an `llha data build --source sfm`")
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--retrieval", type=int, default=20)
    ap.add_argument("--pool-all", action="store_true", help="pool every image of the scene folders (up to 1000+)")
    args = ap.parse_args()
    scenes = []
    for model in sorted(args.models.glob("*/model")):
        names, gt = covisible_pairs(model)
        if len(names) >= 2 and gt:
            scenes.append((model.parent.name, [SCENES / model.parent.name / "images" / n for n in names], gt))
    print(
        f"| scene | images | co-visible pairs | window {args.window} | retrieval {args.retrieval} | both | all pairs |"
    )
    print("|---|---|---|---|---|---|---|")
    totals = np.zeros((4, 2))
    vectors = {}
    for scene, paths, gt in scenes:
        n = len(paths)
        v = vectors[scene] = global_descriptors(paths)
        w = window_pairs(n, args.window)
        r = set(retrieval_neighbours(v, args.retrieval))
        cells = []
        for k, chosen in enumerate((w, r, w | r, set(combinations(range(n), 2)))):
            names = {tuple(sorted((paths[i].name, paths[j].name))) for i, j in chosen}
            found = len(names & gt)
            totals[k] += (found, len(chosen))
            cells.append(f"{100 * found / len(gt):.0f}% of {len(chosen)}")
        print(f"| {scene} | {n} | {len(gt)} | " + " | ".join(cells) + " |", flush=True)
    n_gt = sum(len(gt) for *_, gt in scenes)
    print("| all scenes | | {} | ".format(n_gt)
          + " | ".join(f"{100 * f / n_gt:.1f}% of {int(p)}" for f, p in totals) + " |")  # fmt: skip

    if args.pool_all:
        from llha_cli.batch import folder_images

        pooled = [(scene, p) for scene, *_ in scenes for p in folder_images(SCENES / scene / "images")]
    else:
        pooled = [(scene, p) for scene, paths, _ in scenes for p in paths]
    gt_all = {(scene, a, b) for scene, _, gt in scenes for a, b in gt}
    print(f"\npooled: {len(pooled)} images of {len(scenes)} scenes in one folder, retrieval {args.retrieval}")
    for n in sorted({50, 200, len(pooled)} | ({1000} if args.pool_all else set())):
        if n > len(pooled):
            continue
        sub = [pooled[i] for i in np.linspace(0, len(pooled) - 1, n).round().astype(int)]
        t0 = time.perf_counter()
        v = global_descriptors([p for _, p in sub])
        t1 = time.perf_counter()
        pairs = retrieval_neighbours(v, args.retrieval)
        t2 = time.perf_counter()
        in_sub = {(s, a, b) for s, a, b in gt_all if any(s == q[0] and a == q[1].name for q in sub)
                  and any(s == q[0] and b == q[1].name for q in sub)}  # fmt: skip
        recall, within = pooled_scores(pairs, sub, in_sub)
        both = set(pairs) | window_pairs(n, args.window)  # the folder sorted by name: scene by scene here
        recall_both, _ = pooled_scores(both, sub, in_sub)
        print(f"  {n:4d} images: {len(pairs)} pairs (all pairs: {n * (n - 1) // 2}), {within:.0f}% within a scene,"
              f" recall of the co-visible pairs {100 * recall:.1f}%; with a window of {args.window}: {len(both)}"
              f" pairs, recall {100 * recall_both:.1f}%; descriptors {t1 - t0:.1f} s, neighbours {t2 - t1:.2f} s",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
