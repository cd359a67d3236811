import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from llha_cli.checkpoint import CheckpointError, file_sha256, load_model, load_state, save_model  # noqa: E402
from llha_cli.model import build_model  # noqa: E402
from llha_cli.training.averaging import average_checkpoints, average_state_dicts  # noqa: E402


def _tiny(tmp_path, seed, name, **overrides):
    torch.manual_seed(seed)
    model = build_model("tiny", side_info="ratio", **overrides).eval()
    return model, save_model(model, tmp_path / name, recipe=f"unit-run-{name[0]}", iterations=10 * seed)


def test_average_state_dicts_is_the_elementwise_mean():
    a = {"w": np.array([1.0, 2.0], np.float32), "n": np.array(3, np.int64)}
    b = {"w": np.array([3.0, 5.0], np.float32), "n": np.array(6, np.int64)}
    out = average_state_dicts([a, b])
    np.testing.assert_array_equal(out["w"], np.array([2.0, 3.5], np.float32))
    assert out["w"].dtype == np.float32
    assert out["n"].dtype == np.int64 and int(out["n"]) == 4  # rint(4.5) rounds to even


@pytest.mark.parametrize(
    "other, word",
    [
        ({"w": np.zeros(2, np.float32), "x": np.zeros(1, np.float32)}, "x"),
        ({"w": np.zeros(3, np.float32)}, "float32[3]"),
        ({"w": np.zeros(2, np.float64)}, "float64[2]"),
    ],
)
def test_average_state_dicts_names_the_tensor_that_differs(other, word):
    with pytest.raises(ValueError, match=word.replace("[", r"\[")):
        average_state_dicts([{"w": np.zeros(2, np.float32)}, other])


def test_averaged_checkpoint_loads_with_the_mean_weights_and_its_lineage(tmp_path):
    model_a, path_a = _tiny(tmp_path, 1, "a.safetensors")
    model_b, path_b = _tiny(tmp_path, 2, "b.safetensors")
    out = average_checkpoints([path_a, path_b], tmp_path / "soup" / "avg.safetensors")
    soup = load_model(out)
    for key, value in soup.state_dict().items():
        a, b = model_a.state_dict()[key], model_b.state_dict()[key]
        if value.dtype.is_floating_point:
            torch.testing.assert_close(value, ((a.double() + b.double()) / 2).to(value.dtype), rtol=0, atol=0)
    _, _, _, meta = load_state(out)
    assert meta["recipe"] == "unit-run-soup"  # the ingredients' common recipe prefix
    lineage = json.loads(meta["averaged"])
    assert [item["sha256"] for item in lineage] == [file_sha256(path_a), file_sha256(path_b)]
    assert [item["iterations"] for item in lineage] == ["10", "20"]
    assert not list((tmp_path / "soup").glob("*.tmp"))


def test_averaging_copies_of_one_checkpoint_gives_its_logits(tmp_path):
    model, path = _tiny(tmp_path, 3, "a.safetensors")
    out = average_checkpoints([path, path, path], tmp_path / "avg.safetensors", recipe="same")
    corr, side = torch.randn(1, 64, 4), torch.rand(1, 64, 1)
    with torch.no_grad():
        soup_logits, logits = load_model(out)(corr, side)["logits"], model(corr, side)["logits"]
    torch.testing.assert_close(soup_logits, logits, rtol=0, atol=1e-6)


def test_different_networks_or_a_single_checkpoint_are_refused(tmp_path):
    _, path_a = _tiny(tmp_path, 1, "a.safetensors")
    _, path_c = _tiny(tmp_path, 1, "c.safetensors", channels=48)
    with pytest.raises(CheckpointError, match="c.safetensors: a different network"):
        average_checkpoints([path_a, path_c], tmp_path / "avg.safetensors")
    with pytest.raises(CheckpointError, match="at least two"):
        average_checkpoints([path_a], tmp_path / "avg.safetensors")
    assert not (tmp_path / "avg.safetensors").exists()
