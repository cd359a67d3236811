"""Training LLHA-Net: the loop (:mod:`.loop`), its resumable state (:mod:`.state`), the
losses (:mod:`.losses`), the validation that selects checkpoints (:mod:`.validation`) and
weight averaging of finished checkpoints (:mod:`.averaging`).

Names are imported on first use (PEP 562), so ``llha_cli.training.averaging`` stays
torch-free: only the loop, the losses and the validation need torch.
"""

_EXPORTS = {
    "TrainConfig": "loop",
    "make_batch": "loop",
    "mix_weights": "loop",
    "recipe_config": "loop",
    "restrict_to_candidates": "loop",
    "train": "loop",
    "train_step": "loop",
    "load_validation_pairs": "validation",
    "validation_metrics": "validation",
    "average_checkpoints": "averaging",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
