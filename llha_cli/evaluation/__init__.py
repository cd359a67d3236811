"""Evaluation: the paper's metrics for llha and classical baselines on the same matches.

- :mod:`.methods`: the evaluated methods (llha's modes as MatcherConfigs, the baselines) and the loop
- :mod:`.metrics`: P / R / F, mAP, pose AUC
- :mod:`.report`: evaluation sets, tables, plots
"""

from .methods import (
    ALL_METHODS,
    BASELINES,
    USER_MODES,
    EvalMethod,
    available_methods,
    evaluate_records,
    pose_error,
    run_method,
)
from .metrics import pose_auc, pose_summary, precision_recall_f

__all__ = [
    "ALL_METHODS",
    "BASELINES",
    "USER_MODES",
    "EvalMethod",
    "available_methods",
    "evaluate_records",
    "pose_error",
    "run_method",
    "pose_auc",
    "pose_summary",
    "precision_recall_f",
]
