"""The command line as a whole: version, help, and that answering without work never
imports torch."""

import json
import sys
import textwrap

import pytest

from llha_cli import __version__

# Runs the real CLI in-process inside a fresh interpreter, then reports the exit code and
# whether torch (or OpenCV) got imported on the way.
_PROBE = textwrap.dedent("""
    import json, sys
    sys.argv = ["llha", *json.loads(sys.argv[1])]
    from llha_cli.cli import main
    code = 0
    try:
        main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    print(json.dumps({"code": code, "torch": "torch" in sys.modules}), file=sys.__stderr__)
""")


@pytest.fixture(scope="module")
def probe():
    import subprocess

    from conftest import REPO, _cli_env

    def run(*args):
        out = subprocess.run(
            [sys.executable, "-c", _PROBE, json.dumps([str(a) for a in args])],
            capture_output=True,
            text=True,
            timeout=120,
            env=_cli_env(),
            cwd=REPO,
        )
        report = json.loads(out.stderr.strip().splitlines()[-1])
        return report, out

    return run


def test_version(run_cli):
    out = run_cli("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"llha {__version__}"


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["--version"],
        ["match", "--help"],
        ["batch", "--help"],
        ["register", "--help"],
        ["eval", "--help"],
        ["train", "--help"],
        ["data", "build", "--help"],
    ],
)
def test_help_and_version_do_not_import_torch(probe, args):
    report, out = probe(*args)
    assert report == {"code": 0, "torch": False}, out.stderr


def test_bad_inputs_fail_without_importing_torch(probe, bad_inputs, example_dir, tmp_path):
    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    cases = [
        ["match", tmp_path / "missing.jpg", b, "--K", K],
        ["match", bad_inputs["notimage"], b],
        ["match", bad_inputs["truncated"], b],
        ["match", a, b, "--K", bad_inputs["K_garbage"]],
        ["match", a, b, "--weights", tmp_path / "none.safetensors"],
        ["match", a, b, "--robust", "nope"],
        ["match", a, b, "--device", "gpu7"],
        ["match", a, b, "--max-keypoints", "3"],
        ["match", a, b, "--ransac-iterations", "0"],
        ["match", a, b, "--sift-contrast", "0"],
        ["match", a, b, "--candidates", "some"],
        ["batch", tmp_path / "nofolder", "--out-dir", tmp_path / "o"],
        ["batch", tmp_path, "--out-dir", tmp_path / "o", "--address", "auto"],
        [
            "batch",
            tmp_path,
            "--out-dir",
            tmp_path / "o",
            "--colmap-db",
            tmp_path / "d.db",
            "--self-calibration-pairs",
            "2",
        ],
        ["register", a, b, "--model", "similarity"],
        ["register", tmp_path / "missing.jpg", b],
        ["match", a, b, "--backend", "jax"],
        ["eval", tmp_path / "missing.jsonl"],
        ["eval", a, "--max-pairs", "-1"],
        ["info", "--weights", tmp_path / "none.safetensors"],
        ["info", "--profile", "huge"],
        ["info", "--profile", "cpu", "--weights", a],  # two things to describe
        ["match", a, b, "--max-keypoints", str(2**31)],
        ["match", a, b, "--K", "0.1,0.1,376,280"],  # normalised units
        ["data", "build", a],  # a file, not a folder
        ["data", "build", tmp_path / "d", "--source", "nope"],
        ["data", "build", tmp_path / "d", "--source", "sfm", "--scenes", tmp_path, "--descriptors", "orb"],
        ["train", "--data", tmp_path, "--out", tmp_path / "run", "--val-descriptors", "orb"],
        ["train", "--data", tmp_path / "nothing", "--out", tmp_path / "run"],
    ]
    for args in cases:
        report, out = probe(*args)
        assert report == {"code": 2, "torch": False}, (args, out.stderr)
        assert "Traceback" not in out.stderr


def test_unavailable_device_is_a_one_line_error(run_cli, example_dir, test_weights):
    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    out = run_cli("match", a, b, "--K", K, "--weights", test_weights, "--device", "cuda:99")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "cuda:99" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_match_and_info_on_the_cpu_never_import_torch(probe, example_dir, tmp_path):
    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    report, out = probe("match", a, b, "--K", K, "-q", "--out", tmp_path / "r.json")
    assert report == {"code": 0, "torch": False}, out.stderr
    assert json.loads((tmp_path / "r.json").read_text())["settings"]["backend"] == "numpy"
    report, out = probe("info")
    assert report == {"code": 0, "torch": False}, out.stderr
    report, out = probe("match", a, b, "--K", K, "--backend", "numpy", "--device", "cuda")
    assert report == {"code": 2, "torch": False} and "CPU only" in out.stderr, out.stderr


def test_match_start_up_skips_modules_it_does_not_need(example_dir, tmp_path):
    """numpy.ma (np.median's first call) and rich.table (a summary table) cost about 50 ms of
    a small pair's whole ``llha match``, the run printing its summary included."""
    import subprocess

    from conftest import REPO, _cli_env

    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    probe = _PROBE.replace('"torch" in sys.modules', '[m for m in ("numpy.ma", "rich.table") if m in sys.modules]')
    out = subprocess.run(
        [sys.executable, "-c", probe, json.dumps(["match", str(a), str(b), "--K", str(K)])],
        capture_output=True, text=True, timeout=120, env=_cli_env(), cwd=REPO,
    )  # fmt: skip
    report = json.loads(out.stderr.strip().splitlines()[-1])
    assert report == {"code": 0, "torch": []}, out.stderr
    assert "kept by the network" in out.stderr and "median triangulation angle" in out.stderr


def test_a_quiet_match_imports_neither_rich_nor_the_other_commands(example_dir, tmp_path):
    """rich (the summary, warnings, errors) costs about 30 ms of start-up and ``-q`` prints
    nothing; the other commands' modules another 20 ms."""
    import subprocess

    from conftest import REPO, _cli_env

    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    others = '("llha_cli.cli.batch", "llha_cli.cli.data")'
    unneeded = f'[m for m in sys.modules if m.split(".")[0] == "rich" or m in {others}]'
    probe = _PROBE.replace('"torch" in sys.modules', unneeded)
    args = ["match", str(a), str(b), "--K", str(K), "-q", "--out", str(tmp_path / "r.json")]
    out = subprocess.run([sys.executable, "-c", probe, json.dumps(args)],
                         capture_output=True, text=True, timeout=120, env=_cli_env(), cwd=REPO)  # fmt: skip
    assert json.loads(out.stderr.strip().splitlines()[-1]) == {"code": 0, "torch": []}, out.stderr
    assert json.loads((tmp_path / "r.json").read_text())["counts"]["inliers"] > 0


def test_summary_lines_wrap_under_their_value_and_keep_names_literal(monkeypatch):
    import io

    from rich.console import Console

    from llha_cli.cli import common

    out = io.StringIO()
    console = Console(file=out, width=40, no_color=True)
    monkeypatch.setattr(common, "err", lambda: console)
    common.print_fields([("images", "[bold]a-very-long-name.png -> another-long-name.png (751x563)"), ("pose", "x")])
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("images  [bold]a-very-long-name.png")  # markup in a name is text
    assert all(line.startswith(" " * 8) for line in lines[1:-1]) and len(lines) >= 3  # hanging indent
    assert lines[-1] == "pose    x"
    assert "another-long-name.png" in out.getvalue()  # not broken at its hyphens


def test_version_answers_without_typer():
    """``llha --version`` prints from ``main`` before the app is built (typer: about 50 ms)."""
    import subprocess

    from conftest import REPO, _cli_env

    from llha_cli import __version__

    probe = _PROBE.replace('"torch": "torch" in sys.modules', '"typer": "typer" in sys.modules')
    out = subprocess.run([sys.executable, "-c", probe, json.dumps(["--version"])],
                         capture_output=True, text=True, timeout=60, env=_cli_env(), cwd=REPO)  # fmt: skip
    assert json.loads(out.stderr.strip().splitlines()[-1]) == {"code": 0, "typer": False}
    assert out.stdout.strip() == f"llha {__version__}"


def test_usage_errors_are_one_line_too(run_cli, tmp_path):
    """An unknown option, a value of the wrong type, a missing argument: one line naming it, exit 2."""
    for args, needle in [
        (["batch", tmp_path, "--threads", "2"], "No such option: --threads"),
        (["match", "a.jpg", "b.jpg", "--max-keypoints", "abc"], "'abc' is not a valid int"),
        (["match"], "Missing argument"),
        (["nosuch"], "No such command 'nosuch'"),
    ]:
        out = run_cli(*args)
        assert out.returncode == 2 and out.stdout == "", (args, out.stderr)
        assert out.stderr.splitlines() == [out.stderr.strip()] and out.stderr.startswith("error: "), out.stderr
        assert needle in out.stderr and "--help" in out.stderr
    bare = run_cli()  # no arguments: the help, as before
    assert bare.returncode == 2 and "match" in bare.stdout and bare.stderr == ""
