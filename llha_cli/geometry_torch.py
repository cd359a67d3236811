"""The torch pieces of two-view geometry that the network and the losses need
(conventions as in :mod:`llha_cli.geometry`)."""

from __future__ import annotations

import torch


def symmetric_epipolar_distance_torch(corr: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """Batched spec distance. ``corr``: B x N x 4, ``E``: B x 3 x 3 -> B x N."""
    E = E.to(corr.dtype)
    ones = torch.ones_like(corr[..., :1])
    p1 = torch.cat([corr[..., :2], ones], -1)  # B x N x 3
    p2 = torch.cat([corr[..., 2:4], ones], -1)
    Ep1 = torch.matmul(p1, E.transpose(1, 2))  # rows: (E p1)^T
    Etp2 = torch.matmul(p2, E)  # rows: (E^T p2)^T
    num = (p2 * Ep1).sum(-1) ** 2
    return num * (
        1.0 / (Ep1[..., 0] ** 2 + Ep1[..., 1] ** 2 + 1e-15) + 1.0 / (Etp2[..., 0] ** 2 + Etp2[..., 1] ** 2 + 1e-15)
    )


def eight_point_rows(corr: torch.Tensor) -> torch.Tensor:
    """``[x2x1, x2y1, x2, y2x1, y2y1, y2, x1, y1, 1]`` per match: B x N x 4 -> B x N x 9."""
    x1, y1, x2, y2 = corr.unbind(-1)
    one = torch.ones_like(x1)
    return torch.stack([x2 * x1, x2 * y1, x2, y2 * x1, y2 * y1, y2, x1, y1, one], -1)


def weighted_eight_point(corr: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The spec's differentiable weighted eight-point: smallest eigenvector of
    ``X^T diag(w) X``. ``corr``: B x N x 4, ``weights``: B x N (>= 0) -> E: B x 3 x 3,
    unit Frobenius norm. All-zero weights give a finite (meaningless) E."""
    X = eight_point_rows(corr)
    M = torch.matmul(X.transpose(1, 2), X * weights.unsqueeze(-1))
    try:
        _, vecs = torch.linalg.eigh(M)
    except torch.linalg.LinAlgError:
        # non-finite input or no convergence: a finite (meaningless) answer instead of
        # an exception; training skips such steps by their non-finite loss.
        eye = torch.eye(9, dtype=M.dtype, device=M.device)
        _, vecs = torch.linalg.eigh(torch.nan_to_num(M, nan=0.0, posinf=0.0, neginf=0.0) + 1e-12 * eye)
    e = vecs[..., 0]
    e = e / e.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return e.reshape(-1, 3, 3)
