"""Training LLHA-Net: the loop (:mod:`.loop`), its resumable state (:mod:`.state`), the
losses (:mod:`.losses`), the validation that selects checkpoints (:mod:`.validation`) and
weight averaging of finished checkpoints (:mod:`.averaging`).

Names are imported on first use (PEP 562), so ``llha_cli.training.averaging`` stays
torch-free: every submodule but ``averaging`` needs torch.
"""

from ..lazy import lazy_attributes

_EXPORTS = {
    "TrainConfig": "loop",
    "make_batch": "loop",
    "mix_weights": "loop",
    "hard_pair_weights": "loop",
    "recipe_config": "loop",
    "restrict_to_candidates": "loop",
    "train": "loop",
    "train_step": "loop",
    "load_validation_pairs": "validation",
    "validation_metrics": "validation",
    "average_checkpoints": "averaging",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
del lazy_attributes
