"""Training losses (spec section 5): class-balanced classification + essential loss,
and two optional terms not in the spec (weight 0 by default): a ranking loss on the top of the
ranking and a precision loss on the set the network keeps."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry_torch import symmetric_epipolar_distance_torch


def _balanced_bce(logits: torch.Tensor, pos: torch.Tensor, min_weight: float) -> torch.Tensor:
    """BCE whose positive and negative sides (weights ``pos`` and ``1 - pos``, in [0, 1])
    each weigh half, each side's total weight clamped at ``min_weight``: B x N -> scalar."""
    neg = 1.0 - pos
    loss_pos = (F.softplus(-logits) * pos).sum(1) / pos.sum(1).clamp_min(min_weight)
    loss_neg = (F.softplus(logits) * neg).sum(1) / neg.sum(1).clamp_min(min_weight)
    return (0.5 * loss_pos + 0.5 * loss_neg).mean()


def classification_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Class-balanced BCE. ``logits``, ``labels`` (0/1): B x N -> scalar (batch mean)."""
    return _balanced_bce(logits, labels.to(logits.dtype), 1.0)


def ranking_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Listwise loss on the top of the ranking: the cross-entropy between the softmax of
    ``logits`` over a pair's matches and the uniform distribution on its positives, minus
    its floor ``log(#positives)`` (so a perfect ranking with a wide margin scores ~0).
    Its gradient on a negative is its softmax weight, so the negatives ranked highest,
    the ones PROSAC samples first, are pushed down hardest. ``logits``, ``labels`` (0/1):
    B x N -> scalar (mean over the pairs that have a positive; 0 when none has)."""
    labels = labels.to(logits.dtype)
    n_pos = labels.sum(1)
    has_pos = n_pos > 0
    if not bool(has_pos.any()):
        return logits.sum() * 0.0
    log_p = torch.log_softmax(logits, dim=1)
    per_pair = -(log_p * labels).sum(1) / n_pos.clamp_min(1.0) - torch.log(n_pos.clamp_min(1.0))
    return per_pair[has_pos].mean()


def precision_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Minus the log of the smoothed precision of the soft kept set (``p = sigmoid(logits)``,
    the cut ``logit > 0`` the pose stage uses): ``log(1 + sum p) - log(1 + sum p * y)`` per
    pair. It is 0 when the network keeps only positives (or nothing) and grows with every
    negative it keeps, by an amount set by the kept set, not by the pair's N: class-balanced BCE
    spreads its negative half over all negatives, so on a pair whose matches are 5% true a kept
    negative pushes back far less than its share of the kept set. It does not ask for recall
    (that is the classification loss's part). A pair without positives is pushed to keep
    nothing. ``logits``, ``labels`` (0/1): B x N -> scalar (batch mean)."""
    p = torch.sigmoid(logits)
    kept = p.sum(1)
    kept_true = (p * labels.to(p.dtype)).sum(1)
    return (torch.log1p(kept) - torch.log1p(kept_true)).mean()


def distillation_loss(logits: torch.Tensor, teacher_logits: torch.Tensor) -> torch.Tensor:
    """Class-balanced BCE against a teacher's probabilities: :func:`classification_loss`
    with the 0/1 labels replaced by ``sigmoid(teacher_logits)``, so the positive and the
    negative side each weigh half whatever the inlier ratio. ``logits``,
    ``teacher_logits``: B x N -> scalar (batch mean)."""
    return _balanced_bce(logits, torch.sigmoid(teacher_logits.to(logits.dtype)), 1e-6)


def essential_loss(E: torch.Tensor, virtual: torch.Tensor, clamp: float = 0.1) -> torch.Tensor:
    """Mean clamped symmetric epipolar distance of the virtual correspondences
    (``virtual``: B x 400 x 4, on the true geometry) under the predicted ``E``: B x 3 x 3."""
    d = symmetric_epipolar_distance_torch(virtual.to(E.dtype), E)
    return d.clamp(max=clamp).mean()


def essential_weight(iteration: int, start: int = 20_000, weight: float = 0.1) -> float:
    """The alpha schedule: 0 before ``start`` iterations, then ``weight``."""
    return 0.0 if iteration < start else weight


def total_loss(
    outputs: list[tuple[torch.Tensor, torch.Tensor]],
    labels: torch.Tensor,
    virtual: torch.Tensor,
    alpha: float,
    rank_weight: float = 0.0,
    teacher_logits: torch.Tensor | None = None,
    distill_weight: float = 0.0,
    precision_weight: float = 0.0,
) -> tuple[torch.Tensor, dict]:
    """Sum of ``L_cls + alpha * L_ess + rank_weight * L_rank + distill_weight * L_distill +
    precision_weight * L_prec`` over every (logits, E) output, equal weights; ``L_distill``
    (:func:`distillation_loss`) compares each output with the teacher's final
    ``teacher_logits`` (B x N)."""
    total = torch.zeros((), dtype=outputs[-1][0].dtype, device=labels.device)
    parts = {"cls": 0.0, "ess": 0.0, "rank": 0.0}
    if precision_weight > 0:
        parts["prec"] = 0.0
    if teacher_logits is not None and distill_weight > 0:
        parts["distill"] = 0.0
    for logits, E in outputs:
        lc = classification_loss(logits, labels)
        total = total + lc
        parts["cls"] += float(lc.detach())
        if rank_weight > 0:
            lr = ranking_loss(logits, labels)
            total = total + rank_weight * lr
            parts["rank"] += float(lr.detach())
        if precision_weight > 0:
            lp = precision_loss(logits, labels)
            total = total + precision_weight * lp
            parts["prec"] += float(lp.detach())
        if "distill" in parts:
            ld = distillation_loss(logits, teacher_logits)
            total = total + distill_weight * ld
            parts["distill"] += float(ld.detach())
        if alpha > 0:
            le = essential_loss(E, virtual)
            total = total + alpha * le.to(total.dtype)
            parts["ess"] += float(le.detach())
    return total, parts
