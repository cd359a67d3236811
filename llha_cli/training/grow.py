"""Deepen a trained LLHA-Net without changing what it computes (a warm start for a deeper
profile: ``llha train --init CKPT --stages 3``).

Training a deeper network from scratch does not fit a session on 2 CPU cores; growing the
bundled one does. The grown network starts as an exact copy of the function of the
checkpoint, so fine-tuning begins at its accuracy, not at chance:

- an added PIHA (``piha_before_pool``, ``piha_after_pool``, ``integration_piha``) sits after
  an existing one, whose output is already ReLU'd; its up-projection's batch norm starts at
  gamma = beta = 0, so the block is ``relu(0 + x) = x`` (zero-initialised residual branch);
- an added stage starts as a copy of the last trained stage (it then refines that stage's
  residual, the job the stage after it was trained for), and the integration's first PIHA
  starts with zero weights on the added stage's features, so the final output is unchanged.
  The added stage's own (logits, E) output is trained from the first step;
- added side channels (``side_info`` ``ratio+mutual`` -> ``ratio+mutual+frame``: every option's
  channels extend the one before it) are read by each stage's input conv through zero weights.
"""

from __future__ import annotations

import dataclasses

import torch

from ..config import SIDE_INFO_CHANNELS, LLHAConfig
from ..model import LLHANet

GROWABLE_FIELDS = ("piha_before_pool", "piha_after_pool", "integration_piha", "stages")


def growth_problem(source: LLHAConfig, target: LLHAConfig) -> str | None:
    """Why a checkpoint of config ``source`` cannot start a run of model ``target`` (None:
    the same config, or one :func:`grow_model` can grow it into)."""
    if source == target:
        return None

    def changes(fields, keep) -> str:
        return ", ".join(f"{f} {getattr(source, f)!r} -> {getattr(target, f)!r}" for f in fields
                         if keep(getattr(source, f), getattr(target, f)))  # fmt: skip

    others = [f.name for f in dataclasses.fields(LLHAConfig) if f.name not in (*GROWABLE_FIELDS, "side_info")]
    other = changes(others, lambda a, b: a != b)
    if other:
        return f"its config differs from the recipe's model ({other})"
    fewer = changes(GROWABLE_FIELDS, lambda a, b: b < a)
    # each side_info option's channels are the first ones of every wider option's
    fewer += changes(("side_info",), lambda a, b: SIDE_INFO_CHANNELS[b] < SIDE_INFO_CHANNELS[a])
    if fewer:
        return f"the recipe's model is shallower than it ({fewer}); a network only grows"
    if target.stages > source.stages and source.stages < 2:
        return "an added stage starts as a copy of the last one, which needs at least 2 stages to copy from"
    if target.piha_before_pool > source.piha_before_pool and source.piha_before_pool < 1:
        return "an added PIHA before the pooling needs one there already (its input must be a PIHA's output)"
    return None


def describe_growth(source: LLHAConfig, target: LLHAConfig) -> str:
    """The :data:`GROWABLE_FIELDS` that ``target`` has more of than ``source``, as
    ``"stages 2 -> 3, ..."`` (what a grown checkpoint's metadata records)."""
    grown = [f for f in GROWABLE_FIELDS if getattr(target, f) > getattr(source, f)]
    grown += ["side_info"] if target.side_info != source.side_info else []
    return ", ".join(f"{f} {getattr(source, f)} -> {getattr(target, f)}" for f in grown)


def can_grow(source: LLHAConfig, target: LLHAConfig) -> bool:
    """Whether :func:`grow_model` turns a ``source`` network into a deeper ``target`` one: some
    :data:`GROWABLE_FIELDS` larger or more side channels, none smaller, every other field equal."""
    return source != target and growth_problem(source, target) is None


def _zero_residual_branch(piha: torch.nn.Module) -> None:
    with torch.no_grad():
        piha.up.bn.weight.zero_()
        piha.up.bn.bias.zero_()


def grow_model(source: LLHANet, target: LLHAConfig) -> LLHANet:
    """A network of config ``target`` (deeper than ``source.config``, see :func:`can_grow`)
    whose logits and E equal ``source``'s on every input, in eval and in train mode alike
    up to the batch statistics of the added blocks, which do not reach the output.

    The added blocks' other weights come from the caller's torch seed (added PIHAs) or from
    the last trained stage (added stages)."""
    src_cfg = source.config
    if not can_grow(src_cfg, target):
        raise ValueError(f"cannot grow this checkpoint: {growth_problem(src_cfg, target) or 'it is the same model'}")
    model = LLHANet(target)
    for piha in _added_pihas(model, src_cfg):
        _zero_residual_branch(piha)
    src_state = {k: v for k, v in source.state_dict().items() if not k.startswith("integrate_in.")}
    added_side = target.side_channels - src_cfg.side_channels
    if added_side:
        for k in [k for k in src_state if k.endswith("conv_in.weight")]:
            src_state[k] = _widen_input(src_state[k], 4 + src_cfg.side_channels, added_side)
    state = model.state_dict()
    state.update(src_state)
    model.load_state_dict(state)
    last = model.stages[src_cfg.stages - 1].state_dict()  # every stage after the first has its shape
    for stage in model.stages[src_cfg.stages :]:
        stage.load_state_dict(last)
    _embed_integration_input(model.integrate_in, source.integrate_in, src_cfg.channels * src_cfg.stages)
    return model


def _added_pihas(model: LLHANet, src_cfg: LLHAConfig) -> list[torch.nn.Module]:
    added = []
    for stage in model.stages:
        added += list(stage.pre)[src_cfg.piha_before_pool :]
        added += list(stage.post)[src_cfg.piha_after_pool :]
    added += list(model.integrate)[src_cfg.integration_piha :]
    return added


def _widen_input(weight: torch.Tensor, kept: int, added: int) -> torch.Tensor:
    """A stage input conv's ``weight`` (C_out x C_in x 1 x 1) with ``added`` zero input
    channels after its first ``kept`` (the correspondences and the old side channels; what
    follows them, a later stage's fed-back residual and weights, moves up)."""
    zeros = weight.new_zeros(weight.shape[0], added, *weight.shape[2:])
    return torch.cat([weight[:, :kept], zeros, weight[:, kept:]], 1)


def _embed_integration_input(dst: torch.nn.Module, src: torch.nn.Module, src_in: int) -> None:
    """``dst``: the integration's first PIHA on more input channels than ``src``'s
    ``src_in``; the convs that read the input get ``src``'s weights on the first ``src_in``
    channels and zeros on the rest, every other tensor is ``src``'s."""
    src_state = src.state_dict()
    state = dst.state_dict()
    for k, v in src_state.items():
        if state[k].shape == v.shape:
            state[k] = v.clone()
        else:  # down.conv.weight / shortcut.weight: C_out x C_in x 1 x 1
            w = torch.zeros_like(state[k])
            w[:, :src_in] = v
            state[k] = w
    dst.load_state_dict(state)
