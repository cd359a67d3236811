"""``llha match`` starts SIFT before typer parses its command line (llha_cli/cli/prefetch.py)."""

import json
import sys
from pathlib import Path

import pytest

from llha_cli.cli import build_app, main, prefetch
from llha_cli.extraction import ExtractionSkipped
from llha_cli.matcher_config import MatcherConfig


def match_command():
    import typer.main

    return typer.main.get_command(build_app(["match"])).commands["match"]


def test_option_tables_are_the_commands_options():
    """The scan knows every option of ``llha match`` and whether it takes a value: a new
    option that is not added to the tables would silently stop the prefetch (or, if taken
    for a flag, make it read the wrong images, which the key check would then refuse)."""
    flags, valued = set(), set()
    for param in match_command().params:
        if param.param_type_name == "option":
            (flags if param.is_flag else valued).update(param.opts + param.secondary_opts)
    assert flags == set(prefetch.MATCH_FLAGS)
    assert valued == set(prefetch.MATCH_VALUE_OPTIONS) | set(prefetch.MATCH_EXTRACTION_OPTIONS)


@pytest.mark.parametrize(
    "args, expected",
    [
        (["a.jpg", "b.jpg"], ("a.jpg", "b.jpg", {})),
        (["a.jpg", "--K", "k.txt", "b.jpg", "--json", "-q"], ("a.jpg", "b.jpg", {})),
        (["--max-keypoints", "8000", "a.jpg", "b.jpg"], ("a.jpg", "b.jpg", {"max_keypoints": 8000})),
        (["a.jpg", "b.jpg", "--sift-contrast=0.01", "--max-size", "640"],
         ("a.jpg", "b.jpg", {"contrast_threshold": 0.01, "max_size": 640})),
        (["./x/a.jpg", "b.jpg", "--robust", "none"], ("x/a.jpg", "b.jpg", {})),
        (["a.jpg", "--no-guided-refinement", "b.jpg"], ("a.jpg", "b.jpg", {})),
    ],
)  # fmt: skip
def test_scan_reads_images_and_sift_options(args, expected):
    image1, image2, extraction = prefetch.scan_match_args(args)
    assert (str(image1), str(image2), extraction) == expected


@pytest.mark.parametrize(
    "args",
    [
        ["a.jpg", "b.jpg", "--help"],
        ["a.jpg"],
        ["a.jpg", "b.jpg", "c.jpg"],
        ["a.jpg", "b.jpg", "--K"],  # a value missing
        ["a.jpg", "b.jpg", "--max-keypoints", "many"],
        ["a.jpg", "b.jpg", "--no-such-option", "1"],
        ["--", "a.jpg", "b.jpg"],
        ["-qj", "a.jpg", "b.jpg"],
        ["a.jpg", "b.jpg", "--json=yes"],
    ],
)
def test_scan_gives_up_on_what_it_does_not_understand(args):
    assert prefetch.scan_match_args(args) is None


def test_prefetch_is_taken_only_for_the_same_images_and_settings(example_dir):
    a, b = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg"
    defaults = MatcherConfig().extraction
    assert prefetch.start_match_prefetch([str(a), str(b), "--max-keypoints", "300"])
    assert prefetch.take_prefetched(a, b, defaults) is None  # other settings: not used
    assert prefetch.take_prefetched(a, b, {**defaults, "max_keypoints": 300}) is None  # handed out once at most

    assert prefetch.start_match_prefetch([str(a), str(b), "--max-keypoints", "300"])
    assert prefetch.take_prefetched(b, a, {**defaults, "max_keypoints": 300}) is None  # other images
    assert prefetch.start_match_prefetch([str(a), str(b), "--max-keypoints", "300"])
    f1, f2 = prefetch.take_prefetched(a, b, {**defaults, "max_keypoints": 300}).result()
    assert len(f1.keypoints) == len(f2.keypoints) == 300

    assert not prefetch.start_match_prefetch([str(a), str(Path("missing.jpg"))])  # the command reports it
    assert not prefetch.start_match_prefetch([str(a), str(example_dir)])  # not a file
    assert not prefetch.start_match_prefetch([str(a), str(b), "--max-keypoints", "3"])  # the command refuses it
    assert not prefetch.start_match_prefetch([str(a), str(b), "--sift-contrast", "0"])


def run_main(monkeypatch, capsys, args: list[str], code: int = 0) -> str:
    monkeypatch.setattr(sys, "argv", ["llha", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert (exit_info.value.code or 0) == code
    return capsys.readouterr().out


def test_a_failed_command_line_leaves_no_prefetch_behind(monkeypatch, capsys, example_dir):
    """A prefetch not taken (typer refused the command line) must not serve a later command
    in the same process, which could then see other images under the same names."""
    a, b = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg"
    started = []
    start = prefetch.start_match_prefetch
    monkeypatch.setattr(prefetch, "start_match_prefetch", lambda args: started.append(start(args)) or started[-1])
    run_main(monkeypatch, capsys, ["match", str(a), str(b), "--seed", "abc"], code=2)
    assert started == [True]
    assert prefetch.take_prefetched(a, b, MatcherConfig().extraction) is None


def test_match_is_the_same_with_and_without_the_prefetch(monkeypatch, capsys, example_dir, test_weights):
    args = ["match", str(example_dir / "leuvenA.jpg"), str(example_dir / "leuvenB.jpg"),
            "--K", str(example_dir / "K.txt"), "--weights", str(test_weights), "--json", "-q"]  # fmt: skip
    taken = []
    take = prefetch.take_prefetched
    monkeypatch.setattr(prefetch, "take_prefetched", lambda *a: taken.append(take(*a)) or taken[-1])
    with_prefetch = json.loads(run_main(monkeypatch, capsys, args))
    assert taken and taken[0] is not None  # the command used the prefetched SIFT

    monkeypatch.setattr(prefetch, "PREFETCH_MAX_PIXELS", 1000)  # decoded, found too large, not SIFTed
    skipped = json.loads(run_main(monkeypatch, capsys, args))
    with pytest.raises(ExtractionSkipped):
        taken[-1].result()

    monkeypatch.setattr(prefetch, "start_match_prefetch", lambda args: False)
    without = json.loads(run_main(monkeypatch, capsys, args))
    assert taken[-1] is None
    for doc in (with_prefetch, skipped, without):
        doc.pop("timings")
    assert with_prefetch == without and skipped == without


def test_large_files_are_not_prefetched(monkeypatch, example_dir):
    a, b = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg"
    monkeypatch.setattr(prefetch, "PREFETCH_MAX_BYTES", a.stat().st_size + b.stat().st_size - 1)
    assert not prefetch.start_match_prefetch([str(a), str(b)])
    assert prefetch.take_prefetched(a, b, MatcherConfig().extraction) is None
