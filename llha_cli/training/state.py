"""Resumable training state: model weights, Adam moments and the loop counters in one
safetensors file, written atomically, so a kill at any moment leaves either the previous
consistent state or the new one."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from ..atomic import atomic_path
from ..checkpoint import upgrade_state_keys
from ..model import LLHANet


def save_training_state(model: LLHANet, optimizer: torch.optim.Adam, path: Path, loop_state: dict) -> None:
    """Model weights, Adam moments and ``loop_state`` (JSON-able) in one file at ``path``."""
    sd = optimizer.state_dict()
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"optim/{pid}.{k}"] = v.detach().cpu().contiguous()
    meta = {"loop": json.dumps(loop_state), "param_groups": json.dumps(sd["param_groups"])}
    with atomic_path(path) as tmp:
        save_file(tensors, tmp, metadata=meta)


def load_training_state(model: LLHANet, optimizer: torch.optim.Adam, path: Path) -> dict:
    """Restore what :func:`save_training_state` wrote; returns the loop state."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    tensors = load_file(str(path))
    model.load_state_dict(
        upgrade_state_keys({k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")})
    )
    params = [p for g in optimizer.param_groups for p in g["params"]]
    state: dict = {}
    for key, v in tensors.items():
        if not key.startswith("optim/"):
            continue
        pid, name = key[len("optim/") :].split(".", 1)
        state.setdefault(int(pid), {})[name] = v.reshape(()) if name == "step" else v.reshape(params[int(pid)].shape)
    optimizer.load_state_dict({"state": state, "param_groups": json.loads(meta["param_groups"])})
    return json.loads(meta["loop"])
