import json
import subprocess
import sys

import numpy as np
import pytest

from llha_cli.checkpoint import CheckpointError, file_sha256, load_state, save_state
from llha_cli.config import resolve_config
from llha_cli.training.averaging import average_checkpoints, average_state_dicts, common_recipe_prefix


def _state(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"w": rng.normal(size=(3, 2)).astype(np.float32), "n": np.array(seed, np.int64)}


def _checkpoint(tmp_path, name, seed, **extra):
    config = resolve_config("tiny")
    return save_state(_state(seed), config, tmp_path / name, recipe=f"unit-run-{name[0]}", **extra)


def test_average_state_dicts_is_the_elementwise_mean():
    a = {"w": np.array([1.0, 2.0], np.float32), "n": np.array(3, np.int64)}
    b = {"w": np.array([3.0, 5.0], np.float32), "n": np.array(8, np.int64)}
    out = average_state_dicts([a, b])
    np.testing.assert_array_equal(out["w"], np.array([2.0, 3.5], np.float32))
    assert out["w"].dtype == np.float32
    assert isinstance(out["n"], np.ndarray) and out["n"].shape == () and out["n"].dtype == np.int64
    assert int(out["n"]) == 6  # 5.5 rounds half to even: 6 (floor would give 5)
    assert int(average_state_dicts([a, {**b, "n": np.array(6, np.int64)}])["n"]) == 4  # 4.5 -> 4


def test_average_state_dicts_sums_in_float64():
    values = [np.array([1e8], np.float32)] + [np.array([6.0], np.float32)] * 3
    in_float32 = values[0].copy()
    for v in values[1:]:
        in_float32 += v  # float32 spacing at 1e8 is 8: each 6 is rounded
    in_float64 = np.float32((1e8 + 18) / 4)
    assert in_float32[0] / np.float32(4) != in_float64  # the test can tell the two apart
    assert average_state_dicts([{"w": v} for v in values])["w"][0] == in_float64


@pytest.mark.parametrize(
    "other, message",
    [
        ({"w": np.zeros(2, np.float32), "x": np.zeros(1, np.float32)}, "tensor x is extra"),
        ({}, "tensor w is missing"),
        ({"w": np.zeros(3, np.float32)}, r"w is float32\[3\], not float32\[2\]"),
        ({"w": np.zeros(2, np.float64)}, r"w is float64\[2\], not float32\[2\]"),
    ],
)
def test_average_state_dicts_names_the_tensor_that_differs(other, message):
    with pytest.raises(ValueError, match=r"^state 1: " + message):
        average_state_dicts([{"w": np.zeros(2, np.float32)}, other])


def test_the_default_recipe_is_the_common_prefix_word_by_word():
    assert common_recipe_prefix(["cpu-ft-prec05-v20b", "cpu-ft-prec05-v20d"]) == "cpu-ft-prec05"
    assert common_recipe_prefix(["run-12", "run-13"]) == "run"  # not "run-1"
    assert common_recipe_prefix(["a-b", "c-b"]) == ""


def test_averaged_checkpoint_holds_the_mean_and_its_lineage(tmp_path):
    path_a = _checkpoint(tmp_path, "a.safetensors", 1, iterations=10, init="v4.safetensors (sha256 abc)")
    path_b = _checkpoint(tmp_path, "b.safetensors", 2, iterations=20)
    out = average_checkpoints([path_a, path_b], tmp_path / "soup" / "avg.safetensors")
    _, config, tensors, meta = load_state(out)
    assert config == resolve_config("tiny")
    expected = (_state(1)["w"].astype(np.float64) + _state(2)["w"]) / 2
    np.testing.assert_array_equal(tensors["w"], expected.astype(np.float32))
    assert tensors["n"].shape == () and int(tensors["n"]) == 2  # rint(1.5)
    assert meta["recipe"] == "unit-run-soup"  # the ingredients' common recipe prefix
    lineage = json.loads(meta["averaged"])
    assert [item["sha256"] for item in lineage] == [file_sha256(path_a), file_sha256(path_b)]
    assert [item["iterations"] for item in lineage] == [10, 20]
    assert [item["init"] for item in lineage] == ["v4.safetensors (sha256 abc)", None]
    assert [item["file"] for item in lineage] == [f"{tmp_path.name}/a.safetensors", f"{tmp_path.name}/b.safetensors"]


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    paths = [_checkpoint(tmp_path, "a.safetensors", 1), _checkpoint(tmp_path, "b.safetensors", 2)]
    out = tmp_path / "avg.safetensors"
    out.write_bytes(b"previous soup")
    import safetensors.numpy

    def broken_save(tensors, filename, metadata=None):
        with open(filename, "wb") as f:
            f.write(b"half a fi")
        raise OSError("disk full")

    monkeypatch.setattr(safetensors.numpy, "save_file", broken_save)
    with pytest.raises(OSError, match="disk full"):
        average_checkpoints(paths, out)
    assert out.read_bytes() == b"previous soup"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.safetensors", "avg.safetensors", "b.safetensors"]


def test_other_tensors_or_networks_are_refused_naming_the_file(tmp_path):
    path_a = _checkpoint(tmp_path, "a.safetensors", 1)
    config = resolve_config("tiny")
    doubled = {**_state(2), "w": _state(2)["w"].astype(np.float64)}
    path_d = save_state(doubled, config, tmp_path / "d.safetensors")
    with pytest.raises(CheckpointError, match=r"d\.safetensors: w is float64\[3, 2\], not float32\[3, 2\], against"):
        average_checkpoints([path_a, path_d], tmp_path / "avg.safetensors")
    path_c = save_state(_state(3), resolve_config("tiny", channels=48), tmp_path / "c.safetensors")
    with pytest.raises(CheckpointError, match=r"c\.safetensors: a different network"):
        average_checkpoints([path_a, path_c], tmp_path / "avg.safetensors")
    with pytest.raises(CheckpointError, match="at least two"):
        average_checkpoints([path_a], tmp_path / "avg.safetensors")
    assert not (tmp_path / "avg.safetensors").exists()


def test_averaging_imports_no_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "from llha_cli.training import average_checkpoints\n"
        "import llha_cli.training.averaging\n"
        "print('ok')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_averaging_copies_of_a_model_gives_its_logits(tmp_path):
    torch = pytest.importorskip("torch")
    from llha_cli.checkpoint import load_model, save_model
    from llha_cli.model import build_model

    torch.manual_seed(3)
    model = build_model("tiny", side_info="ratio").eval()
    path = save_model(model, tmp_path / "a.safetensors", recipe="same")
    out = average_checkpoints([path, path, path], tmp_path / "avg.safetensors")
    corr, side = torch.randn(1, 64, 4), torch.rand(1, 64, 1)
    with torch.no_grad():
        soup_logits, logits = load_model(out)(corr, side)["logits"], model(corr, side)["logits"]
    torch.testing.assert_close(soup_logits, logits, rtol=0, atol=1e-6)


def test_info_names_the_ingredients_of_an_average(tmp_path, run_cli):
    torch = pytest.importorskip("torch")
    from llha_cli.checkpoint import save_model
    from llha_cli.model import build_model

    paths = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        model = build_model("tiny", side_info="ratio").eval()
        paths.append(save_model(model, tmp_path / f"{seed}.safetensors", recipe=f"unit-{seed}", iterations=seed * 100))
    out = average_checkpoints(paths, tmp_path / "avg.safetensors")
    done = run_cli("info", "--weights", out)
    assert done.returncode == 0, done.stderr
    assert "mean of 2: unit-1 @100, unit-2 @200" in " ".join(done.stdout.split())
