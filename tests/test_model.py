import dataclasses

import pytest
import torch

from llha_cli.defaults import PROFILE_NAMES
from llha_cli.model import HA, LLF, PROFILES, LLHAConfig, build_model, count_parameters


def test_block_parameter_counts_match_spec():
    assert count_parameters(LLF(64)) == 6_784


def test_paper_profile_parameter_count():
    n = count_parameters(build_model("paper"))
    assert abs(n - 3.94e6) <= 0.1e6
    assert n == 3_944_786  # stated in the README


def test_cpu_and_wide_profile_parameter_counts():
    assert count_parameters(build_model("cpu")) == 170_323  # the README's profile table
    assert count_parameters(build_model("wide")) == 566_739


def test_ha_attention_scalars_start_at_one():
    ha = HA(64, LLHAConfig())
    assert ha.a1.item() == 1.0 and ha.a2.item() == 1.0


@pytest.mark.parametrize("profile", ["tiny", "cpu"])
def test_forward_shapes_and_four_outputs(profile):
    model = build_model(profile).eval()
    cfg = model.config
    corr = torch.rand(2, 300, 4) * 2 - 1
    side = torch.rand(2, 300, cfg.side_channels)
    with torch.no_grad():
        out = model(corr, side if cfg.side_channels else None)
    assert out["logits"].shape == (2, 300)
    assert out["E"].shape == (2, 3, 3)
    assert len(out["outputs"]) == cfg.stages + 1
    assert torch.allclose(out["E"].flatten(1).norm(dim=1), torch.ones(2), atol=1e-4)


def test_permutation_equivariance_in_eval_mode():
    # float64: at random init the smallest eigenvalues of the eight-point system nearly
    # coincide, so float32 rounding (sum order) alone can flip the eigenvector.
    torch.manual_seed(0)
    model = build_model("tiny", side_info="ratio+mutual").eval().double()
    corr = torch.rand(1, 400, 4, dtype=torch.float64) * 2 - 1
    side = torch.rand(1, 400, 2, dtype=torch.float64)
    perm = torch.randperm(400)
    with torch.no_grad():
        a = model(corr, side)
        b = model(corr[:, perm], side[:, perm])
    assert torch.allclose(a["logits"][0, perm], b["logits"][0], atol=1e-8)
    for (la, _), (lb, _) in zip(a["outputs"], b["outputs"]):
        assert torch.allclose(la[0, perm], lb[0], atol=1e-8)
    Ea, Eb = a["E"][0], b["E"][0]
    sign = torch.sign((Ea * Eb).sum())
    assert torch.allclose(Ea, sign * Eb, atol=1e-8)


@pytest.mark.parametrize("field, other", [("att_sigmoid", False), ("global_pool", "max")])
def test_forward_decisions_change_the_output_with_the_same_weights(field, other):
    torch.manual_seed(0)
    a = build_model("tiny").eval()
    b = build_model("tiny", **{field: other}).eval()
    b.load_state_dict(a.state_dict())  # same parameters: only the decision differs
    corr = torch.rand(1, 64, 4) * 2 - 1
    with torch.no_grad():
        la, lb = a(corr)["logits"], b(corr)["logits"]
    assert torch.isfinite(lb).all()
    assert (la - lb).abs().max() > 1e-4


@pytest.mark.parametrize("side_info, channels", [("none", 0), ("ratio", 1), ("ratio+mutual", 2)])
def test_side_information_decision_sets_the_input_channels(side_info, channels):
    model = build_model("tiny", side_info=side_info).eval()
    assert model.config.side_channels == channels
    assert model.stages[0].conv_in.in_channels == 4 + channels
    with torch.no_grad():
        out = model(torch.rand(1, 64, 4), torch.rand(1, 64, channels) if channels else None)
    assert torch.isfinite(out["logits"]).all()


def test_config_values_are_checked_at_construction():
    for bad in (
        {"ha_conv": "wide"},
        {"global_pool": "median"},
        {"side_info": "x"},
        {"eight_point_dtype": "f16"},
        {"channels": 0},
        {"bottleneck": 30},
        {"residual_clamp": -1.0},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LLHAConfig(**bad)


def test_profile_names_match_the_profiles():
    assert tuple(PROFILES) == PROFILE_NAMES


def test_literal_ha_conv_changes_parameter_count():
    """The spec's literal C -> C attention conv against the squeezed C -> C/16 -> C one, in
    every HA (two attention convs each): the parameter counts differ by exactly that."""
    squeezed = build_model("tiny")
    a = count_parameters(squeezed)
    b = count_parameters(build_model("tiny", ha_conv="literal"))
    widths = [m.conv_g.bn.num_features for m in squeezed.modules() if hasattr(m, "conv_g")]
    squeeze = squeezed.config.ha_squeeze
    expected = 0
    for c in widths:
        mid = max(c // squeeze, 1)
        literal, squeezed_conv = c * c + c, (c * mid + mid) + 2 * mid + (mid * c + c)  # convs, their biases, BN
        expected += 2 * (literal - squeezed_conv)
    assert widths and b - a == expected


def test_missing_side_information_is_an_error():
    model = build_model("tiny", side_info="ratio+mutual")
    with pytest.raises(ValueError, match="side information"):
        model(torch.rand(1, 32, 4))
    with pytest.raises(ValueError, match="B x N x 4"):
        model(torch.rand(1, 32, 3))


def test_unknown_profile_and_field():
    with pytest.raises(ValueError, match="unknown profile"):
        build_model("huge")
    with pytest.raises(ValueError, match="unknown config fields"):
        LLHAConfig.from_dict({**dataclasses.asdict(PROFILES["tiny"]), "bogus": 1})
