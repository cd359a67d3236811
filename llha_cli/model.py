"""LLHA-Net: the learned correspondence filter (spec sections 2-4).

Feature maps are ``B x C x N x 1``: N correspondences on the height axis, every
conv is 1x1, so the network is permutation-equivariant in N.

>>> model = build_model("cpu")
>>> out = model(torch.rand(1, 500, 4) * 2 - 1)
>>> out["logits"].shape, out["E"].shape
(torch.Size([1, 500]), torch.Size([1, 3, 3]))
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .config import CLUSTER_IN_EPS, IN_EPS, PROFILES, SIDE_INFO_CHANNELS, LLHAConfig, resolve_config
from .geometry_torch import symmetric_epipolar_distance_torch, weighted_eight_point
from .threads import single_threaded

__all__ = ["PROFILES", "SIDE_INFO_CHANNELS", "LLHAConfig", "LLHANet", "build_model", "resolve_config"]


def _inorm(c: int, eps: float = IN_EPS) -> nn.InstanceNorm2d:
    # No affine, no running stats: context normalisation over the N matches of a pair.
    return nn.InstanceNorm2d(c, eps=eps)


class ConvNorm(nn.Module):
    """``conv -> IN -> BN`` (then ReLU when ``relu``): PCN, PIHA's down and up projections."""

    def __init__(self, cin: int, cout: int, relu: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 1)
        self.norm = _inorm(cout)
        self.bn = nn.BatchNorm2d(cout)
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn(self.norm(self.conv(x)))
        return torch.relu(y) if self.relu else y


class PCN(ConvNorm):
    """The single layer used inside LLF: conv -> IN -> BN -> ReLU."""

    def __init__(self, cin: int, cout: int):
        super().__init__(cin, cout, relu=True)


class NormConv(nn.Module):
    """``[IN ->] BN -> ReLU -> conv``: the cluster heads and OAFilter's convs (IN eps 1e-3,
    as OANet's)."""

    def __init__(self, cin: int, cout: int, instance_norm: bool = True):
        super().__init__()
        self.norm = _inorm(cin, CLUSTER_IN_EPS) if instance_norm else nn.Identity()
        self.bn = nn.BatchNorm2d(cin)
        self.conv = nn.Conv2d(cin, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.relu(self.bn(self.norm(x))))


class LLF(nn.Module):
    """Layer-by-layer channel fusion with h = 4: ``C -> C/4 -> C/4 -> C/2 -> C``."""

    def __init__(self, c: int):
        super().__init__()
        q = c // 4
        self.pcn1 = PCN(c, q)
        self.pcn2 = PCN(q, q)
        self.pcn3 = PCN(2 * q, 2 * q)
        self.pcn4 = PCN(4 * q, c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a1 = self.pcn1(x)
        a2 = self.pcn2(a1)
        a3 = self.pcn3(torch.cat([a1, a2], 1))
        return self.pcn4(torch.cat([a1, a2, a3], 1))


class SqueezedConv(nn.Module):
    """``C -> C / squeeze -> C``: conv, BN, ReLU, conv (the ``squeezed`` ha_conv Decision)."""

    def __init__(self, c: int, squeeze: int):
        super().__init__()
        mid = max(c // squeeze, 1)
        self.squeeze = nn.Conv2d(c, mid, 1)
        self.bn = nn.BatchNorm2d(mid)
        self.expand = nn.Conv2d(mid, c, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.expand(torch.relu(self.bn(self.squeeze(x))))


class AttentionConv(nn.Module):
    """HA's attention branch: the ``ha_conv`` conv (``squeezed`` or the spec's ``literal``
    C -> C), then BN."""

    def __init__(self, c: int, form: str, squeeze: int):
        super().__init__()
        if form == "squeezed":
            self.conv = SqueezedConv(c, squeeze)
        elif form == "literal":
            self.conv = nn.Conv2d(c, c, 1)
        else:
            raise ValueError(f"unknown ha_conv {form!r} (expected 'squeezed' or 'literal')")
        self.bn = nn.BatchNorm2d(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bn(self.conv(x))


class HA(nn.Module):
    """Hierarchical attention: global perception + structural semantics on LLF features."""

    def __init__(self, c: int, cfg: LLHAConfig):
        super().__init__()
        self.llf_in = LLF(c)
        self.conv_g = AttentionConv(c, cfg.ha_conv, cfg.ha_squeeze)
        self.conv_s = AttentionConv(c, cfg.ha_conv, cfg.ha_squeeze)
        self.a1 = nn.Parameter(torch.ones(()))
        self.a2 = nn.Parameter(torch.ones(()))
        self.llf_out = LLF(c)
        self.att_sigmoid = cfg.att_sigmoid
        self.global_pool = cfg.global_pool

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.llf_in(x)
        pooled = f.mean(2, keepdim=True) if self.global_pool == "mean" else f.amax(2, keepdim=True)
        g = self.conv_g(pooled)  # B x C x 1 x 1, broadcast over N
        s = self.conv_s(f)
        att = self.a1 * s + self.a2 * g
        if self.att_sigmoid:
            att = torch.sigmoid(att)
        return self.llf_out(f * att)


class PIHA(nn.Module):
    """Permutation-invariant hierarchical attention: a bottleneck around HA."""

    def __init__(self, cin: int, cfg: LLHAConfig):
        super().__init__()
        b, c = cfg.bottleneck, cfg.channels
        self.down = ConvNorm(cin, b, relu=True)
        self.ha = HA(b, cfg)
        self.up = ConvNorm(b, c, relu=False)
        self.shortcut = nn.Identity() if cin == c else nn.Conv2d(cin, c, 1)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.up(self.ha(self.down(x))) + self.shortcut(x))


class DiffPool(nn.Module):
    """Soft assignment of N matches to K clusters: ``B x C x N x 1 -> B x C x K x 1``."""

    def __init__(self, c: int, k: int):
        super().__init__()
        self.head = NormConv(c, k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scores = torch.softmax(self.head(x), dim=2).squeeze(3)  # B x K x N
        return torch.matmul(x.squeeze(3), scores.transpose(1, 2)).unsqueeze(3)


class DiffUnpool(nn.Module):
    """Back from K clusters to N matches, assigned by the pre-pool features."""

    def __init__(self, c: int, k: int):
        super().__init__()
        self.head = NormConv(c, k)

    def forward(self, x_full: torch.Tensor, x_pooled: torch.Tensor) -> torch.Tensor:
        assign = torch.softmax(self.head(x_full), dim=1).squeeze(3)  # B x K x N
        return torch.matmul(x_pooled.squeeze(3), assign).unsqueeze(3)


class OAFilter(nn.Module):
    """Order-aware filtering over clusters (conv across the cluster axis)."""

    def __init__(self, c: int, k: int):
        super().__init__()
        self.conv1 = NormConv(c, c)
        self.conv2 = NormConv(k, k, instance_norm=False)
        self.conv3 = NormConv(c, c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv1(x).transpose(1, 2)  # B x K x C x 1: clusters are channels
        out = out + self.conv2(out)
        out = self.conv3(out.transpose(1, 2))
        return out + x


class Stage(nn.Module):
    """One feature-extraction module: PIHAs, DP&OA&UDP, PIHAs, logits."""

    def __init__(self, cin: int, cfg: LLHAConfig):
        super().__init__()
        c = cfg.channels
        self.conv_in = nn.Conv2d(cin, c, 1)
        self.pre = nn.Sequential(*[PIHA(c, cfg) for _ in range(cfg.piha_before_pool)])
        self.pool = DiffPool(c, cfg.clusters)
        self.filters = nn.Sequential(*[OAFilter(c, cfg.clusters) for _ in range(cfg.oa_filters)])
        self.unpool = DiffUnpool(c, cfg.clusters)
        self.fuse = PIHA(2 * c, cfg)
        self.post = nn.Sequential(*[PIHA(c, cfg) for _ in range(cfg.piha_after_pool)])
        self.head = nn.Conv2d(c, 1, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x``: B x Cin x N x 1 -> (features B x C x N x 1, logits B x N)."""
        pre = self.pre(self.conv_in(x))
        unpooled = self.unpool(pre, self.filters(self.pool(pre)))
        feat = self.post(self.fuse(torch.cat([pre, unpooled], 1)))
        return feat, self.head(feat).squeeze(3).squeeze(1)


class LLHANet(nn.Module):
    """LLHA-Net: iterative stages with residual feedback, then feature integration.

    ``forward(corr, side=None)`` takes ``corr``: B x N x 4 normalised correspondences
    ``(x1, y1, x2, y2)`` and optional ``side``: B x N x S side information (S =
    ``config.side_channels``). It returns a dict with ``logits`` (B x N) and ``E``
    (B x 3 x 3) of the final output and ``outputs``: the list of all (logits, E) pairs,
    stages first, integration last.
    """

    def __init__(self, config: LLHAConfig):
        super().__init__()
        self.config = config
        cin0 = 4 + config.side_channels
        self.stages = nn.ModuleList([Stage(cin0 if i == 0 else cin0 + 2, config) for i in range(config.stages)])
        self.integrate_in = PIHA(config.channels * config.stages, config)
        self.integrate = nn.Sequential(*[PIHA(config.channels, config) for _ in range(config.integration_piha)])
        self.head = nn.Conv2d(config.channels, 1, 1)

    def _estimate(self, corr: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        weights = torch.relu(torch.tanh(logits))
        dtype = torch.float64 if self.config.eight_point_dtype == "float64" else torch.float32
        if corr.device.type == "mps":
            dtype = torch.float32
        return weighted_eight_point(corr.to(dtype), weights.to(dtype)).to(corr.dtype)

    def forward(self, corr: torch.Tensor, side: torch.Tensor | None = None) -> dict:
        if corr.dim() != 3 or corr.shape[2] != 4:
            raise ValueError(f"expected correspondences of shape B x N x 4, got {tuple(corr.shape)}")
        s = self.config.side_channels
        if s:
            if side is None or side.shape[:2] != corr.shape[:2] or side.shape[2] != s:
                raise ValueError(f"this model needs side information of shape B x N x {s}")
            x0 = torch.cat([corr, side.to(corr.dtype)], 2)
        else:
            x0 = corr
        x0 = x0.transpose(1, 2).unsqueeze(3)  # B x C x N x 1
        x = x0
        outputs, features = [], []
        for i, stage in enumerate(self.stages):
            feat, logits = stage(x)
            E = self._estimate(corr, logits)
            outputs.append((logits, E))
            features.append(feat)
            if i + 1 < len(self.stages):
                residual = symmetric_epipolar_distance_torch(corr, E).detach()
                if self.config.residual_clamp > 0:
                    residual = residual.clamp(max=self.config.residual_clamp)
                weights = torch.relu(torch.tanh(logits)).detach()
                extra = torch.stack([residual, weights], 1).unsqueeze(3)
                x = torch.cat([x0, extra], 1)
        feat = self.integrate(self.integrate_in(torch.cat(features, 1)))
        logits = self.head(feat).squeeze(3).squeeze(1)
        E = self._estimate(corr, logits)
        outputs.append((logits, E))
        return {"logits": logits, "E": E, "outputs": outputs}

    @torch.inference_mode()
    @single_threaded
    def score(self, corr: np.ndarray, side: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One pair, numpy in and out: ``corr`` M x 4 normalised, ``side`` M x S' (S' >=
        ``config.side_channels``; extra columns are ignored) -> logits (M, float64) and the
        final E (3 x 3, float64). The model should be in eval mode."""
        device = next(self.parameters()).device
        s = self.config.side_channels
        corr_t = torch.from_numpy(np.ascontiguousarray(corr, np.float32))[None].to(device)
        side_t = None
        if s:
            if side is None:
                raise ValueError(f"this model needs side information of shape M x {s}")
            side_t = torch.from_numpy(np.ascontiguousarray(np.asarray(side)[:, :s], np.float32))[None].to(device)
        out = self(corr_t, side_t)
        return out["logits"][0].double().cpu().numpy(), out["E"][0].double().cpu().numpy()


def build_model(profile_or_config: str | LLHAConfig | dict = "cpu", **overrides) -> LLHANet:
    """Build an LLHA-Net from a profile name (``paper``, ``cpu``, ``tiny``) or a config."""
    return LLHANet(resolve_config(profile_or_config, **overrides))


def resolve_device(spec: str | torch.device) -> torch.device:
    """A torch device that exists on this machine; ``ValueError`` with a one-line reason
    otherwise (unknown name, CUDA / MPS not available, GPU index out of range)."""
    try:
        device = torch.device(spec)
    except (RuntimeError, ValueError):
        raise ValueError(f"unknown device {str(spec)!r} (e.g. cpu, cuda, cuda:0, mps)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {str(spec)!r}: CUDA is not available on this machine (use cpu)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"device {str(spec)!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif device.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        raise ValueError(f"device {str(spec)!r}: MPS is not available on this machine (use cpu)")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"device {str(spec)!r}: not supported (use cpu, cuda or mps)")
    return device


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def describe_profile(profile: str) -> dict:
    """A profile's parameter count and config (``llha info --profile``)."""
    model = build_model(profile)
    return {"profile": profile, "parameters": count_parameters(model), "config": model.config.to_dict()}
