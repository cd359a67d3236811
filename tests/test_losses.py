import math

import numpy as np
import pytest
import torch
from helpers import random_rotation

from llha_cli.data.synthetic import generate_pair
from llha_cli.geometry import essential_from_pose, virtual_correspondences
from llha_cli.model import build_model
from llha_cli.training import TrainConfig, make_batch, train_step
from llha_cli.training.losses import classification_loss, essential_loss, essential_weight, precision_loss, total_loss


def test_classification_loss_is_class_balanced():
    logits = torch.tensor([[2.0, 2.0, 2.0, -1.0]])
    labels = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    expected = 0.5 * math.log1p(math.exp(-2.0)) + 0.5 * math.log1p(math.exp(-1.0))
    assert classification_loss(logits, labels).item() == __import__("pytest").approx(expected, rel=1e-6)
    # no positives: only the negative half counts (count clamped to 1, no NaN)
    l0 = classification_loss(torch.zeros(1, 5), torch.zeros(1, 5))
    assert torch.isfinite(l0) and l0.item() == __import__("pytest").approx(0.5 * math.log(2), rel=1e-6)


def test_essential_loss_zero_at_truth_and_clamped():
    rng = np.random.default_rng(0)
    R, t = random_rotation(rng, 30), rng.normal(size=3)
    E = essential_from_pose(R, t)
    v = torch.from_numpy(virtual_correspondences(E))[None]
    at_truth = essential_loss(torch.from_numpy(E)[None].float(), v)
    assert at_truth.item() < 1e-6
    E_wrong = essential_from_pose(random_rotation(np.random.default_rng(5), 90), [0.0, 1.0, 0.3])
    wrong = essential_loss(torch.from_numpy(E_wrong)[None].float(), v)
    assert wrong.item() > 1e-3
    d_max = essential_loss(torch.from_numpy(E_wrong)[None].float(), v, clamp=1e9)
    assert wrong.item() <= 0.1 + 1e-6 < d_max.item()  # each distance clamped at 0.1


def test_alpha_schedule():
    assert essential_weight(0) == 0.0 and essential_weight(19_999) == 0.0
    assert essential_weight(20_000) == 0.1


def test_total_loss_sums_every_output():
    logits = torch.randn(2, 10)
    labels = (torch.rand(2, 10) > 0.5).float()
    E = torch.eye(3).expand(2, 3, 3)
    v = torch.rand(2, 400, 4)
    one, _ = total_loss([(logits, E)], labels, v, 0.0)
    four, _ = total_loss([(logits, E)] * 4, labels, v, 0.0)
    assert torch.allclose(four, 4 * one)
    with_ess, parts = total_loss([(logits, E)], labels, v, 0.1)
    assert with_ess > one and parts["ess"] > 0


def test_adam_steps_lower_the_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    recs = [generate_pair(rng) for _ in range(2)]
    cfg = TrainConfig(batch_size=2, max_matches=128)
    batch = make_batch(recs, np.arange(2), cfg, np.random.default_rng(1))
    model = build_model("tiny", side_info="ratio+mutual")
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the float trajectory depends on the thread count; pin it
    try:
        losses = [train_step(model, opt, batch, alpha=0.0)["loss"] for _ in range(100)]
    finally:
        torch.set_num_threads(threads)
    assert all(math.isfinite(x) for x in losses)
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])
    with_ess = train_step(model, opt, batch, alpha=0.1)
    assert math.isfinite(with_ess["loss"]) and with_ess["ess"] > 0


def test_non_finite_gradients_skip_the_step():
    model = build_model("tiny")
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in model.parameters()]
    batch = {
        "corr": torch.full((2, 32, 4), float("nan")),
        "side": torch.zeros(2, 32, 2),
        "labels": torch.ones(2, 32),
        "virtual": torch.rand(2, 400, 4),
    }
    stats = train_step(model, opt, batch, alpha=0.1)
    assert stats["skipped"]
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters()))


def test_roll_augmentation_keeps_matches_on_the_true_geometry():
    from llha_cli.geometry import essential_from_pose, symmetric_epipolar_distance
    from llha_cli.training.loop import _virtual_of, augment_roll

    rec = generate_pair(np.random.default_rng(3))
    rng = np.random.default_rng(0)
    c, v, side = augment_roll(rec.corr, _virtual_of(rec), rec.side, np.random.default_rng(0))
    np.testing.assert_array_equal(side, rec.side)  # ratio and mutual do not turn
    a1, a2 = rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)  # the same draws

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    E_new = essential_from_pose(rz(a2) @ rec.R @ rz(a1).T, rz(a2) @ rec.t)
    np.testing.assert_allclose(symmetric_epipolar_distance(c.astype(np.float64), E_new), rec.epi, rtol=1e-2, atol=1e-7)
    assert np.median(symmetric_epipolar_distance(v.astype(np.float64), E_new)) < 1e-8


def test_roll_augmentation_turns_the_frame_change_as_sift_sees_a_rolled_image():
    # image 2 is image 1 turned a quarter turn clockwise on screen: p2 = Rz(+90 deg) p1 about the
    # centre. Rolling camera 2 back by -90 deg must give the frame change of an unrolled pair:
    # the same positions and no turn, as SIFT measures on the two copies of one image
    import cv2
    from conftest import random_texture

    from llha_cli.features import detect_sift, match_nearest_neighbour, side_information
    from llha_cli.training.loop import roll_cameras

    img1 = random_texture(400, 400, seed=5)
    f1, f2 = detect_sift(img1, 800), detect_sift(cv2.rotate(img1, cv2.ROTATE_90_CLOCKWISE), 800)
    m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    side = side_information(m, f1.scale_angle, f2.scale_angle)
    centre = np.float32(199.5)
    corr = np.concatenate([f1.keypoints[m.idx1] - centre, f2.keypoints[m.idx2] - centre], 1) / 200
    c, _, rolled = roll_cameras(corr, corr.copy(), side, 0.0, -np.pi / 2)
    true = np.linalg.norm(c[:, :2] - c[:, 2:], axis=1) < 1.5 / 200
    assert true.sum() > 100
    turn = np.degrees(np.arctan2(side[true, 4], side[true, 3]))
    rolled_turn = np.degrees(np.arctan2(rolled[true, 4], rolled[true, 3]))
    assert abs(np.median(turn) - 90) < 3 and abs(np.median(rolled_turn)) < 3
    np.testing.assert_allclose(np.hypot(rolled[:, 3], rolled[:, 4]), 1, atol=1e-5)
    np.testing.assert_array_equal(rolled[:, :3], side[:, :3])  # ratio, mutual and scale do not turn


def test_ranking_loss_rewards_positives_on_top_and_pushes_the_top_negative_hardest():
    from llha_cli.training.losses import ranking_loss

    labels = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    good = ranking_loss(torch.tensor([[9.0, 9.0, -9.0, -9.0]]), labels)
    bad = ranking_loss(torch.tensor([[-9.0, -9.0, 9.0, 9.0]]), labels)
    assert 0.0 <= good.item() < 1e-6 < bad.item()
    logits = torch.tensor([[1.0, 1.0, 2.0, -1.0]], requires_grad=True)
    ranking_loss(logits, labels).backward()
    g = logits.grad[0]
    assert g[2] > g[3] > 0 and g[0] < 0  # the higher-ranked negative gets the larger push
    # a pair without positives is left out; none at all gives 0, not NaN
    mixed = ranking_loss(torch.tensor([[9.0, 9.0, -9.0, -9.0], [0.0, 1.0, 2.0, 3.0]]), torch.cat([labels, 0 * labels]))
    assert mixed.item() == __import__("pytest").approx(good.item(), abs=1e-6)
    assert ranking_loss(torch.zeros(1, 4), torch.zeros(1, 4)).item() == 0.0


def test_total_loss_adds_the_ranking_term_only_when_weighted():
    logits, labels = torch.randn(2, 10), (torch.rand(2, 10) > 0.5).float()
    E, v = torch.eye(3).expand(2, 3, 3), torch.rand(2, 400, 4)
    base, parts0 = total_loss([(logits, E)], labels, v, 0.0)
    ranked, parts = total_loss([(logits, E)], labels, v, 0.0, rank_weight=0.5)
    assert parts0["rank"] == 0.0 and parts["rank"] > 0
    assert torch.allclose(ranked, base + 0.5 * parts["rank"])


def test_distillation_loss_is_the_classification_loss_on_hard_teacher_scores():
    from llha_cli.training.losses import distillation_loss

    logits, labels = torch.randn(2, 12), (torch.rand(2, 12) > 0.6).float()
    hard_teacher = 40.0 * (2 * labels - 1)  # sigmoid = 0/1 to float precision
    assert distillation_loss(logits, hard_teacher).item() == __import__("pytest").approx(
        classification_loss(logits, labels).item(), rel=1e-5
    )
    teacher = torch.randn(2, 12)
    near, far = distillation_loss(teacher, teacher), distillation_loss(-teacher, teacher)
    assert near < far


def test_a_student_learns_its_teachers_scores():
    """Two copies of one student, trained on the same batch with and without the teacher:
    the distilled one ends nearer the teacher's scores."""
    import copy

    from llha_cli.training.loop import teacher_logits
    from llha_cli.training.losses import distillation_loss

    torch.manual_seed(0)
    recs = [generate_pair(np.random.default_rng(i)) for i in range(2)]
    batch = make_batch(recs, np.arange(2), TrainConfig(batch_size=2, max_matches=128), np.random.default_rng(1))
    teacher = build_model("tiny", side_info="ratio+mutual")
    target = teacher_logits(teacher, batch)
    students = {w: build_model("tiny", side_info="ratio+mutual") for w in (0.0, 5.0)}
    students[5.0].load_state_dict(copy.deepcopy(students[0.0].state_dict()))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    gap = {}
    try:
        for w, student in students.items():
            opt = torch.optim.Adam(student.parameters(), lr=1e-2)
            for _ in range(40):
                stats = train_step(student, opt, batch, 0.0, teacher=teacher if w else None, distill_weight=w)
                assert math.isfinite(stats["loss"]) and (("distill" in stats) == bool(w))
            student.eval()
            with torch.no_grad():
                gap[w] = float(distillation_loss(student(batch["corr"], batch["side"])["outputs"][-1][0], target))
    finally:
        torch.set_num_threads(threads)
    floor = float(distillation_loss(target, target))
    assert gap[5.0] - floor < 0.5 * (gap[0.0] - floor)
    assert torch.equal(target, teacher_logits(teacher, batch))  # the teacher itself is not trained


def test_train_refuses_a_teacher_without_a_weight(tmp_path):
    import pytest

    from llha_cli.training import train

    rec = generate_pair(np.random.default_rng(0))
    with pytest.raises(ValueError, match="teacher"):
        train(TrainConfig(iterations=1), [rec], tmp_path, teacher=tmp_path / "t.safetensors")
    with pytest.raises(ValueError, match="teacher"):
        train(TrainConfig(iterations=1, distill_weight=1.0), [rec], tmp_path)


def test_precision_loss_is_zero_on_a_clean_kept_set_and_grows_with_each_kept_negative():
    labels = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    clean = precision_loss(torch.tensor([[20.0, 20.0, -20.0, -20.0]]), labels)
    one_false = precision_loss(torch.tensor([[20.0, 20.0, 20.0, -20.0]]), labels)
    two_false = precision_loss(torch.tensor([[20.0, 20.0, 20.0, 20.0]]), labels)
    assert 0.0 <= clean.item() < 1e-6 < one_false.item() < two_false.item()
    assert one_false.item() == pytest.approx(math.log(4 / 3), rel=1e-5)  # log(1 + 3) - log(1 + 2)
    both = precision_loss(torch.tensor([[20.0, 20.0, -20.0, -20.0], [20.0, 20.0, 20.0, -20.0]]), labels.repeat(2, 1))
    assert both.item() == pytest.approx(one_false.item() / 2, rel=1e-5)  # the batch mean
    # the same kept negative costs the same at a 5% and at a 50% inlier ratio (no dilution by N)
    low = torch.cat([labels, torch.zeros(1, 36)], 1)
    keep_low = torch.cat([torch.tensor([[20.0, 20.0, 20.0, -20.0]]), torch.full((1, 36), -20.0)], 1)
    assert precision_loss(keep_low, low).item() == pytest.approx(one_false.item(), rel=1e-5)
    # its gradient pushes kept negatives down and positives up; a pair without positives keeps nothing
    logits = torch.zeros(1, 4, requires_grad=True)
    precision_loss(logits, labels).backward()
    assert (logits.grad[0, 2:] > 0).all() and (logits.grad[0, :2] < 0).all()
    logits = torch.zeros(1, 4, requires_grad=True)
    precision_loss(logits, torch.zeros(1, 4)).backward()
    assert (logits.grad > 0).all()


def test_total_loss_adds_the_precision_term_only_when_weighted():
    torch.manual_seed(0)
    logits, labels = torch.randn(2, 10), (torch.rand(2, 10) > 0.5).float()
    E, v = torch.eye(3).expand(2, 3, 3), torch.rand(2, 400, 4)
    base, parts0 = total_loss([(logits, E)], labels, v, 0.0)
    weighted, parts = total_loss([(logits, E)], labels, v, 0.0, precision_weight=0.5)
    assert "prec" not in parts0 and parts["prec"] > 0
    assert torch.allclose(weighted, base + 0.5 * parts["prec"])


def test_precision_weight_must_be_non_negative_and_reaches_the_step_stats():
    with pytest.raises(ValueError, match="precision_weight"):
        TrainConfig(precision_weight=-1.0)
    torch.manual_seed(0)
    cfg = TrainConfig(batch_size=2, max_matches=128, precision_weight=0.5)
    records = [generate_pair(np.random.default_rng(i)) for i in range(2)]
    batch = make_batch(records, np.arange(2), cfg, np.random.default_rng(1))
    model = build_model("tiny", side_info="ratio+mutual")
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    stats = train_step(model, opt, batch, 0.0, precision_weight=cfg.precision_weight)
    assert stats["prec"] > 0 and not stats["skipped"]
