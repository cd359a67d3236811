"""LLHA-Net inference in numpy: the same network as :mod:`llha_cli.model`, read from the
same safetensors checkpoint, without importing torch.

A single pair needs about 40 ms of network on a laptop CPU but ``import torch`` costs
over a second, so ``llha match`` on the CPU runs this forward (``backend="numpy"``);
torch stays the training framework and the path for GPUs. Both forwards are tested to
agree (logits within 1e-4, same E) in ``tests/test_numpy_model.py``.

Feature maps are ``C x N`` (one pair, N correspondences); every conv is 1x1, i.e. a
matrix product; batch norm is in eval mode (running statistics).

>>> net = llha_cli.checkpoint.load_numpy_model()                 # doctest: +SKIP
>>> logits, E = net.score(corr, side)                            # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np

from .config import BN_EPS, CLUSTER_IN_EPS, IN_EPS, LLHAConfig
from .geometry import eight_point_rows, symmetric_epipolar_distance
from .threads import single_threaded


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0, out=x)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # no overflow for large |x|


def _softmax(x: np.ndarray, axis: int) -> np.ndarray:
    e = np.exp(x - x.max(axis, keepdims=True))
    return e / e.sum(axis, keepdims=True)


def _sum_over_matches(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` for ``a``: C x N, ``b``: K x N, summed by numpy's own loop: OpenBLAS
    splits a long inner dimension across its threads, so its sums over the N matches
    change in the last bits with the thread count, and results must not depend on it."""
    return np.einsum("cn,kn->ck", a, b)


def _eight_point(corr: np.ndarray, logits: np.ndarray, dtype: str = "float64") -> np.ndarray:
    """The network's differentiable weighted eight-point in ``dtype`` (the config's
    ``eight_point_dtype``), as :func:`llha_cli.geometry_torch.weighted_eight_point`:
    ``corr`` N x 4, ``logits`` N -> E 3 x 3 (float64, unit Frobenius norm)."""
    dt = np.dtype(dtype)
    w = np.maximum(np.tanh(logits.astype(dt)), 0.0)
    X = eight_point_rows(corr.astype(dt))
    M = np.einsum("ni,nj->ij", X, X * w[:, None])  # a sum over N: see _sum_over_matches
    if not np.all(np.isfinite(M)):
        M = np.nan_to_num(M, nan=0.0, posinf=0.0, neginf=0.0) + dt.type(1e-12) * np.eye(9, dtype=dt)
    e = np.linalg.eigh(M)[1][:, 0].astype(np.float64)
    return (e / max(np.linalg.norm(e), 1e-12)).reshape(3, 3)


class _RecordingDict(dict):
    """A dict that remembers which keys were read (to find a checkpoint's unused tensors)."""

    def __init__(self, *args):
        super().__init__(*args)
        self.read: set[str] = set()

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)


class NumpyLLHANet:
    """An LLHA-Net forward over numpy arrays.

    ``config``: the :class:`~llha_cli.config.LLHAConfig`; ``tensors``: the checkpoint's
    state dict (names as in :class:`llha_cli.model.LLHANet`); ``dtype``: float32 (what
    the torch model computes in) or float64 (to check the structure exactly).
    """

    backend = "numpy"

    def __init__(
        self, config: LLHAConfig, tensors: dict[str, np.ndarray], metadata: dict | None = None, dtype: type = np.float32
    ):
        self.config = config
        self.metadata = metadata or {}
        self.dtype = np.dtype(dtype)
        self._t = _RecordingDict({k: np.asarray(v, self.dtype) for k, v in tensors.items()})
        self._conv_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._bn_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # -- parameters ---------------------------------------------------------------------
    def _conv(self, p: str, x: np.ndarray) -> np.ndarray:
        """1x1 conv ``p``: Cin x N -> Cout x N."""
        wb = self._conv_cache.get(p)
        if wb is None:
            w = self._t[p + ".weight"]
            wb = self._conv_cache[p] = (
                np.ascontiguousarray(w.reshape(w.shape[0], w.shape[1])),
                self._t[p + ".bias"][:, None],
            )
        return wb[0] @ x + wb[1]

    def _bn_affine(self, p: str) -> tuple[np.ndarray, np.ndarray]:
        sh = self._bn_cache.get(p)
        if sh is None:
            scale = self._t[p + ".weight"] / np.sqrt(self._t[p + ".running_var"] + BN_EPS)
            shift = self._t[p + ".bias"] - self._t[p + ".running_mean"] * scale
            sh = self._bn_cache[p] = (scale[:, None], shift[:, None])
        return sh

    def _bn(self, p: str, x: np.ndarray) -> np.ndarray:
        scale, shift = self._bn_affine(p)
        return x * scale + shift

    def _in_bn(self, p: str, x: np.ndarray, eps: float) -> np.ndarray:
        """Instance norm over N (no affine), then batch norm ``p``, as one affine map.
        Two-pass variance like ``np.var``, in place: this runs ~90 times a forward."""
        scale, shift = self._bn_affine(p)
        n = x.shape[1]
        d = x - x.sum(1, keepdims=True) / n
        var = np.einsum("cn,cn->c", d, d)[:, None] / n
        d *= scale / np.sqrt(var + eps)
        d += shift
        return d

    # -- blocks ---------------------------------------------------------------------------
    def _pcn(self, p: str, x: np.ndarray) -> np.ndarray:
        return _relu(self._in_bn(p + ".bn", self._conv(p + ".conv", x), IN_EPS))

    def _llf(self, p: str, x: np.ndarray) -> np.ndarray:
        a1 = self._pcn(p + ".pcn1", x)
        a2 = self._pcn(p + ".pcn2", a1)
        a3 = self._pcn(p + ".pcn3", np.concatenate([a1, a2], 0))
        return self._pcn(p + ".pcn4", np.concatenate([a1, a2, a3], 0))

    def _attention(self, p: str, x: np.ndarray) -> np.ndarray:
        """``conv_g`` / ``conv_s``: the attention conv (squeezed or literal), then BN."""
        if self.config.ha_conv == "squeezed":
            y = self._conv(p + ".conv.expand", _relu(self._bn(p + ".conv.bn", self._conv(p + ".conv.squeeze", x))))
        else:
            y = self._conv(p + ".conv", x)
        return self._bn(p + ".bn", y)

    def _ha(self, p: str, x: np.ndarray) -> np.ndarray:
        f = self._llf(p + ".llf_in", x)
        pooled = f.mean(1, keepdims=True) if self.config.global_pool == "mean" else f.max(1, keepdims=True)
        g = self._attention(p + ".conv_g", pooled)  # C x 1, broadcast over N
        s = self._attention(p + ".conv_s", f)
        att = self._t[p + ".a1"] * s + self._t[p + ".a2"] * g
        if self.config.att_sigmoid:
            att = _sigmoid(att)
        return self._llf(p + ".llf_out", f * att)

    def _piha(self, p: str, x: np.ndarray) -> np.ndarray:
        d = _relu(self._in_bn(p + ".down.bn", self._conv(p + ".down.conv", x), IN_EPS))
        u = self._in_bn(p + ".up.bn", self._conv(p + ".up.conv", self._ha(p + ".ha", d)), IN_EPS)
        shortcut = self._conv(p + ".shortcut", x) if p + ".shortcut.weight" in self._t else x
        return _relu(u + shortcut)

    def _cluster_head(self, p: str, x: np.ndarray) -> np.ndarray:
        return self._conv(p + ".conv", _relu(self._in_bn(p + ".bn", x, CLUSTER_IN_EPS)))

    def _oa_filter(self, p: str, x: np.ndarray) -> np.ndarray:
        """``x``: C x K clusters; the middle conv mixes clusters (K as channels)."""
        out = self._cluster_head(p + ".conv1", x).T  # K x C
        out = out + self._conv(p + ".conv2.conv", _relu(self._bn(p + ".conv2.bn", out)))
        return self._cluster_head(p + ".conv3", np.ascontiguousarray(out.T)) + x

    def _stage(self, p: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        pre = self._conv(p + ".conv_in", x)
        for i in range(cfg.piha_before_pool):
            pre = self._piha(f"{p}.pre.{i}", pre)
        assign = _softmax(self._cluster_head(p + ".pool.head", pre), 1)  # K x N, over N
        pooled = _sum_over_matches(pre, assign)  # C x K
        for i in range(cfg.oa_filters):
            pooled = self._oa_filter(f"{p}.filters.{i}", pooled)
        unassign = _softmax(self._cluster_head(p + ".unpool.head", pre), 0)  # K x N, over K
        feat = self._piha(p + ".fuse", np.concatenate([pre, pooled @ unassign], 0))
        for i in range(cfg.piha_after_pool):
            feat = self._piha(f"{p}.post.{i}", feat)
        return feat, self._conv(p + ".head", feat)[0]

    # -- the network ----------------------------------------------------------------------
    def forward(self, corr: np.ndarray, side: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """``corr``: N x 4 normalised, ``side``: N x S -> every (logits N in ``dtype``, E
        3 x 3 float64), stages first, integration last."""
        cfg = self.config
        corr = np.ascontiguousarray(corr, self.dtype)
        x0 = corr.T if side is None else np.concatenate([corr.T, np.asarray(side, self.dtype).T], 0)
        x = x0
        outputs, features = [], []
        for i in range(cfg.stages):
            feat, logits = self._stage(f"stages.{i}", x)
            E = _eight_point(corr, logits, self.config.eight_point_dtype)
            outputs.append((logits, E))
            features.append(feat)
            if i + 1 < cfg.stages:
                residual = symmetric_epipolar_distance(corr, E, corr.dtype)  # rounded as torch does
                if cfg.residual_clamp > 0:
                    residual = np.minimum(residual, self.dtype.type(cfg.residual_clamp))
                weights = np.maximum(np.tanh(logits), 0)
                x = np.concatenate([x0, residual[None], weights[None]], 0)
        feat = self._piha("integrate_in", np.concatenate(features, 0))
        for i in range(cfg.integration_piha):
            feat = self._piha(f"integrate.{i}", feat)
        logits = self._conv("head", feat)[0]
        outputs.append((logits, _eight_point(corr, logits, self.config.eight_point_dtype)))
        return outputs

    @single_threaded
    def score(self, corr: np.ndarray, side: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One pair, as :meth:`llha_cli.model.LLHANet.score`: ``corr`` M x 4 normalised,
        ``side`` M x S' (S' >= ``config.side_channels``; extra columns ignored) -> logits
        (M, float64) and the final E (3 x 3, float64)."""
        corr = np.asarray(corr)
        if corr.ndim != 2 or corr.shape[1] != 4:
            raise ValueError(f"expected correspondences of shape M x 4, got {corr.shape}")
        s = self.config.side_channels
        side_s = None
        if s:
            if side is None or np.ndim(side) != 2 or len(side) != len(corr) or np.shape(side)[1] < s:
                raise ValueError(f"this model needs side information of shape M x {s}")
            side_s = np.asarray(side)[:, :s]
        logits, E = self.forward(corr, side_s)[-1]
        return logits.astype(np.float64), E

    def check_tensors(self) -> None:
        """Run a small probe forward; ``ValueError`` naming the first tensor the config needs
        and the file lacks, has in another shape, or has but this config never reads."""
        n = max(32, self.config.clusters)
        width = 4 + self.config.side_channels
        grid = np.sin(np.arange(n * width, dtype=np.float64) * 12.9898).reshape(n, width)  # fixed, varied, in [-1, 1]
        corr = grid[:, :4]
        side = 0.5 + 0.5 * grid[:, 4 : 4 + self.config.side_channels]
        try:
            with np.errstate(all="ignore"):
                self.forward(corr, side if self.config.side_channels else None)
        except KeyError as e:
            raise ValueError(f"tensors do not match its config: missing {e.args[0]}") from None
        except (ValueError, IndexError) as e:
            raise ValueError(f"tensors do not match its config: a shape differs ({e})") from None
        unused = sorted(k for k in set(self._t) - self._t.read if not k.endswith(".num_batches_tracked"))
        if unused:
            raise ValueError(f"tensors do not match its config: {len(unused)} unexpected (e.g. {unused[0]})")
