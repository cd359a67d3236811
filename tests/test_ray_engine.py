"""``llha batch --engine ray``: the same outputs as the local engine, on a local Ray
cluster of 2 CPUs, and a worker killed mid-run costs nothing."""

import os
import signal
import subprocess

import cv2
import pytest
from conftest import render_corner_pair
from helpers import batch_documents, batch_summary

ray = pytest.importorskip("ray")

from llha_cli.batch import PairSpec, folder_pairs, run_batch  # noqa: E402
from llha_cli.camera import load_intrinsics  # noqa: E402
from llha_cli.engines.ray_cluster import connect  # noqa: E402
from llha_cli.pipeline import Matcher  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    connect(None, num_cpus=2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Seven views of the rendered corner (the camera moving along x) and one corrupt file."""
    folder = tmp_path_factory.mktemp("frames")
    K = None
    for i in range(7):
        img1, img2, K, _, _ = render_corner_pair(angle_deg=2.0 * i, centre2=(0.15 * i, 0.05, 0.1))
        cv2.imwrite(str(folder / f"{i:02d}.png"), img2)
    (folder / "07.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return folder, load_intrinsics(K)


def test_ray_engine_writes_what_the_local_engine_writes(local_ray, frames, tmp_path):
    folder, K = frames
    pairs = folder_pairs(folder)
    matcher = Matcher(max_keypoints=500)
    (tmp_path / "local").mkdir()
    (tmp_path / "ray").mkdir()
    local = run_batch(matcher, pairs, tmp_path / "local", K)
    remote = run_batch(matcher, pairs, tmp_path / "ray", K, engine="ray")
    assert (local.ok, local.failed) == (remote.ok, remote.failed) == (6, 1)
    assert remote.engine == "ray" and "07.png" in remote.failures[0]
    assert batch_documents(tmp_path / "local") == batch_documents(tmp_path / "ray")  # matches, scores, E, R, t...
    assert batch_summary(tmp_path / "local") == batch_summary(tmp_path / "ray")


def test_ray_resume_recomputes_only_the_missing_pair(local_ray, frames, tmp_path):
    folder, K = frames
    pairs = folder_pairs(folder)[:4]
    out = tmp_path / "out"
    out.mkdir()
    matcher = Matcher(max_keypoints=500)
    run_batch(matcher, pairs, out, K, engine="ray")
    first = sorted(out.glob("*__*.json"))[1]
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*__*.json")}
    first.unlink()
    report = run_batch(matcher, pairs, out, K, resume=True, engine="ray")
    assert (report.ok, report.resumed) == (4, 3)
    after = {p.name: p.stat().st_mtime_ns for p in out.glob("*__*.json")}
    assert {k for k in after if after[k] != before.get(k)} == {first.name}
    assert len(batch_summary(out)) == 4


def _descends_from(pid: int, ancestor: int) -> bool:
    """Whether process ``pid`` has ``ancestor`` among its parents (read from /proc)."""
    while pid > 1:
        try:
            with open(f"/proc/{pid}/stat") as f:
                pid = int(f.read().rsplit(")", 1)[1].split()[1])  # the field after the state: the parent
        except (OSError, ValueError, IndexError):
            return False
        if pid == ancestor:
            return True
    return False


def test_killed_worker_loses_nothing(local_ray, frames, tmp_path):
    folder, K = frames
    names = sorted(p.name for p in folder.glob("0[0-6].png"))
    pairs = [PairSpec(a, b, folder / a, folder / b) for a in names for b in names if a < b][:12]
    out = tmp_path / "out"
    out.mkdir()
    killed = []

    def kill_a_worker(report):
        if report.ok + report.failed == 1 and not killed:
            # only an actor of the cluster this test started (a descendant of this process),
            # never another run's worker
            pids = [
                p
                for p in subprocess.run(["pgrep", "-f", "_PairWorker"], capture_output=True, text=True).stdout.split()
                if _descends_from(int(p), os.getpid())
            ]
            assert pids, "no matcher actor process of this test's cluster found"
            os.kill(int(pids[0]), signal.SIGKILL)
            killed.append(pids[0])

    report = run_batch(Matcher(max_keypoints=500), pairs, out, K, engine="ray", on_pair=kill_a_worker)
    assert killed
    lines = batch_summary(out)
    assert report.ok == len(pairs) == len(lines), report.failures
    assert len({(s["image1"], s["image2"]) for s in lines}) == len(pairs)  # no duplicate line
    assert len(list(out.glob("*__*.json"))) == len(pairs)


def test_cli_ray_engine_and_its_errors(run_cli, frames, tmp_path):
    folder, _ = frames
    out = tmp_path / "out"
    proc = run_cli(
        "batch",
        folder,
        "--out-dir",
        out,
        "--K",
        "400,400,239.5,179.5",
        "--max-keypoints",
        300,
        "--engine",
        "ray",
        timeout=300,
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr  # 1: the corrupt image
    assert "engine ray" in proc.stderr and len(batch_summary(out)) == 7
    bad = run_cli(
        "batch", folder, "--out-dir", tmp_path / "o2", "--engine", "ray", "--address", "127.0.0.1:9", timeout=300
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr, bad.stderr
    assert "127.0.0.1:9" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    wrong = run_cli("batch", folder, "--out-dir", tmp_path / "o3", "--address", "auto")
    assert wrong.returncode == 2 and "--engine ray" in wrong.stderr
