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

import importlib  # noqa: E402
import sys  # noqa: E402
from typing import TYPE_CHECKING, Optional  # noqa: E402

if TYPE_CHECKING:
    import typer

# typer is imported by build_app, not here: ``llha match`` starts SIFT first (prefetch.py).

# name -> (module of this package, its command function or sub-app); a run imports only the
# module of the command it runs (``llha match`` skips the other six: about 20 ms of start-up)
COMMANDS = {
    "match": ("match", "match"),
    "batch": ("batch", "batch"),
    "register": ("register", "register"),
    "eval": ("eval", "evaluate"),
    "train": ("train", "train"),
    "info": ("info", "info"),
    "data": ("data", "data_app"),
}
HELP = "llha: learned two-view correspondence filtering and relative pose (LLHA-Net)."


def _version(value: bool) -> None:
    if value:
        import typer

        from .. import __version__

        print(f"llha {__version__}")
        raise typer.Exit()


def _main_callback():
    """The app's callback (its ``--version`` option), defined once typer is imported."""
    import typer

    def _main(
        version: Optional[bool] = typer.Option(
            None, "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ):
        pass

    return _main


def build_app(names: list[str] | None = None) -> "typer.Typer":
    """The ``llha`` app with the commands ``names`` (None: every one, in :data:`COMMANDS` order)."""
    import typer

    app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, help=HELP)
    app.callback()(_main_callback())
    for name in COMMANDS if names is None else names:
        module, attr = COMMANDS[name]
        obj = getattr(importlib.import_module(f".{module}", __name__), attr)
        if isinstance(obj, typer.Typer):
            app.add_typer(obj, name=name)
        else:
            app.command(name)(obj)
    return app


def __getattr__(name: str):
    if name == "app":  # the whole app, for callers that import it
        return build_app()
    raise AttributeError(name)


def main():  # console-script entry point
    # OpenCV's decoders log their complaints about a broken file to stderr ("[ WARN:0@...] ..."); the
    # command's own one-line error says what is wrong. Set before OpenCV loads; a user's own value wins
    os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")
    args = sys.argv[1:]
    if args[:1] == ["match"]:  # SIFT starts now and runs while typer and the command load
        from .prefetch import discard_prefetch, start_match_prefetch

        start_match_prefetch(args[1:])
        try:
            _run(args)
        finally:
            discard_prefetch()
    else:
        _run(args)


def _run(args: list[str]) -> None:
    if args and args[0] in COMMANDS:
        names = [args[0]]
    elif args == ["--version"]:  # answered without typer
        from .. import __version__

        print(f"llha {__version__}")
        return
    else:  # --help, no arguments, an unknown command: every command, to list them
        names = None
    sys.exit(_invoke(build_app(names), args))


def _invoke(app, args: list[str]) -> int:
    """Run the typer ``app`` on ``args`` -> exit code. A usage error (an unknown option, a
    value of the wrong type, a missing argument) is one line on stderr, as every other bad
    input is, not typer's box: ``error: <what is wrong> (llha CMD --help)``, exit code 2."""
    import typer

    usage_error = typer.BadParameter.__mro__[1]  # click's UsageError, as typer bundles it
    try:
        code = app(args=args, prog_name="llha", standalone_mode=False)
    except usage_error as e:
        command = e.ctx.command_path if e.ctx is not None else "llha"
        if e.format_message():  # empty after no arguments at all: the help was the answer
            print(f"error: {e.format_message()} (see {command} --help)", file=sys.stderr)
        return e.exit_code
    except typer.Abort:  # stdin closed at a prompt (llha asks none; click's own behaviour)
        print("Aborted!", file=sys.stderr)
        return 1
    return code if isinstance(code, int) else 0
