"""Weight averaging of fine-tuned checkpoints (a uniform "model soup").

Checkpoints fine-tuned from one initialisation with different seeds (or read at different
iterations of one run) stay close in weight space, and their element-wise mean is a network
too. This module averages the tensors of checkpoints of one network and writes the result as
an ordinary llha checkpoint whose metadata names every ingredient by its sha256. BatchNorm's
running statistics are averaged like every other tensor, not re-estimated on data: they are
the mean of the ingredients' statistics, not the averaged network's own.

Torch-free: it reads and writes safetensors through numpy (:func:`..checkpoint.load_state`,
:func:`..checkpoint.save_state`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..checkpoint import CheckpointError, file_sha256, load_state, metadata_value, save_state


def state_mismatch(state: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> str | None:
    """Why ``state`` cannot be averaged with ``reference`` (other tensor names, shapes or
    dtypes: the first difference, in words), or None when it can."""
    if state.keys() != reference.keys():
        extra, missing = sorted(set(state) - set(reference)), sorted(set(reference) - set(state))
        return f"tensor {(extra or missing)[0]} is {'extra' if extra else 'missing'}"
    for key, value in state.items():
        ref = reference[key]
        if value.shape != ref.shape or value.dtype != ref.dtype:
            return f"{key} is {value.dtype}{list(value.shape)}, not {ref.dtype}{list(ref.shape)}"
    return None


def average_state_dicts(states: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The element-wise mean of state dicts with the same keys, shapes and dtypes.

    Floating tensors are summed in float64 in the order given, then cast back, so the result
    does not depend on thread counts. Integer tensors (BatchNorm's ``num_batches_tracked``,
    a counter the forward does not read) take the mean rounded half to even. 0-d tensors stay
    0-d arrays. Raises ``ValueError`` naming the first state and tensor that differ."""
    if not states:
        raise ValueError("nothing to average: no state dicts given")
    for i, state in enumerate(states[1:], start=1):
        problem = state_mismatch(state, states[0])
        if problem:
            raise ValueError(f"state {i}: {problem}, against state 0")
    return _elementwise_mean(states)


def _elementwise_mean(states: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """:func:`average_state_dicts` on states already checked to match."""
    totals = {k: np.zeros(v.shape, dtype=np.float64) for k, v in states[0].items()}
    for state in states:
        for key, total in totals.items():
            total += state[key]
    out = {}
    for key, total in totals.items():
        mean = total / len(states)
        dtype = states[0][key].dtype
        out[key] = np.asarray(mean if np.issubdtype(dtype, np.floating) else np.rint(mean), dtype=dtype)
    return out


def average_checkpoints(paths: Sequence[str | Path], out: str | Path, recipe: str | None = None) -> Path:
    """Write the uniform average of the checkpoints ``paths`` to ``out`` (atomically).

    All must describe the same network: the same ``config`` metadata and the same tensor
    names, shapes and dtypes. The output's metadata holds that config, ``recipe`` (default:
    the ingredients' common recipe prefix plus ``-soup``) and ``averaged``: a JSON list of
    ``{"file", "sha256", "recipe", "iterations", "init"}``, one per ingredient in order.
    Raises :class:`CheckpointError` naming the offending file."""
    files = [Path(p) for p in paths]
    if len(files) < 2:
        raise CheckpointError("averaging needs at least two checkpoints")
    config = first = None
    states, lineage = [], []
    for path in files:
        _, cfg, tensors, meta = load_state(path)
        if first is None:
            config, first = cfg, tensors
        elif cfg != config:
            raise CheckpointError(f"{path}: a different network than {files[0]} (config metadata differs)")
        problem = state_mismatch(tensors, first)
        if problem:
            raise CheckpointError(f"{path}: {problem}, against {files[0]}")
        states.append(tensors)
        lineage.append(
            {
                "file": f"{path.parent.name}/{path.name}" if path.parent.name else path.name,
                "sha256": file_sha256(path),
                "recipe": meta.get("recipe", "unspecified"),
                "iterations": metadata_value(meta.get("iterations")),
                "init": meta.get("init"),
            }
        )
    averaged = _elementwise_mean(states)  # checked above, file by file
    if recipe is None:
        recipe = f"{common_recipe_prefix([item['recipe'] for item in lineage]) or 'averaged'}-soup"
    return save_state(averaged, config, out, recipe, averaged=lineage)


def common_recipe_prefix(recipes: Sequence[str]) -> str:
    """The ``-``-separated words all ``recipes`` begin with (``cpu-ft-v20b``, ``cpu-ft-v20d`` ->
    ``cpu-ft``; word by word, so ``run-12`` and ``run-13`` give ``run``, not ``run-1``)."""
    words = [r.split("-") for r in recipes]
    common = []
    for column in zip(*words):
        if len(set(column)) > 1:
            break
        common.append(column[0])
    return "-".join(common)


def describe_average(lineage: Sequence) -> str:
    """One line for a checkpoint's ``averaged`` metadata (a list of ingredient dicts):
    ``mean of N: recipe @iterations, ...``."""
    items = [i for i in lineage if isinstance(i, dict)]
    return f"mean of {len(lineage)}: " + ", ".join(f"{i.get('recipe')} @{i.get('iterations')}" for i in items)
