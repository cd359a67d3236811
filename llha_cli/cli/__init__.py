"""The ``llha`` command line: a thin layer over the library, one module per command.

Importing this package is torch-free (and OpenCV-free): ``llha --help``, ``llha
--version`` and every option or input error answer without loading the network.
"""

from __future__ import annotations

import os

# Before numpy loads: its OpenBLAS threads busy-wait after every product and took CPU from
# OpenCV's SIFT threads (two 1536 px images: SIFT 1019 -> 907 ms on 2 cores), while the
# network's products are too small to gain from them. A value the user set wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from typing import Optional  # noqa: E402

import typer  # noqa: E402

from .batch import batch
from .data import data_app
from .eval import evaluate
from .info import info
from .match import match
from .register import register
from .train import train

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="llha: learned two-view correspondence filtering and relative pose (LLHA-Net).",
)


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        print(f"llha {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Optional[bool] = typer.Option(
        None, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
):
    pass


app.command()(match)
app.command()(batch)
app.command()(register)
app.command("eval")(evaluate)
app.command()(train)
app.command()(info)
app.add_typer(data_app, name="data")


def main():  # console-script entry point
    app()
