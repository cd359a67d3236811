import json
import re

import pytest
import torch
from safetensors.torch import save_file

from llha_cli.checkpoint import CheckpointError, file_sha256, load_model, read_metadata, save_model
from llha_cli.model import build_model


@pytest.fixture()
def tiny_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = build_model("tiny", side_info="ratio").eval()
    path = save_model(model, tmp_path / "tiny.safetensors", recipe="unit-test", iterations=3)
    return model, path


def test_round_trip_gives_identical_logits(tiny_checkpoint):
    model, path = tiny_checkpoint
    loaded = load_model(path)
    assert loaded.config == model.config
    corr, side = torch.rand(1, 200, 4), torch.rand(1, 200, 1)
    with torch.no_grad():
        assert torch.equal(model(corr, side)["logits"], loaded(corr, side)["logits"])
    meta = read_metadata(path)
    assert meta["recipe"] == "unit-test" and meta["llha_format"] == "1" and json.loads(meta["iterations"]) == 3


def test_file_is_pure_safetensors(tiny_checkpoint):
    _, path = tiny_checkpoint
    head = path.read_bytes()[:16]
    assert not head.startswith(b"\x80")  # not a pickle
    n = int.from_bytes(head[:8], "little")
    header = json.loads(path.read_bytes()[8 : 8 + n])
    assert "__metadata__" in header


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="not found") as e:
        load_model(tmp_path / "nope.safetensors")
    assert "nope.safetensors" in str(e.value)


def test_truncated_file(tiny_checkpoint, tmp_path):
    _, path = tiny_checkpoint
    bad = tmp_path / "truncated.safetensors"
    bad.write_bytes(path.read_bytes()[:-1000])
    with pytest.raises(CheckpointError, match="truncated.safetensors"):
        load_model(bad)


def test_not_safetensors(tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x80\x04garbage that is not a safetensors header")
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_model(bad)


def test_safetensors_without_llha_metadata(tmp_path):
    p = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(p))
    with pytest.raises(CheckpointError, match="without llha metadata"):
        load_model(p)


def test_tensors_that_do_not_match_the_config(tiny_checkpoint, tmp_path):
    model, _ = tiny_checkpoint
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    cfg = json.dumps({**model.config.to_dict(), "channels": 64, "bottleneck": 32})
    p = tmp_path / "mismatch.safetensors"
    save_file(state, str(p), metadata={"llha_format": "1", "config": cfg, "recipe": "x"})
    with pytest.raises(CheckpointError, match="mismatch.safetensors: tensor .* shape"):
        load_model(p)
    state.pop(next(iter(state)))
    save_file(state, str(p), metadata={"llha_format": "1", "config": model.config.to_dict().__repr__(), "recipe": "x"})
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_model(p)


def test_missing_and_unexpected_tensors_are_named(tiny_checkpoint, tmp_path):
    model, _ = tiny_checkpoint
    meta = {"llha_format": "1", "config": json.dumps(model.config.to_dict()), "recipe": "x"}
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    first = next(iter(state))
    p = tmp_path / "partial.safetensors"
    save_file({k: v for k, v in state.items() if k != first}, str(p), metadata=meta)
    with pytest.raises(CheckpointError, match=rf"partial.safetensors: .*1 missing \(e.g. {first}\), 0 unexpected"):
        load_model(p)
    save_file({**state, "extra.weight": torch.zeros(3)}, str(p), metadata=meta)
    with pytest.raises(CheckpointError, match=r"0 missing, 1 unexpected \(e.g. extra.weight\)"):
        load_model(p)


def test_bundled_checkpoint_is_package_data():
    from llha_cli.checkpoint import DEFAULT_WEIGHTS_NAME, bundled_weights_path

    path = bundled_weights_path()
    assert path.name == DEFAULT_WEIGHTS_NAME and path.is_file()
    assert read_metadata(path)["llha_format"] == "1"


def test_info_cli_reports_sha_and_parameters(tiny_checkpoint, run_cli):
    _, path = tiny_checkpoint
    out = run_cli("info", "--weights", path, "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["sha256"] == file_sha256(path)
    assert d["parameters"] == sum(p.numel() for p in build_model("tiny", side_info="ratio").parameters())
    assert d["config"]["side_info"] == "ratio"


def test_info_cli_bad_weights_is_one_line_error(tmp_path, run_cli):
    bad = tmp_path / "bad.safetensors"
    bad.write_text("hello")
    out = run_cli("info", "--weights", bad)
    assert out.returncode == 2
    assert "bad.safetensors" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_info_cli_paper_profile(run_cli):
    out = run_cli("info", "--profile", "paper", "--json")
    assert out.returncode == 0 and json.loads(out.stdout)["parameters"] == 3_944_786


def test_a_checkpoint_with_0_3_tensor_names_loads_the_same(tmp_path, test_weights):
    """llha <= 0.3 named LLHA-Net's layers by position (pcn1.0.weight); such files load,
    renamed, into the same network."""
    import re

    import numpy as np
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    from llha_cli.checkpoint import load_numpy_model, upgrade_state_keys

    tensors = load_file(str(test_weights))
    with safe_open(str(test_weights), "np") as f:
        meta = f.metadata()
    inverse = {}  # 0.4 name -> a 0.3 name, by trying the rules on every plausible old spelling
    for key in tensors:
        old = key
        for new_part, old_part in ((".conv.squeeze.", ".0.0."), (".conv.expand.", ".0.3."), (".conv.bn.", ".0.1.")):
            old = old.replace(new_part, old_part) if re.search(r"\.conv_[gs]" + re.escape(new_part), old) else old
        old = re.sub(r"\.conv_([gs])\.bn\.", r".conv_\1.1.", old)
        old = re.sub(r"\.(pcn[1-4]|down|up)\.conv\.", r".\1.0.", old)
        old = re.sub(r"\.(pcn[1-4]|down|up)\.bn\.", r".\1.2.", old)
        old = re.sub(r"\.(head|conv1|conv3)\.bn\.", r".\1.1.", old)
        old = re.sub(r"\.(head|conv1|conv3)\.conv\.", r".\1.3.", old)
        old = re.sub(r"\.conv2\.bn\.", r".conv2.0.", old)
        old = re.sub(r"\.conv2\.conv\.", r".conv2.2.", old)
        inverse[key] = old
    assert len(set(inverse.values())) == len(inverse) and any(".pcn1.0." in v for v in inverse.values())
    legacy = tmp_path / "v03.safetensors"
    save_file({inverse[k]: v for k, v in tensors.items()}, str(legacy), metadata=meta)
    assert upgrade_state_keys({inverse[k]: v for k, v in tensors.items()}).keys() == tensors.keys()
    rng = np.random.default_rng(0)
    corr, side = rng.uniform(-0.5, 0.5, (80, 4)), rng.uniform(0, 1, (80, 2))
    a, b = load_numpy_model(test_weights), load_numpy_model(legacy)
    np.testing.assert_array_equal(a.score(corr, side)[0], b.score(corr, side)[0])


def test_a_checkpoint_with_a_nan_weight_is_refused_by_name(tiny_checkpoint, tmp_path):
    import numpy as np

    from llha_cli.checkpoint import load_numpy_model, load_state, save_state

    _, config, tensors, _ = load_state(tiny_checkpoint[1])
    name = sorted(k for k, v in tensors.items() if np.issubdtype(v.dtype, np.floating))[3]
    tensors = {k: v.copy() for k, v in tensors.items()}
    tensors[name].flat[0] = np.nan
    bad = save_state(tensors, config, tmp_path / "nan.safetensors")
    with pytest.raises(
        CheckpointError, match=r"1 tensor\(s\) hold NaN or infinite values \(e.g. " + re.escape(name) + r"\)"
    ):
        load_numpy_model(bad)
