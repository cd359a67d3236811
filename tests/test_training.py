import json

import numpy as np
import pytest
import torch

from llha_cli.checkpoint import load_model, read_metadata
from llha_cli.data.synthetic import generate_pair
from llha_cli.training import TrainConfig, train


@pytest.fixture(scope="module")
def records():
    rng = np.random.default_rng(0)
    return [generate_pair(rng) for _ in range(6)]


def cfg(iterations):
    return TrainConfig(recipe="test", profile="tiny", model_overrides=(("side_info", "ratio+mutual"),),
                       iterations=iterations, batch_size=2, max_matches=128, essential_start=2,
                       validate_every=2, threads=1)


def test_resumed_run_equals_uninterrupted_run(records, tmp_path):
    train(cfg(4), records, tmp_path / "a", validate=None)
    train(cfg(2), records, tmp_path / "b", validate=None)  # "killed" after 2 iterations
    resumed = train(cfg(4), records, tmp_path / "b", validate=None)
    a = load_model(tmp_path / "a" / "last.safetensors").state_dict()
    b = load_model(tmp_path / "b" / "last.safetensors").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = read_metadata(resumed)
    assert meta["recipe"] == "test" and json.loads(meta["iterations"]) in (2, 4)
    log = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [x["it"] for x in log if "validation" in x] == [2, 4]


def test_best_checkpoint_follows_the_selection_metric(records, tmp_path):
    scores = iter([1.0, 3.0, 2.0])
    best = train(cfg(6), records, tmp_path / "c", validate=lambda m: {"select": next(scores)})
    assert json.loads(read_metadata(best)["iterations"]) == 4
