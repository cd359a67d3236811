"""How well does ``llha batch --colmap-db`` measure a folder's focal length? The pairs' shared-focal
fits and the rotation cycles (``llha_cli.self_calibration``), each on its own, against the ground truth.

    python benchmarks/bench_self_calibration.py [--scenes instantngp_fox ...] [--max-images 30] [--seeds 0 1 2]

Per scene of ``../shared/data/scenes`` with ``meta/gt_cameras.json``, on the images the mapping
benchmark uses (evenly spaced, ``--max-images``) and the pairs ``llha batch --colmap-db`` would
match (``llha_cli.batch.mapping_pairs``), at the batch's mapping settings: the GT focal length
over the long side (the median of the images'), the pairs' estimate (``estimate_focal_factor``:
its factor or why it refused), the rotation cycles' (``estimate_focal_by_cycles``: factor,
triplets, contrast, each image group's own minimum) and what the batch takes (``folder_calibration``: the pairs' unless
refused, then the cycles', else the 1.2 prior), with the error of each against GT and the wall
seconds of each step. ``--seeds``: the RANSAC seed of every fit (``llha batch --seed``).

``--pair-counts 8 12 16``: instead, the pairs' estimate alone with each number of pairs spread over
the pair list (``calibration_pairs(pairs, n)``; the batch fits
``llha_cli.defaults.SELF_CALIBRATION_PAIRS``), each image extracted once for all of them.
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "scenes"


def gt_factor(scene_dir: Path, names: list[str]) -> float:
    """The median GT focal length (mean of fx, fy) of ``names`` over the long side."""
    gt = json.loads((scene_dir / "meta" / "gt_cameras.json").read_text())["images"]
    f = [0.5 * (gt[n]["K"][0][0] + gt[n]["K"][1][1]) / max(gt[n]["width"], gt[n]["height"]) for n in names]
    return float(np.median(f))


def relative_error(factor: float, gt: float) -> float:
    """``factor`` against ``gt``, in percent."""
    return 100 * (factor - gt) / gt


def calibration_config(seed: int):
    """What the self-calibration step reads of the batch's mapping settings (its SIFT budget too: the fits
    take the strongest keypoints of the batch's own SIFT, which orders ties otherwise than a SIFT at the
    fits' budget; before 0.35 this script ran that SIFT, so its estimates differ a little from the batch's)."""
    from llha_cli.defaults import (
        MAPPING_MAX_KEYPOINTS,
        MAPPING_MIN_VERIFIED_INLIERS,
        MAPPING_RANSAC_THRESHOLD_PX,
        MAPPING_REFINE_SCALE_PX,
        MAPPING_UNCALIBRATED,
    )
    from llha_cli.matcher_config import MatcherConfig

    return MatcherConfig(
        uncalibrated=MAPPING_UNCALIBRATED, seed=seed, ransac_threshold_px=MAPPING_RANSAC_THRESHOLD_PX,
        refine_scale_px=MAPPING_REFINE_SCALE_PX, min_verified_inliers=MAPPING_MIN_VERIFIED_INLIERS,
        max_keypoints=MAPPING_MAX_KEYPOINTS,
    )  # fmt: skip


def linked_images(scene_dir: Path, names: list[str], tmp: str) -> Path:
    images = Path(tmp) / "images"
    images.mkdir()
    for n in names:
        (images / n).symlink_to((scene_dir / "images" / n).resolve())
    return images


def measure_pair_counts(scene_dir: Path, names: list[str], seeds: list[int], counts: list[int]) -> dict:
    """``--pair-counts``: per (seed, count), the pairs' :class:`FocalEstimate` on ``count`` pairs."""
    from llha_cli.batch import mapping_pairs
    from llha_cli.self_calibration import calibration_pairs, estimate_focal_factor
    from llha_cli.shared_features import SharedFeatures

    with tempfile.TemporaryDirectory() as tmp:
        pairs = mapping_pairs(linked_images(scene_dir, names, tmp))
        features = SharedFeatures(pairs, calibration_config(0).extraction)
        out = {}
        for seed in seeds:
            for n in counts:
                chosen = calibration_pairs(pairs, n)
                out[seed, n] = estimate_focal_factor(calibration_config(seed), chosen, len(chosen), features=features)
    return out


def measure(scene_dir: Path, names: list[str], seed: int) -> dict:
    from llha_cli.batch import mapping_pairs
    from llha_cli.self_calibration import (
        calibration_pairs,
        estimate_focal_by_cycles,
        estimate_focal_factor,
        folder_calibration,
    )

    with tempfile.TemporaryDirectory() as tmp:
        pairs = mapping_pairs(linked_images(scene_dir, names, tmp))
        config = calibration_config(seed)
        t0 = time.perf_counter()
        two_view = estimate_focal_factor(config, calibration_pairs(pairs))
        t1 = time.perf_counter()
        cycles = estimate_focal_by_cycles(config, pairs)
        t2 = time.perf_counter()
        cal, _ = folder_calibration(config, pairs, tmp)  # one camera: a scene's images share a size
        chosen = None if cal is None else cal.cameras[0].estimate
    return {"two_view": two_view, "cycles": cycles, "chosen": chosen, "two_view_s": t1 - t0, "cycles_s": t2 - t1}


def main() -> None:
    from llha_cli.data.sfm import list_scenes, scene_images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", help="scene folder names (default: every scene with GT cameras)")
    ap.add_argument("--max-images", type=int, default=30, help="images per scene, evenly spaced (the mapping table's)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--pair-counts", type=int, nargs="+", help="the pairs' estimate alone with each number of pairs")
    args = ap.parse_args()
    scenes = [p for p in list_scenes(ROOT) if (p / "meta" / "gt_cameras.json").is_file()]
    if args.scenes:
        scenes = [p for p in scenes if p.name in args.scenes]
    if args.pair_counts:
        print_pair_counts(scenes, args)
        return
    from llha_cli.defaults import SELF_CALIBRATION_PAIRS

    print(
        f"focal length over the long side; error against GT in %; pairs: the {SELF_CALIBRATION_PAIRS} pairs' "
        "shared-focal fits; cycles: the rotation cycles; taken: what llha batch --colmap-db uses (1.2 when both "
        "refuse)"
    )
    errors = {"pairs": [], "cycles": [], "taken": [], "prior": []}
    for scene_dir in scenes:
        names = scene_images(scene_dir, args.max_images)
        gt = gt_factor(scene_dir, names)
        for seed in args.seeds:
            r = measure(scene_dir, names, seed)
            tv, cy, ch = r["two_view"], r["cycles"], r["chosen"]
            taken = ch.factor if ch is not None and ch.factor is not None else 1.2

            rel = functools.partial(relative_error, gt=gt)
            if tv.factor is not None:
                pairs_txt = f"{tv.factor:.3f} ({rel(tv.factor):+.0f}%)"
            else:
                pairs_txt = f"refused ({tv.pairs_refusal})"
            if cy is None:
                cy_txt = "no group of 4 images with all pairs"
            elif cy.factor is not None:
                cy_txt = f"{cy.factor:.3f} ({rel(cy.factor):+.0f}%), {cy.triplets} triplets, contrast {cy.contrast:.2f}"
            else:
                cy_txt = f"refused ({cy.refusal})"
            if cy is not None and cy.group_factors:
                cy_txt += f", groups' minima {'/'.join(f'{g:.2f}' for g in cy.group_factors)}"
            print(f"{scene_dir.name:32s} seed {seed}  GT {gt:.3f} | pairs {pairs_txt} [{r['two_view_s']:.0f} s] | "
                  f"cycles {cy_txt} [{r['cycles_s']:.0f} s] | taken {taken:.3f} ({rel(taken):+.0f}%)",
                  flush=True)  # fmt: skip
            if tv.factor is not None:
                errors["pairs"].append(abs(rel(tv.factor)))
            if cy is not None and cy.factor is not None:
                errors["cycles"].append(abs(rel(cy.factor)))
            errors["taken"].append(abs(rel(taken)))
            errors["prior"].append(abs(rel(1.2)))
    for k, v in errors.items():
        if v:
            print(f"{k:7s}: {len(v)} estimates, median |error| {np.median(v):.1f}%, max {np.max(v):.1f}%")


def print_pair_counts(scenes: list[Path], args) -> None:
    """``--pair-counts``: one line per scene and seed, then per count the median and largest error of
    the estimates taken and how many were refused (the batch then tries the rotation cycles)."""
    from llha_cli.data.sfm import scene_images

    print("the pairs' shared-focal estimate alone (focal length over the long side, error against GT, pairs that "
          "determined it of those fitted), by the number of pairs fitted")  # fmt: skip
    errors = {n: [] for n in args.pair_counts}
    refused = dict.fromkeys(args.pair_counts, 0)
    for scene_dir in scenes:
        names = scene_images(scene_dir, args.max_images)
        gt = gt_factor(scene_dir, names)
        ests = measure_pair_counts(scene_dir, names, args.seeds, args.pair_counts)
        for seed in args.seeds:
            cells = []
            for n in args.pair_counts:
                e = ests[seed, n]
                if e.factor is None:
                    refused[n] += 1
                    cells.append(f"{n}: refused ({len(e.estimates)} of {e.tried}, spread {100 * e.spread:.0f}%)")
                else:
                    errors[n].append(abs(relative_error(e.factor, gt)))
                    cells.append(
                        f"{n}: {e.factor:.3f} ({relative_error(e.factor, gt):+.1f}%, {len(e.estimates)} of {e.tried})"
                    )
            print(f"{scene_dir.name:32s} seed {seed}  GT {gt:.3f} | " + " | ".join(cells), flush=True)
    for n in args.pair_counts:
        v = errors[n]
        print(f"{n:2d} pairs: {len(v)} estimates, median |error| {np.median(v):.1f}%, max {np.max(v):.1f}%; "
              f"{refused[n]} refused")  # fmt: skip


if __name__ == "__main__":
    main()
