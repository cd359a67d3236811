import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from llha_cli.model import build_model  # noqa: E402
from llha_cli.training.grow import can_grow, describe_growth, grow_model, growth_problem  # noqa: E402


def _trained_like(profile: str = "tiny", **overrides):
    """A model whose batch norms and scalars are not at their initial values, as a trained one."""
    torch.manual_seed(3)
    model = build_model(profile, **overrides)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if name.endswith("running_var"):
                t.uniform_(0.5, 2.0)
            elif name.endswith("running_mean") or name.endswith("bias") or name.endswith(".a1"):
                t.uniform_(-0.3, 0.3)
    return model.eval()


def _inputs(n: int = 300, batch: int = 2):
    g = torch.Generator().manual_seed(1)
    return torch.rand(batch, n, 4, generator=g) * 2 - 1, torch.rand(batch, n, 2, generator=g)


@pytest.mark.parametrize(
    "growth",
    [
        {"stages": 3},
        {"piha_before_pool": 2, "piha_after_pool": 3, "integration_piha": 2},
        {"stages": 4, "piha_after_pool": 2},
    ],
)
def test_grown_network_computes_what_the_checkpoint_does(growth):
    source = _trained_like("tiny", side_info="ratio+mutual")
    grown = grow_model(source, dataclasses.replace(source.config, **growth)).eval()
    corr, side = _inputs()
    with torch.no_grad():
        a, b = source(corr, side), grown(corr, side)
    assert torch.equal(a["logits"], b["logits"])
    assert torch.equal(a["E"], b["E"])
    assert len(b["outputs"]) == grown.config.stages + 1
    with torch.no_grad():  # train mode (batch statistics) too: training starts from the same function
        source.train(), grown.train()
        assert torch.equal(source(corr, side)["logits"], grown(corr, side)["logits"])


def test_grown_network_learns_in_its_added_blocks():
    source = _trained_like("tiny")
    grown = grow_model(source, dataclasses.replace(source.config, stages=3, piha_after_pool=2)).train()
    corr, _ = _inputs()
    out = grown(corr)
    loss = sum(logits.square().mean() for logits, _ in out["outputs"])
    loss.backward()
    added = {
        "stage": grown.stages[2].head.weight.grad,
        "integration columns": grown.integrate_in.down.conv.weight.grad[:, 2 * grown.config.channels :],
        "zeroed branch": grown.stages[0].post[1].up.bn.weight.grad,
    }
    for what, grad in added.items():
        assert grad is not None and float(grad.abs().sum()) > 0, what


def test_numpy_forward_reads_a_grown_checkpoint(tmp_path):
    from llha_cli.checkpoint import load_numpy_model, save_model

    source = _trained_like("tiny", side_info="ratio+mutual")
    grown = grow_model(source, dataclasses.replace(source.config, stages=3)).eval()
    save_model(source, tmp_path / "source.safetensors")
    save_model(grown, tmp_path / "grown.safetensors")
    corr, side = _inputs(batch=1)
    corr, side = corr[0].double().numpy(), side[0].double().numpy()
    want, E_want = load_numpy_model(tmp_path / "source.safetensors").score(corr, side)
    logits, E = load_numpy_model(tmp_path / "grown.safetensors").score(corr, side)
    assert np.abs(logits - want).max() < 1e-6
    assert np.abs(E - E_want).max() < 1e-6


@pytest.mark.parametrize("stages,side_info", [(2, "ratio+mutual+frame"), (3, "ratio+mutual+frame"),
                                              (2, "ratio+mutual+frame+prior")])  # fmt: skip
def test_added_side_channels_start_unread(stages, side_info):
    # ratio + mutual -> + the keypoint frame change (0.18), + the prior pose (0.24): the new inputs
    # reach every stage's input conv through zero weights, so the function is v4's whatever they say
    source = _trained_like("tiny", side_info="ratio+mutual")
    target = dataclasses.replace(source.config, side_info=side_info, stages=stages)
    assert can_grow(source.config, target) and f"side_info ratio+mutual -> {side_info}" in describe_growth(
        source.config, target
    )
    grown = grow_model(source, target).eval()
    corr, side = _inputs()
    frames = torch.randn(*side.shape[:2], target.side_channels - 2, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        a, b = source(corr, side), grown(corr, torch.cat([side, frames], 2))
    assert torch.allclose(a["logits"], b["logits"], atol=1e-5) and torch.allclose(a["E"], b["E"], atol=1e-6)
    out = grown.train()(corr, torch.cat([side, frames], 2))
    out["logits"].square().mean().backward()
    assert float(grown.stages[0].conv_in.weight.grad[:, 6:].abs().sum()) > 0  # the new channels learn
    assert "shallower" in growth_problem(target, source.config)  # side channels are not taken away


def test_only_depth_and_side_channels_may_grow():
    cfg = build_model("tiny").config
    assert can_grow(cfg, dataclasses.replace(cfg, stages=3))
    assert not can_grow(cfg, cfg)
    assert not can_grow(cfg, dataclasses.replace(cfg, stages=3, channels=64))
    assert not can_grow(dataclasses.replace(cfg, stages=3), cfg)
    assert "channels 32 -> 64" in growth_problem(cfg, dataclasses.replace(cfg, channels=64))
    assert "shallower" in growth_problem(dataclasses.replace(cfg, stages=3), cfg)
    # no stage to copy a new one from (a first stage reads other inputs), no PIHA output before the pooling
    assert "at least 2 stages" in growth_problem(dataclasses.replace(cfg, stages=1), cfg)
    no_pre = dataclasses.replace(cfg, piha_before_pool=0)
    assert "before the pooling" in growth_problem(no_pre, dataclasses.replace(no_pre, piha_before_pool=1))
    assert can_grow(dataclasses.replace(cfg, piha_after_pool=0, integration_piha=0), cfg)
    with pytest.raises(ValueError, match="cannot grow"):
        grow_model(build_model("tiny"), dataclasses.replace(cfg, channels=64))


def test_cli_init_that_cannot_start_the_model_fails_before_loading_data(run_cli, tmp_path, test_weights):
    (tmp_path / "data").mkdir()  # empty: loading it would fail, the --init check comes first
    r = run_cli("train", "--data", tmp_path / "data", "--out", tmp_path / "run", "--init", test_weights,
                "--profile", "cpu")  # fmt: skip
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "cannot start from it" in r.stderr and "channels 32 -> 64" in r.stderr
