"""The ``weights/`` format: safetensors with the model config in the metadata.

Metadata keys (all strings, as safetensors requires): ``llha_format`` (version),
``config`` (JSON of :class:`LLHAConfig`), ``recipe`` (training recipe id) and any
extra training facts (``iterations``, ``data``...). No pickle anywhere.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from safetensors import SafetensorError, safe_open

from .atomic import atomic_path
from .config import LLHAConfig
from .errors import LlhaError, first_line
from .matcher_config import BACKENDS

if TYPE_CHECKING:  # torch is imported only by the functions that build a torch model
    import torch

    from .model import LLHANet

FORMAT_VERSION = "1"
DEFAULT_WEIGHTS_NAME = "llha_cpu.safetensors"
WEIGHTS_PACKAGE = "llha_cli.weights"  # the repository's weights/ folder, installed as package data


class CheckpointError(LlhaError, ValueError):
    """A weights file that is missing, unreadable or does not fit the model."""


def bundled_weights_path() -> Path:
    """The checkpoint shipped with the package (``weights/`` of the repository, package
    data ``llha_cli/weights/`` of an installed wheel): the file beside that package's
    ``__init__.py``. Not importlib.resources, whose import (tempfile, zip support) costs
    about 10 ms of every ``llha match``; wheels install as folders, never zipped."""
    return Path(importlib.import_module(WEIGHTS_PACKAGE).__file__).parent / DEFAULT_WEIGHTS_NAME


def default_weights_path() -> Path:
    """``$LLHA_WEIGHTS`` when set, else the bundled checkpoint."""
    env = os.environ.get("LLHA_WEIGHTS")
    return Path(env) if env else bundled_weights_path()


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_state(
    tensors: dict[str, np.ndarray], config: LLHAConfig, path: str | Path, recipe: str = "unspecified", **extra
) -> Path:
    """Write a state dict of numpy arrays as an llha checkpoint, atomically (temp file, then
    rename): ``config`` and ``recipe`` in the metadata, every ``extra`` value as a string
    (JSON unless it is one). Torch-free."""
    from safetensors.numpy import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"llha_format": FORMAT_VERSION, "config": json.dumps(config.to_dict()), "recipe": recipe}
    meta.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in extra.items()})
    with atomic_path(path) as tmp:
        save_file({k: np.ascontiguousarray(v) if v.ndim else v for k, v in tensors.items()}, str(tmp), metadata=meta)
    return path


def save_model(model: "LLHANet", path: str | Path, recipe: str = "unspecified", **extra) -> Path:
    """Write ``model`` to ``path`` atomically (temp file, then rename), through
    :func:`save_state` (numpy: a bfloat16 model would need casting first)."""
    tensors = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}  # save_state makes them contiguous
    return save_state(tensors, model.config, path, recipe, **extra)


def metadata_value(text: str | None):
    """A metadata string as the value it holds: parsed JSON, or the string itself when it is
    not JSON (a recipe id, a path); None stays None."""
    try:
        return json.loads(text) if text is not None else None
    except (TypeError, json.JSONDecodeError):
        return text


def read_metadata(path: str | Path) -> dict:
    """The checkpoint's metadata, with ``config`` parsed. Raises :class:`CheckpointError`."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: weights file not found")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    try:
        with safe_open(str(path), framework="numpy") as f:
            meta = dict(f.metadata() or {})
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors file ({first_line(e)})") from None
    if "llha_format" not in meta or "config" not in meta:
        raise CheckpointError(f"{path}: safetensors file without llha metadata (not an llha checkpoint)")
    if meta["llha_format"] != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {meta['llha_format']!r}, this llha reads {FORMAT_VERSION!r}")
    try:
        meta["config"] = json.loads(meta["config"])
    except json.JSONDecodeError:
        raise CheckpointError(f"{path}: config metadata is not valid JSON") from None
    return meta


# llha <= 0.3 built LLHA-Net's layers as nn.Sequential, so their tensors were named by
# position (``pcn1.0.weight``); 0.4 names them (``pcn1.conv.weight``). Checkpoints of
# either kind load: old names are rewritten, in this order, on reading.
LEGACY_KEY_RULES = (
    (r"\.conv_([gs])\.0\.0\.", r".conv_\1.conv.squeeze."),
    (r"\.conv_([gs])\.0\.1\.", r".conv_\1.conv.bn."),
    (r"\.conv_([gs])\.0\.3\.", r".conv_\1.conv.expand."),
    (r"\.conv_([gs])\.0\.(weight|bias)$", r".conv_\1.conv.\2"),  # the literal C -> C conv
    (r"\.conv_([gs])\.1\.", r".conv_\1.bn."),
    (r"\.(pcn[1-4]|down|up)\.0\.", r".\1.conv."),
    (r"\.(pcn[1-4]|down|up)\.2\.", r".\1.bn."),
    (r"\.(head|conv1|conv3)\.1\.", r".\1.bn."),
    (r"\.(head|conv1|conv3)\.3\.", r".\1.conv."),
    (r"\.conv2\.0\.", r".conv2.bn."),
    (r"\.conv2\.2\.", r".conv2.conv."),
)


def upgrade_state_keys(tensors: dict) -> dict:
    """A state dict with llha 0.3's positional tensor names renamed to 0.4's (see
    :data:`LEGACY_KEY_RULES`); a 0.4 state dict comes back unchanged."""
    import re

    if not any(re.search(r"\.(pcn[1-4]|down|up)\.0\.weight$", k) for k in tensors):
        return tensors
    out = {}
    for key, value in tensors.items():
        for pattern, repl in LEGACY_KEY_RULES:
            key = re.sub(pattern, repl, key)
        out[key] = value
    return out


def load_state(path: str | Path | None = None) -> tuple[Path, LLHAConfig, dict[str, np.ndarray], dict]:
    """Read a checkpoint without torch: ``(path, config, tensors as numpy arrays, metadata)``.
    Raises :class:`CheckpointError` (the shapes are checked by whoever builds the model)."""
    from safetensors.numpy import load_file

    path = Path(path) if path is not None else default_weights_path()
    meta = read_metadata(path)
    try:
        config = LLHAConfig.from_dict(meta["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: config in metadata does not describe an LLHA-Net ({first_line(e)})") from None
    try:
        tensors = upgrade_state_keys(load_file(str(path)))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: tensors unreadable ({first_line(e)})") from None
    floating = [v.ravel() for v in tensors.values() if np.issubdtype(v.dtype, np.floating)]
    # one pass over all of them (a call per tensor was 9 ms of a small pair's run); names only on failure
    if floating and not np.isfinite(np.concatenate(floating)).all():
        bad = sorted(
            k for k, v in tensors.items() if np.issubdtype(v.dtype, np.floating) and not np.all(np.isfinite(v))
        )
        raise CheckpointError(
            f"{path}: {len(bad)} tensor(s) hold NaN or infinite values (e.g. {bad[0]}): the weights are corrupt"
        )
    return path, config, tensors, meta


def load_model(path: str | Path | None = None, device: "str | torch.device" = "cpu") -> "LLHANet":
    """Rebuild the torch model from the checkpoint's metadata alone and load its weights
    (eval mode). Needs torch (the ``train`` extra)."""
    require_torch()
    import torch

    from .model import LLHANet

    path, config, arrays, meta = load_state(path)
    model = LLHANet(config)
    state = {k: torch.from_numpy(np.array(v)) for k, v in arrays.items()}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        what = f"{len(missing)} missing" + (f" (e.g. {missing[0]})" if missing else "")
        what += f", {len(unexpected)} unexpected" + (f" (e.g. {unexpected[0]})" if unexpected else "")
        raise CheckpointError(f"{path}: tensors do not match its config: {what}")
    for k, v in state.items():
        if v.shape != expected[k].shape:
            raise CheckpointError(
                f"{path}: tensor {k} has shape {tuple(v.shape)}, config needs {tuple(expected[k].shape)}"
            )
    model.load_state_dict(state)
    model.metadata = meta
    return model.to(device).eval()


TORCH_EXTRA = "pip install 'llha[train]' (or pip install torch)"


def torch_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("torch") is not None


def require_torch(what: str = "the torch backend") -> None:
    """``ValueError`` naming the extra when torch is not installed."""
    if not torch_available():
        raise ValueError(f"{what} needs torch, which is not installed: {TORCH_EXTRA}")


def resolve_backend(backend: str, device: str = "cpu") -> str:
    """``auto`` is numpy on the CPU (no torch import) and torch on a GPU."""
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}: choose from {', '.join(BACKENDS)}")
    if backend == "numpy" and str(device) != "cpu":
        raise ValueError(f"the numpy backend runs on the CPU only (device {str(device)!r}); use --backend torch")
    resolved = "numpy" if backend == "auto" and str(device) == "cpu" else "torch" if backend == "auto" else backend
    if resolved == "torch":
        require_torch("--backend torch" if str(device) == "cpu" else f"device {str(device)!r}")
    return resolved


def load_numpy_model(path: str | Path | None = None, dtype: type = np.float32):
    """:class:`~llha_cli.numpy_model.NumpyLLHANet` from a checkpoint (default:
    ``$LLHA_WEIGHTS`` or the bundled one), with the checks of :func:`load_model`: the
    tensors must be the ones its config reads, in their shapes. Raises :class:`CheckpointError`."""
    from .numpy_model import NumpyLLHANet  # numpy only; it imports nothing from here

    path, config, tensors, meta = load_state(path)
    net = NumpyLLHANet(config, tensors, meta, dtype)
    try:
        net.check_tensors()
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None
    return net


def load_network(path: str | Path | None = None, device: str = "cpu", backend: str = "auto"):
    """The network for inference: :class:`~llha_cli.numpy_model.NumpyLLHANet` or a torch
    :class:`~llha_cli.model.LLHANet` on ``device`` (see :func:`resolve_backend`). Both have
    ``config``, ``metadata`` and ``score(corr, side) -> (logits, E)``."""
    if resolve_backend(backend, device) == "numpy":
        return load_numpy_model(path)
    from .model import resolve_device

    return load_model(path, resolve_device(device))


BUFFER_SUFFIXES = (".running_mean", ".running_var", ".num_batches_tracked")  # batch-norm state, not parameters


def describe_checkpoint(path: str | Path | None = None) -> dict:
    """What ``llha info`` shows of a checkpoint (torch-free): path, sha256, parameter count,
    config and metadata (JSON values parsed). Raises :class:`CheckpointError`."""
    from .numpy_model import NumpyLLHANet

    path, config, tensors, meta = load_state(path)
    try:
        NumpyLLHANet(config, tensors, meta).check_tensors()
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None
    meta = {k: metadata_value(v) for k, v in meta.items() if k != "config"}
    parameters = sum(int(v.size) for k, v in tensors.items() if not k.endswith(BUFFER_SUFFIXES))
    return {
        "weights": str(path),
        "sha256": file_sha256(path),
        "parameters": parameters,
        "config": config.to_dict(),
        "metadata": meta,
    }
