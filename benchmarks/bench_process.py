"""Whole-process speed: the `llha match` command against a plain OpenCV script, as a user
feels it (interpreter start, imports, model load, work, JSON written).

    python benchmarks/bench_process.py [--runs 7] [--size 1536] [--extra-args "--robust magsac"]
        [--baseline-tree DIR]

Both commands run on the same pair (the Leuven example resized to --size on its long side,
written to a temp folder), alternating, --runs times each after one warm-up each (so both
find files and libraries in the page cache). Prints each median and the ratio of medians;
also times `llha --help` and `llha --version`. `benchmarks/opencv_match.py` is the
script: SIFT 2000 (the same detector settings as llha) + ratio test + USAC_MAGSAC +
recoverPose. ``--baseline-tree DIR`` (a checkout of another llha commit, e.g. a `git worktree`)
adds that checkout's `llha match` to the same alternation, so a change is measured against its
parent on the same host minutes; each side runs in its own tree (``python -m`` puts the working folder
first on the path), and relative paths in ``--extra-args`` resolve in each side's tree. llha's modules
are byte-compiled first, as an installed package's are. Peak
memory: the largest resident set of each command over its runs (never below this script's
own, which the child has before it execs).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "leuven"


PEAK_RSS: dict[str, list[int]] = {}  # command name -> peak resident memory of each run, KiB


def wall(cmd: list[str], name: str = "", env: dict | None = None, cwd: Path | None = None) -> float:
    """Wall seconds of one run of ``cmd`` (in ``cwd``); its peak resident memory goes to :data:`PEAK_RSS`."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
    _, status, usage = os.wait4(proc.pid, 0)
    elapsed = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    PEAK_RSS.setdefault(name, []).append(usage.ru_maxrss)
    return elapsed


def make_pair(folder: Path, size: int) -> tuple[Path, Path, Path]:
    paths = []
    s = None
    for name in ("leuvenA.jpg", "leuvenB.jpg"):
        img = cv2.imread(str(EXAMPLE / name))
        s = size / max(img.shape[:2])
        out = folder / name
        cv2.imwrite(
            str(out), cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC), [cv2.IMWRITE_JPEG_QUALITY, 95]
        )
        paths.append(out)
    K = [[float(v) for v in line.split()] for line in (EXAMPLE / "K.txt").read_text().split("\n") if line.strip()]
    K = [[K[0][0] * s, 0, K[0][2] * s], [0, K[1][1] * s, K[1][2] * s], [0, 0, 1]]
    kf = folder / "K.txt"
    kf.write_text("\n".join(" ".join(f"{v:.6f}" for v in row) for row in K) + "\n")
    return paths[0], paths[1], kf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--size", type=int, default=1536, help="long side of the test pair, pixels")
    ap.add_argument("--extra-args", default="", help="more llha match options, e.g. '--robust magsac'")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--baseline-tree", type=Path, default=None, help="another llha checkout, timed alongside")
    args = ap.parse_args()
    # Byte-compile both sides first, as `pip install` does: with PYTHONDONTWRITEBYTECODE set (as on
    # this machine), an editable checkout otherwise recompiles llha's 43 modules in every run (40 ms)
    import compileall

    compileall.compile_dir(ROOT / "llha_cli", quiet=1)
    compileall.compile_dir(ROOT / "weights", quiet=1)
    envs: dict[str, dict] = {}
    if args.baseline_tree is not None:
        compileall.compile_dir(args.baseline_tree / "llha_cli", quiet=1)
        compileall.compile_dir(args.baseline_tree / "weights", quiet=1)
        # each tree first on its own side's path (an editable install may point elsewhere)
        envs["llha match (baseline tree)"] = {**os.environ, "PYTHONPATH": str(args.baseline_tree.resolve())}
    here = {**os.environ, "PYTHONPATH": str(ROOT)}
    # `python -m` puts its working folder before PYTHONPATH: each side runs in its own tree (until
    # 0.28 the baseline ran in this one when the bench was started from it, and timed this tree twice)
    cwds = {"llha match (baseline tree)": args.baseline_tree.resolve()} if envs else {}
    for name, env in envs.items():
        probe = [sys.executable, "-c", "import llha_cli; print(llha_cli.__file__)"]
        where = subprocess.run(probe, env=env, cwd=cwds[name], capture_output=True, text=True, check=True).stdout
        if not Path(where.strip()).resolve().is_relative_to(cwds[name]):
            raise SystemExit(f"{name}: imports {where.strip()}, not the tree's own llha_cli")

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        a, b, kf = make_pair(tmp, args.size)
        llha = [sys.executable, "-m", "llha_cli"]
        cmds = {
            "llha match": llha
            + ["match", str(a), str(b), "--K", str(kf), "-q", "--out", str(tmp / "llha.json")]
            + shlex.split(args.extra_args),
            **({"llha match (baseline tree)": None} if envs else {}),
            "opencv script": [
                sys.executable,
                str(ROOT / "benchmarks" / "opencv_match.py"),
                str(a),
                str(b),
                str(kf),
                str(tmp / "cv.json"),
            ],
            "llha --help": llha + ["--help"],
            "llha --version": llha + ["--version"],
            "python -c pass": [sys.executable, "-c", "pass"],
        }
        if envs:
            # its own output file: the inliers printed below are this tree's
            cmds["llha match (baseline tree)"] = [
                str(tmp / "baseline.json") if arg == str(tmp / "llha.json") else arg for arg in cmds["llha match"]
            ]
        times: dict[str, list[float]] = {k: [] for k in cmds}
        for name, cmd in cmds.items():
            wall(cmd, env=envs.get(name, here), cwd=cwds.get(name, ROOT))  # warm-up
        for _ in range(args.runs):
            for name, cmd in cmds.items():
                times[name].append(wall(cmd, name, envs.get(name, here), cwds.get(name, ROOT)))
        doc = json.loads((tmp / "llha.json").read_text())
        cv_doc = json.loads((tmp / "cv.json").read_text())
    med = {k: statistics.median(v) for k, v in times.items()}
    h, w = cv2.imread(str(EXAMPLE / "leuvenA.jpg")).shape[:2]
    s = args.size / max(h, w)
    print(f"pair: Leuven resized to {round(w * s)} x {round(h * s)}; {args.runs} alternating runs, medians")
    for k, v in med.items():
        print(f"  {k:16s} {1000 * v:7.0f} ms   (min {1000 * min(times[k]):.0f}, max {1000 * max(times[k]):.0f})"
              f"   peak memory {max(PEAK_RSS[k]) / 1024:.0f} MiB")  # fmt: skip
    ratio = med["llha match"] / med["opencv script"]
    memory_ratio = max(PEAK_RSS["llha match"]) / max(PEAK_RSS["opencv script"])
    print(
        f"llha match / opencv script: {ratio:.2f}x  (llha: {doc['counts']['inliers']} inliers, "
        f"backend {doc['settings']['backend']}, pose {doc['pose']['method']}; opencv: {cv_doc['inliers']} inliers)"
    )
    print(f"peak memory llha match / opencv script: {memory_ratio:.2f}x")
    if envs:
        base = med["llha match (baseline tree)"] / med["opencv script"]
        print(f"baseline tree ({args.baseline_tree}) llha match / opencv script: {base:.2f}x")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "medians_s": med,
                    "ratio": ratio,
                    "memory_ratio": memory_ratio,
                    **({"baseline_tree_ratio": base, "baseline_tree": str(args.baseline_tree)} if envs else {}),
                    "peak_rss_kib": {k: max(v) for k, v in PEAK_RSS.items() if k},
                    "runs": args.runs,
                    "size": args.size,
                    "extra_args": args.extra_args,
                },
                indent=1,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
