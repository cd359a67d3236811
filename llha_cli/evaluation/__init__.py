"""Evaluation: the paper's metrics for llha and classical baselines on the same matches.

- :mod:`.methods`: the evaluated methods (match selection + estimator) and the loop over records
- :mod:`.metrics`: P / R / F, mAP, pose AUC
- :mod:`.report`: evaluation sets, tables, plots
"""

from .methods import ALL_METHODS, METHODS, EvalMethod, available_methods, evaluate_records, pose_error, run_method
from .metrics import pose_auc, pose_summary, precision_recall_f

__all__ = ["ALL_METHODS", "METHODS", "EvalMethod", "available_methods", "evaluate_records", "pose_error", "run_method",
           "pose_auc", "pose_summary", "precision_recall_f"]
