"""Batch engines: where the pairs of ``llha batch`` run. Each engine is a function

    engine(job: EngineJob) -> Iterator[PairOutcome]

that yields one :class:`~llha_cli.engines.base.PairOutcome` per index of the
:class:`~llha_cli.engines.base.EngineJob`, in order; the
caller (:func:`llha_cli.batch.run_batch`) writes every file. Engines are found by name
in :data:`ENGINES`; the Ray engine's module is imported only when it is asked for.
"""

from __future__ import annotations

from collections.abc import Callable

from ..defaults import ENGINES as ENGINE_NAMES
from .base import EngineError

ENGINES: dict[str, tuple[str, str]] = {"local": ("local", "local_engine"), "ray": ("ray_cluster", "ray_engine")}
assert tuple(ENGINES) == ENGINE_NAMES


def get_engine(name: str) -> Callable:
    """The engine function called ``name``, its module imported on first use."""
    if name not in ENGINES:
        raise EngineError(f"unknown engine {name!r} (choose from {', '.join(ENGINES)})")
    import importlib

    module, function = ENGINES[name]
    return getattr(importlib.import_module(f".{module}", __name__), function)
