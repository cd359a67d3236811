"""The development sets of ``../shared/data/realpairs`` as the pair benchmarks read them."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from llha_cli.data.realpairs import GTPair, read_pairs_jsonl

SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")
REALPAIRS = Path(__file__).resolve().parents[2] / "shared/data/realpairs"


def development_sets(
    realpairs: Path, names: Sequence[str], max_pairs: int | None = None
) -> Iterator[tuple[str, list[GTPair]]]:
    """(name, its first ``max_pairs`` pairs; all with None) for each set in ``names`` found under
    ``realpairs``; a line is printed for each one that is not there."""
    for name in names:
        path = realpairs / name / "pairs.jsonl"
        if not path.exists():
            print(f"skip {name}: {path} not found")
            continue
        yield name, read_pairs_jsonl(path)[:max_pairs]
