"""Weight averaging of fine-tuned checkpoints (a uniform "model soup").

Checkpoints fine-tuned from one initialisation with different seeds (or read at different
iterations of one run) stay close in weight space; their element-wise mean often scores
better than any of them and, above all, varies less than picking one seed's checkpoint.
This module averages the tensors of checkpoints of one network and writes the result as
an ordinary llha checkpoint whose metadata names every ingredient by its sha256.

Torch-free: it reads and writes safetensors through numpy (:func:`..checkpoint.load_state`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..checkpoint import FORMAT_VERSION, CheckpointError, file_sha256, load_state


def average_state_dicts(states: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The element-wise mean of state dicts with the same keys, shapes and dtypes.

    Floating tensors are summed in float64 in the order given, then cast back, so the result
    does not depend on thread counts. Integer tensors (BatchNorm's ``num_batches_tracked``,
    a counter the forward does not read) take the rounded mean. Raises ``ValueError`` when
    the keys, shapes or dtypes differ, naming the first such tensor."""
    if not states:
        raise ValueError("nothing to average: no state dicts given")
    first = states[0]
    for i, state in enumerate(states[1:], start=1):
        if state.keys() != first.keys():
            diff = sorted(set(state) ^ set(first))
            raise ValueError(f"state {i} has other tensors than state 0 (e.g. {diff[0]})")
        for key, value in state.items():
            if value.shape != first[key].shape or value.dtype != first[key].dtype:
                raise ValueError(
                    f"state {i}: {key} is {value.dtype}{list(value.shape)}, state 0 has "
                    f"{first[key].dtype}{list(first[key].shape)}"
                )
    out = {}
    for key, ref in first.items():
        total = np.zeros(ref.shape, dtype=np.float64)
        for state in states:
            total += state[key]
        mean = total / len(states) if np.issubdtype(ref.dtype, np.floating) else np.rint(total / len(states))
        out[key] = np.asarray(mean, dtype=ref.dtype)  # asarray: 0-d tensors stay arrays, not numpy scalars
    return out


def average_checkpoints(paths: Sequence[str | Path], out: str | Path, recipe: str | None = None) -> Path:
    """Write the uniform average of the checkpoints ``paths`` to ``out`` (atomically).

    All must describe the same network (the ``config`` metadata). The output's metadata holds
    that config, ``recipe`` (default: the ingredients' common recipe prefix plus ``-soup``) and
    ``averaged``: a JSON list of ``{"file", "sha256", "recipe", "iterations"}``, one per
    ingredient in order. Raises :class:`CheckpointError` naming the offending file."""
    from safetensors.numpy import save_file

    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise CheckpointError("averaging needs at least two checkpoints")
    states, lineage, config = [], [], None
    for path in paths:
        _, cfg, tensors, meta = load_state(path)
        if config is None:
            config = cfg
        elif cfg != config:
            raise CheckpointError(f"{path}: a different network than {paths[0]} (config metadata differs)")
        states.append(tensors)
        lineage.append(
            {
                "file": path.name,
                "sha256": file_sha256(path),
                "recipe": meta.get("recipe", "unspecified"),
                "iterations": meta.get("iterations"),
            }
        )
    try:
        averaged = average_state_dicts(states)
    except ValueError as e:
        raise CheckpointError(f"cannot average {', '.join(map(str, paths))}: {e}") from None
    if recipe is None:
        recipe = _common_prefix([item["recipe"] for item in lineage]).rstrip("-_") + "-soup"
    meta = {
        "llha_format": FORMAT_VERSION,
        "config": json.dumps(config.to_dict()),
        "recipe": recipe,
        "averaged": json.dumps(lineage),
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        save_file(averaged, str(tmp), metadata=meta)  # fresh C-order arrays: no copy needed
    return out


def _common_prefix(names: list[str]) -> str:
    first, last = min(names), max(names)
    n = 0
    while n < min(len(first), len(last)) and first[n] == last[n]:
        n += 1
    return first[:n] or "averaged"
