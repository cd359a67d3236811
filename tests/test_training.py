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
    return TrainConfig(
        recipe="test",
        profile="tiny",
        model_overrides=(("side_info", "ratio+mutual"),),
        iterations=iterations,
        batch_size=2,
        max_matches=128,
        essential_start=2,
        validate_every=2,
        threads=1,
    )


def test_resumed_run_equals_uninterrupted_run(records, tmp_path):
    def flat(model):
        return {"select": 0.0}  # never improves: best stays at the first validation

    train(cfg(4), records, tmp_path / "a", validate=flat)
    train(cfg(2), records, tmp_path / "b", validate=flat)  # "killed" after 2 iterations
    resumed = train(cfg(4), records, tmp_path / "b", validate=flat)
    a = load_model(tmp_path / "a" / "last.safetensors").state_dict()
    b = load_model(tmp_path / "b" / "last.safetensors").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = read_metadata(resumed)
    assert meta["recipe"] == "test" and json.loads(meta["iterations"]) == 2
    assert json.loads(read_metadata(tmp_path / "b" / "last.safetensors")["iterations"]) == 4
    log = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [x["it"] for x in log if "validation" in x] == [2, 4]


def test_best_checkpoint_follows_the_selection_metric(records, tmp_path):
    scores = iter([1.0, 3.0, 2.0])
    best = train(cfg(6), records, tmp_path / "c", validate=lambda m: {"select": next(scores)})
    assert json.loads(read_metadata(best)["iterations"]) == 4


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"label_rule": "x"}, "label_rule='x'"),
        ({"side_info": "x"}, "side_info='x'"),
        ({"recipe": "gpu"}, None),
        ({"iterations": 0}, "iterations=0"),
        ({"lr_decay_at": 1.5}, "lr_decay_at=1.5"),
        ({"candidates": "x"}, "candidates='x'"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_recipe_options_are_checked_before_training(changes, needle):
    from llha_cli.training import recipe_config

    with pytest.raises(ValueError, match=needle or "unknown recipe"):
        if "recipe" in changes:
            recipe_config(changes["recipe"])
        else:
            recipe_config("cpu", **changes)


def test_cli_rejects_bad_training_options_in_one_line(run_cli, tmp_path):
    from llha_cli.data.records import save_shard

    save_shard([generate_pair(np.random.default_rng(1))], tmp_path / "shard_00000.npz")
    for extra, needle in (
        (["--side-info", "x"], "side_info='x'"),
        (["--candidates", "x"], "candidates='x'"),
        (["--label-rule", "x"], "label_rule='x'"),
        (["--mix", "x"], "--mix"),
        (["--hard-pair-power", "-1"], "--hard-pair-power"),
        (["--iterations", "0"], "iterations=0"),
        (["--batch-size", "0"], "batch_size=0"),
        (["--out", str(tmp_path / "shard_00000.npz")], "shard_00000.npz: exists and is not a folder"),
        (["--out", str(tmp_path / "shard_00000.npz" / "run")], "(" + str(tmp_path / "shard_00000.npz") + " is a file)"),
        (["--profile", "x"], "--profile"),
        (["--teacher", str(tmp_path / "none.safetensors"), "--distill-weight", "1"], "--teacher"),
        (["--distill-weight", "1"], "--teacher and --distill-weight"),
    ):
        out = run_cli("train", "--data", tmp_path, "--out", tmp_path / "run", *extra)
        assert out.returncode == 2 and needle in out.stderr and "Traceback" not in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1


def test_cli_refuses_data_without_the_side_channels_the_model_reads(run_cli, tmp_path):
    from llha_cli.data.records import save_shard

    save_shard([generate_pair(np.random.default_rng(1))], tmp_path / "shard_00000.npz")  # ratio, mutual only
    out = run_cli("train", "--data", tmp_path, "--out", tmp_path / "run", "--side-info", "ratio+mutual+frame")
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert f"{tmp_path}: its records carry 2 side channels and the model reads 5" in out.stderr


def test_a_distilled_run_records_its_teacher(records, tmp_path):
    teacher = train(cfg(2), records, tmp_path / "teacher")
    student_cfg = TrainConfig(**{**cfg(2).__dict__, "distill_weight": 1.0})
    best = train(student_cfg, records, tmp_path / "student", teacher=teacher)
    meta = read_metadata(best)
    assert str(teacher) in meta["teacher"] and "sha256" in meta["teacher"]
    assert json.loads(meta["train_config"])["distill_weight"] == 1.0


def test_a_run_grows_its_init_into_more_stages_and_says_so(records, tmp_path):
    shallow = train(cfg(2), records, tmp_path / "shallow")
    deep_cfg = TrainConfig(**{**cfg(2).__dict__, "model_overrides": cfg(2).model_overrides + (("stages", 3),)})
    best = train(deep_cfg, records, tmp_path / "deep", init=shallow)
    assert load_model(best).config.stages == 3
    assert "grown: stages 2 -> 3" in read_metadata(best)["init"]
    wrong = TrainConfig(**{**cfg(2).__dict__, "model_overrides": (("side_info", "ratio"),)})
    with pytest.raises(ValueError, match="shallower than it"):  # fewer side channels: nothing to read them from
        train(wrong, records, tmp_path / "wrong", init=shallow)


def test_training_on_a_candidate_rule_sees_only_its_matches(records, tmp_path, monkeypatch):
    from llha_cli.defaults import CANDIDATE_RATIO
    from llha_cli.training import loop

    seen = []
    real_make_batch = loop.make_batch

    def spy(recs, idx, cfg, rng):
        seen.extend(recs[i] for i in idx)
        return real_make_batch(recs, idx, cfg, rng)

    monkeypatch.setattr(loop, "make_batch", spy)
    train(TrainConfig(**{**cfg(2).__dict__, "candidates": "mutual-or-ratio"}), records, tmp_path / "cand")
    assert seen
    for rec in seen:
        assert ((rec.side[:, 0] < CANDIDATE_RATIO) | (rec.side[:, 1] > 0.5)).all()
    kept = sum(len(r.candidates("mutual-or-ratio")) for r in records)
    assert 0 < kept < sum(len(r) for r in records)  # the synthetic pairs hold matches of both kinds


def test_pairs_with_too_few_candidates_are_left_out_and_the_weights_follow(records):
    from llha_cli.defaults import MIN_MATCHES
    from llha_cli.training import restrict_to_candidates

    few = records[0].subset(np.arange(len(records[0])) < MIN_MATCHES - 1)
    kept, w = restrict_to_candidates([few, *records[1:3]], "mutual-or-ratio", np.array([0.5, 0.25, 0.25]))
    assert len(kept) == 2 and all(len(r) >= MIN_MATCHES for r in kept)
    np.testing.assert_allclose(w, [0.5, 0.5])
    with pytest.raises(ValueError, match="candidate rule"):
        restrict_to_candidates([few], "mutual-or-ratio")


def test_hard_pair_weights_draw_low_inlier_pairs_more_often():
    from llha_cli.training import hard_pair_weights

    fractions = np.array([0.0, 0.04, 0.16, 0.64])
    assert hard_pair_weights(fractions, 0.0) is None
    w = hard_pair_weights(fractions, 0.5)
    assert w.sum() == pytest.approx(1.0) and np.all(np.diff(w) < 0)
    assert w[1] / w[2] == pytest.approx(2.0) and w[0] / w[1] == pytest.approx(2.0)  # 0 counts as the 0.01 floor
    base = np.array([0.1, 0.1, 0.4, 0.4])
    np.testing.assert_allclose(hard_pair_weights(np.full(4, 0.2), 1.0, base), base)  # same fraction: the mix stays
    with pytest.raises(ValueError, match="power"):
        hard_pair_weights(fractions, -0.5)


@pytest.mark.parametrize("roll", [True, False])
def test_the_roll_augmentation_moves_the_coordinates_only_when_on(records, roll):
    import dataclasses

    from llha_cli.training.loop import make_batch

    c = dataclasses.replace(cfg(1), rotate_in_plane=roll)
    idx = np.array([0, 1])
    batch = make_batch(records, idx, c, np.random.default_rng(0))
    n = batch["corr"].shape[1]
    sel = np.sort(np.random.default_rng(0).choice(len(records[0]), n, replace=False))
    same = np.allclose(batch["corr"][0].numpy(), records[0].corr[sel].astype(np.float32))
    assert same != roll
