"""The numpy forward agrees with the torch model it is read from.

The structure is checked exactly: both run in float64 on random networks of every
Decision (random weights in float32 are too ill-conditioned to compare: there both
forwards differ from the float64 one by up to 1e-3 at the first stage). The bundled
checkpoint is checked as it runs, in float32, against the float64 forward: the two
float32 forwards round differently and, fed back through the stages, can differ from
each other by up to ~5e-4 (the torch one is the farther from the exact network; the
numpy one stays within 1e-4 of it).
"""

import numpy as np
import pytest
import torch
from helpers import synthetic_scene

from llha_cli.checkpoint import CheckpointError, bundled_weights_path, load_model, load_numpy_model, save_model
from llha_cli.model import build_model
from llha_cli.numpy_model import NumpyLLHANet


def _randomise_batch_norm(model, seed):
    """Non-trivial running statistics, so eval-mode batch norm is really exercised."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)
    return model.eval()


def _scene_input(seed, n_in=150, n_out=250):
    corr = synthetic_scene(seed, n_in, n_out)[0].astype(np.float32)
    rng = np.random.default_rng(seed)
    turn = rng.uniform(-np.pi, np.pi, len(corr))
    side = np.stack([rng.uniform(0.3, 1.0, len(corr)), rng.integers(0, 2, len(corr)), rng.normal(0, 1, len(corr)),
                     np.cos(turn), np.sin(turn)], 1).astype(np.float32)  # fmt: skip  # ratio, mutual, frame change
    return corr, side


def _torch64_outputs(model, corr, side):
    """Every (logits, E) of ``model`` run in float64 on a copy."""
    import copy

    m64 = copy.deepcopy(model).double()
    with torch.inference_mode():
        side_t = None if side is None else torch.from_numpy(side).double()[None]
        side_t = None if side is None else torch.from_numpy(side).double()[None]
        out = m64(torch.from_numpy(corr).double()[None], side_t)
    return [(lt[0].numpy(), Et[0].numpy()) for lt, Et in out["outputs"]]


def _same_E(E1, E2, atol):
    s = np.sign(np.sum(E1 * E2)) or 1.0  # the eigenvector's sign is arbitrary
    return np.allclose(E1, s * E2, atol=atol)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"side_info": "ratio+mutual"},
        {"side_info": "ratio+mutual+frame"},
        {"ha_conv": "literal", "global_pool": "max", "att_sigmoid": False, "side_info": "ratio"},
        {"residual_clamp": 0.5, "stages": 3, "oa_filters": 2},  # (0 = unclamped is chaotic by design)
    ],
)
def test_numpy_forward_matches_torch_for_every_decision(tmp_path, overrides):
    torch.manual_seed(1)
    model = _randomise_batch_norm(build_model("tiny", **overrides), seed=2)
    path = save_model(model, tmp_path / "w.safetensors")
    net = load_numpy_model(path, dtype=np.float64)
    corr, side = _scene_input(3)
    s = model.config.side_channels
    ref = _torch64_outputs(model, corr, side[:, :s] if s else None)
    got = net.forward(corr.astype(np.float64), side[:, :s] if s else None)
    assert len(got) == len(ref) == model.config.stages + 1
    for (lt, Et), (ln, En) in zip(ref, got):
        np.testing.assert_allclose(ln, lt, atol=1e-4)  # eigh differences amplified by the stages
        assert _same_E(Et, En, 1e-6)


def test_bundled_checkpoint_same_logits_and_E_as_torch():
    path = bundled_weights_path()
    model, net = load_model(path), load_numpy_model(path)
    assert net.config == model.config
    for seed in range(3):
        corr, side = _scene_input(seed, 300, 700)
        l64, E64 = _torch64_outputs(model, corr, side[:, : model.config.side_channels])[-1]
        ln, En = net.score(corr, side)
        assert ln.dtype == np.float64 and En.shape == (3, 3)
        # the float32 forward against a float64 reference: rounding, amplified by the stages
        # (at worst over 3 x 1000 logits: v5 1.2e-4, v4 2.4e-4, v3 under 1e-4)
        np.testing.assert_allclose(ln, l64, atol=5e-4)
        assert _same_E(E64, En, 1e-5)
        # torch's float32 forward rounds differently and, for v5, further from the reference
        # (1.4e-3 at worst; v4 4.9e-4), so each is held to float64 first
        lt, Et = model.score(corr, side)
        np.testing.assert_allclose(lt, l64, atol=3e-3)
        np.testing.assert_allclose(ln, lt, atol=2e-3)
        assert _same_E(Et, En, 1e-5)


def test_numpy_and_torch_backends_give_the_same_match(example_dir):
    from llha_cli.pipeline import Matcher

    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    r_np = Matcher(backend="numpy").match(a, b, K)
    r_t = Matcher(backend="torch").match(a, b, K)
    assert r_np.settings["backend"] == "numpy" and r_t.settings["backend"] == "torch"
    np.testing.assert_array_equal(r_np.matches, r_t.matches)
    np.testing.assert_allclose(r_np.scores, r_t.scores, atol=1e-3)  # float32 rounding, see the module doc
    # a logit within 1e-4 of the threshold could flip a kept match; none does on this pair
    np.testing.assert_array_equal(r_np.network_inliers, r_t.network_inliers)
    np.testing.assert_array_equal(r_np.inliers, r_t.inliers)
    np.testing.assert_allclose(r_np.R, r_t.R, atol=1e-9)


def test_score_checks_its_inputs():
    net = load_numpy_model()
    corr, side = _scene_input(0)
    with pytest.raises(ValueError, match="M x 4"):
        net.score(corr[:, :3], side)
    with pytest.raises(ValueError, match="side information"):
        net.score(corr, None)


def test_checkpoint_that_does_not_fit_its_config_is_rejected(tmp_path):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    torch.manual_seed(0)
    good = save_model(build_model("tiny"), tmp_path / "good.safetensors")
    with safe_open(str(good), framework="numpy") as f:
        meta = f.metadata()
    tensors = load_file(str(good))
    cases = {
        "missing": {k: v for k, v in tensors.items() if k != "head.weight"},
        "unexpected": {**tensors, "extra.weight": np.zeros(3, np.float32)},
        "shape": {**tensors, "head.weight": np.zeros((1, 7, 1, 1), np.float32)},
    }
    for what, t in cases.items():
        p = tmp_path / f"{what}.safetensors"
        save_file(t, str(p), metadata=meta)
        with pytest.raises(CheckpointError) as e:
            load_numpy_model(p)
        assert str(p) in str(e.value) and what in str(e.value) and "\n" not in str(e.value)


def test_tensors_are_float32_copies():
    net = NumpyLLHANet(build_model("tiny").config, {k: v.numpy() for k, v in build_model("tiny").state_dict().items()})
    assert all(v.dtype == np.float32 for v in net._t.values())


def test_the_eight_point_dtype_is_honoured(tmp_path):
    """The numpy forward reads ``eight_point_dtype``: float32 changes E (and nothing before it).
    (Not in the parity test above: a float32 eigh of random weights is too ill-conditioned
    for numpy and torch to agree beyond the first stage.)"""
    torch.manual_seed(1)
    model = _randomise_batch_norm(build_model("tiny"), seed=2)
    corr, _ = _scene_input(4)
    outs = {}
    for dtype in ("float64", "float32"):
        m = build_model("tiny", eight_point_dtype=dtype)
        m.load_state_dict(model.state_dict())
        path = save_model(m.eval(), tmp_path / f"{dtype}.safetensors")
        outs[dtype] = load_numpy_model(path, dtype=np.float64).forward(corr.astype(np.float64), None)
    (l64, E64), (l32, E32) = outs["float64"][0], outs["float32"][0]
    np.testing.assert_array_equal(l64, l32)  # the first stage's logits come before any eight-point
    assert not np.array_equal(E64, E32) and _same_E(E64, E32, 1e-4)
