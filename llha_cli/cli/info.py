"""``llha info``: the bundled (or any) checkpoint, or a model profile."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..defaults import PROFILE_NAMES
from .common import check_weights_file, fail


def info(
    weights: Optional[Path] = typer.Option(None, help="A checkpoint (default: the bundled one)."),
    profile: Optional[str] = typer.Option(
        None, help=f"Describe a model profile instead ({', '.join(PROFILE_NAMES)}); not with --weights."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print JSON to stdout."),
):
    """Model configuration, parameter count and checkpoint sha256."""
    from .. import __version__

    if weights is not None and profile is not None:
        fail("--weights and --profile describe different things: give one")
    check_weights_file(weights)
    if profile is not None and profile not in PROFILE_NAMES:
        fail(f"unknown profile {profile!r} (choose from {', '.join(PROFILE_NAMES)})")
    from ..checkpoint import CheckpointError, describe_checkpoint

    try:
        if profile is not None:
            from ..model import describe_profile  # builds the torch model to count its parameters

            d = describe_profile(profile)
        else:
            d = describe_checkpoint(weights)
    except CheckpointError as e:
        fail(str(e))
    d["llha_version"] = __version__
    if as_json:
        print(json.dumps(d, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(show_header=False, box=None)
    for k in ("weights", "profile", "sha256", "parameters", "llha_version"):
        if k in d:
            t.add_row(k, f"{d[k]:,}" if isinstance(d[k], int) else str(d[k]))
    for k, v in d["config"].items():
        t.add_row(f"config.{k}", str(v))
    for k, v in d.get("metadata", {}).items():
        if k in ("recipe", "iterations", "wall_s", "llha_format", "data"):
            t.add_row(k, str(v))
        elif k == "averaged" and isinstance(v, list):  # a weight average
            from ..training.averaging import describe_average

            t.add_row(k, describe_average(v))
    Console().print(t)
