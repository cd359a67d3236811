"""Training LLHA-Net: the loop (:mod:`.loop`), its resumable state (:mod:`.state`), the
losses (:mod:`.losses`), the validation that selects checkpoints (:mod:`.validation`) and
weight averaging of finished checkpoints (:mod:`.averaging`)."""

from .averaging import average_checkpoints
from .loop import TrainConfig, make_batch, mix_weights, recipe_config, restrict_to_candidates, train, train_step
from .validation import load_validation_pairs, validation_metrics

__all__ = [
    "TrainConfig",
    "average_checkpoints",
    "load_validation_pairs",
    "make_batch",
    "mix_weights",
    "recipe_config",
    "restrict_to_candidates",
    "train",
    "train_step",
    "validation_metrics",
]
