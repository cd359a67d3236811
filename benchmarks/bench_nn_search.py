"""Exact against approximate nearest-neighbour search (``--nn-search``), on the same
features in one process: how often the approximate search finds the exact nearest
neighbour, its time, and what it does to the pose (``Matcher.match_features``, GT K).

    python benchmarks/bench_nn_search.py [--per-set 20] [--keypoints 8000] [--probes 2 4 6 8]

Pairs: evenly spaced from each development set of ``../shared/data/realpairs``. Recall:
of all nearest neighbours, and of the distinctive ones (mutual, ratio < 0.8: the matches
a ratio test keeps). Time: the search alone (the approximate one's per-image index apart,
built once per image in a batch). AUC@10 of the pose error, RANSAC seed 0. ``--probes``: a
second table, the approximate search's recall and time at other numbers of probed cells
(:data:`~llha_cli.nn_index.DEFAULT_PROBES` is what llha runs). ``--faiss``: a third table,
FAISS (``pip install faiss-cpu``, a benchmark-only extra) on the same descriptors, one
thread like each of llha's workers: its exact search, its inverted file with as many
cells and probes as llha's, and HNSW; the index build apart, as above. ``--reduced-dims K
...``: a fourth table, llha's cell search on descriptors reduced once per image to K
dimensions (image 2's own principal axes; the cells built on the reduced descriptors, apart;
image 1 projected onto them inside the timed search), the lever issue 19 names for the
search's cost.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_frontier import FAIL, ROOT, SETS  # the same development sets and failure error

from llha_cli import Matcher
from llha_cli.data.realpairs import read_pairs_jsonl
from llha_cli.errors import LlhaError
from llha_cli.evaluation.metrics import pose_summary
from llha_cli.extraction import extract_pair
from llha_cli.features import RATIO_TEST_THRESHOLD, match_nearest_neighbour
from llha_cli.geometry import rotation_error_deg, translation_error_deg
from llha_cli.nn_index import DEFAULT_PROBES, build_cell_index, match_nearest_neighbour_cells


def pose_error(matcher: Matcher, f1, f2, pair) -> tuple[float, float]:
    try:
        r = matcher.match_features(f1, f2, pair.K1, pair.K2)
    except LlhaError:
        return FAIL
    return rotation_error_deg(r.R, pair.R), translation_error_deg(r.t, pair.t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-set", type=int, default=20)
    ap.add_argument("--keypoints", type=int, default=8000)
    ap.add_argument("--probes", type=int, nargs="*", default=[], help="also sweep these numbers of probed cells")
    ap.add_argument("--faiss", action="store_true", help="also time FAISS's searches (needs faiss-cpu)")
    ap.add_argument("--reduced-dims", type=int, nargs="*", default=[],
                    help="also the cell search on descriptors reduced to these dimensions per image")  # fmt: skip
    args = ap.parse_args()
    sweep: dict[int, list[tuple[float, float, float]]] = {p: [] for p in args.probes}
    faiss_rows: dict[str, list[tuple[float, float, float]]] = {}
    reduced: dict[int, list[tuple[float, float, float]]] = {k: [] for k in args.reduced_dims}
    if args.faiss:
        import faiss

        faiss.omp_set_num_threads(1)
    sets = {s: read_pairs_jsonl(ROOT / s / "pairs.jsonl") for s in SETS if (ROOT / s / "pairs.jsonl").is_file()}
    if not sets:
        raise SystemExit(f"no development sets under {ROOT}")
    matchers = {mode: Matcher(max_keypoints=args.keypoints, nn_search=mode) for mode in ("exact", "approximate")}
    rows = []
    for name, pairs in sets.items():
        idx = np.linspace(0, len(pairs) - 1, min(args.per_set, len(pairs))).round().astype(int)
        errs = {m: [] for m in matchers}
        recall, recall_distinct, t_exact, t_approx = [], [], [], []
        for i in idx:
            pair = pairs[i]
            f1, f2 = extract_pair(pair.image1, pair.image2, max_keypoints=args.keypoints, keep_image=False)
            t0 = time.perf_counter()
            exact = match_nearest_neighbour(f1.descriptors, f2.descriptors, 1)
            t_exact.append(time.perf_counter() - t0)
            index = build_cell_index(f2.descriptors)
            t0 = time.perf_counter()
            approx = match_nearest_neighbour_cells(f1.descriptors, index)
            t_approx.append(time.perf_counter() - t0)
            same = approx.idx2 == exact.idx2
            distinct = exact.mutual & (exact.ratio < RATIO_TEST_THRESHOLD)
            recall.append(same.mean())
            recall_distinct.append(same[distinct].mean() if distinct.any() else 1.0)
            for p in sweep:
                t0 = time.perf_counter()
                m = match_nearest_neighbour_cells(f1.descriptors, index, probes=p)
                sweep[p].append(recall_and_time(m.idx2, exact.idx2, distinct, time.perf_counter() - t0))
            for k in reduced:
                basis = principal_axes(f2.descriptors, k)
                reduced_index = build_cell_index(f2.descriptors @ basis)
                t0 = time.perf_counter()
                m = match_nearest_neighbour_cells(f1.descriptors @ basis, reduced_index)
                reduced[k].append(recall_and_time(m.idx2, exact.idx2, distinct, time.perf_counter() - t0))
            if args.faiss:
                for label, found, dt in faiss_searches(f1.descriptors, f2.descriptors, len(index.centroids)):
                    faiss_rows.setdefault(label, []).append(recall_and_time(found, exact.idx2, distinct, dt))
            for mode, m in matchers.items():
                errs[mode].append(pose_error(m, f1, f2, pair))
        auc = {m: pose_summary(*np.array(e).T)["AUC@10"] for m, e in errs.items()}
        row = (name, len(idx), auc["exact"], auc["approximate"], 100 * np.mean(recall),
               100 * np.mean(recall_distinct), 1000 * np.median(t_exact), 1000 * np.median(t_approx))  # fmt: skip
        rows.append(row)
        print(" ".join(str(round(v, 2)) if isinstance(v, float) else str(v) for v in row), flush=True)
    print(f"\n{args.keypoints} keypoints per image; AUC@10 (%) of llha's default pose\n")
    print("| set | pairs | AUC@10 exact | AUC@10 approximate | NN recall % | distinctive NN recall % "
          "| exact ms | approximate ms |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.2f} | {r[6]:.0f} | {r[7]:.0f} |")
    m = np.array([r[2:] for r in rows], float).mean(0)
    print(f"| mean | | {m[0]:.1f} | {m[1]:.1f} | {m[2]:.1f} | {m[3]:.2f} | {m[4]:.0f} | {m[5]:.0f} |")
    if sweep:
        print(f"\nprobed cells (llha: {DEFAULT_PROBES}), all pairs above\n")
        print_recall_table("probes", sweep)
    if reduced:
        print(f"\nthe cell search ({DEFAULT_PROBES} probes) on descriptors reduced per image, all pairs above\n")
        print_recall_table("dimensions", reduced)
    if faiss_rows:
        print("\nFAISS on the same descriptors, one thread, all pairs above (llha's searches: the first table)\n")
        print_recall_table("FAISS search", faiss_rows)


def recall_and_time(found: np.ndarray, exact: np.ndarray, distinct: np.ndarray, seconds: float):
    """(share of the exact nearest neighbours found, the same among the distinctive ones, seconds)."""
    ok = found == exact
    return ok.mean(), ok[distinct].mean() if distinct.any() else 1.0, seconds


def print_recall_table(first_column: str, rows: dict) -> None:
    """One markdown row per key of ``rows``: the means of its :func:`recall_and_time` tuples."""
    print(f"| {first_column} | NN recall % | distinctive NN recall % | ms (median) |")
    print("|---|---|---|---|")
    for key, v in rows.items():
        a = np.array(v)
        print(f"| {key} | {100 * a[:, 0].mean():.1f} | {100 * a[:, 1].mean():.2f} | {1000 * np.median(a[:, 2]):.0f} |")


def principal_axes(descriptors: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` principal axes of an image's descriptors (N x D): D x k float32."""
    x = descriptors.astype(np.float64)
    x -= x.mean(0)
    _, vectors = np.linalg.eigh(x.T @ x)
    return np.ascontiguousarray(vectors[:, ::-1][:, :k], np.float32)


def faiss_searches(desc1: np.ndarray, desc2: np.ndarray, cells: int):
    """(label, nearest neighbour in image 2 of every image-1 descriptor, search seconds) for
    FAISS's exact search, its inverted file (``cells`` cells, llha's probes) and HNSW."""
    import faiss

    d1, d2 = np.ascontiguousarray(desc1, np.float32), np.ascontiguousarray(desc2, np.float32)
    flat = faiss.IndexFlatL2(d2.shape[1])
    ivf = faiss.IndexIVFFlat(faiss.IndexFlatL2(d2.shape[1]), d2.shape[1], cells)
    ivf.train(d2)
    ivf.nprobe = DEFAULT_PROBES
    hnsw = faiss.IndexHNSWFlat(d2.shape[1], 32)
    hnsw.hnsw.efSearch = 64
    for label, index in (("exact (IndexFlatL2)", flat), (f"inverted file, llha's cells, {DEFAULT_PROBES} probes", ivf),
                         ("HNSW, M 32, efSearch 64", hnsw)):  # fmt: skip
        index.add(d2)
        t0 = time.perf_counter()
        _, nn = index.search(d1, 2)  # two neighbours, as the ratio test needs
        yield label, nn[:, 0], time.perf_counter() - t0


if __name__ == "__main__":
    main()
