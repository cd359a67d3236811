"""The training loop: Adam on class-balanced + essential loss, seeded and resumable.

A run folder holds ``state.safetensors`` (:mod:`.state`: what a resume reads),
``last.safetensors`` and ``best.safetensors`` (checkpoints in the ``weights/`` format;
best by the selection metric), ``train_config.json`` and ``log.jsonl``.
Batches are drawn from a seeded stream keyed by iteration, so a resumed run sees the
same batches it would have seen without the kill.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from ..atomic import atomic_write_text
from ..checkpoint import file_sha256, load_model, save_model
from ..config import PRIOR_COLUMN
from ..data.records import FALSE_PRIOR_COLUMN, PIXEL_LABEL_THRESHOLD_PX, PairRecord
from ..defaults import MIN_MATCHES
from ..features import FRAME_TURN_COLUMNS
from ..geometry import essential_from_pose, virtual_correspondences
from ..model import PROFILES, LLHAConfig, LLHANet, build_model, resolve_config
from ..validation import check_literal_fields, check_positive
from .grow import describe_growth, grow_model, growth_problem
from .losses import essential_weight, total_loss
from .state import load_training_state, save_training_state


@dataclass(frozen=True)
class TrainConfig:
    """A training recipe. ``recipe`` names it in the checkpoint metadata."""

    recipe: str = "cpu-synthetic-v1"
    profile: str = "cpu"
    model_overrides: tuple = ()  # (field, value) pairs applied to the profile
    iterations: int = 6000
    batch_size: int = 16
    max_matches: int = 1000  # cap on the common N a batch is subsampled to
    lr: float = 5e-4
    lr_decay_at: float = 0.75  # fraction of iterations after which lr is divided by 10
    essential_start: int = 3000  # alpha = 0 before, essential_weight after
    essential_weight: float = 0.1
    rank_weight: float = 0.0  # weight of the top-of-ranking loss (0: the spec's losses only)
    distill_weight: float = 0.0  # weight of the loss against a teacher's scores (needs train(teacher=...))
    precision_weight: float = 0.0  # weight of the loss on the precision of the kept set (logit > 0)
    label_rule: Literal["spec", "pixel", "both"] = "both"  # see PairRecord.labels
    candidates: Literal["all", "mutual-or-ratio"] = "all"  # which matches of a pair the network sees (CANDIDATE_RULES)
    pixel_threshold: float = PIXEL_LABEL_THRESHOLD_PX
    rotate_in_plane: bool = True  # augment: roll both cameras by random angles
    # augment: the fraction of pairs whose prior pose is swapped for the false matches' one (side column
    # FALSE_PRIOR_COLUMN, `llha data prior --false-prior`), so the network learns to doubt a prior
    prior_swap: float = 0.0
    validate_every: int = 1000
    seed: int = 0
    threads: int = 2

    def __post_init__(self):
        check_literal_fields(self)
        if self.profile not in PROFILES:
            raise ValueError(f"profile={self.profile!r}: choose from {', '.join(PROFILES)}")
        check_positive(
            iterations=self.iterations,
            batch_size=self.batch_size,
            max_matches=self.max_matches,
            lr=self.lr,
            validate_every=self.validate_every,
            threads=self.threads,
            pixel_threshold=self.pixel_threshold,
        )
        if not 0 <= self.prior_swap <= 1:
            raise ValueError(f"prior_swap={self.prior_swap!r}: a fraction in [0, 1]")
        if self.prior_swap > 0 and not self.model_config().reads_prior:
            raise ValueError("prior_swap: the model reads no prior pose (side_info ratio+mutual+frame+prior)")
        if not 0 < self.lr_decay_at <= 1:
            raise ValueError(f"lr_decay_at={self.lr_decay_at!r}: a fraction in (0, 1] (1 = never)")
        weights = (self.essential_weight, self.rank_weight, self.distill_weight, self.precision_weight)
        if min(self.essential_start, *weights) < 0:
            raise ValueError(
                "essential_start, essential_weight, rank_weight, distill_weight and precision_weight must be >= 0"
            )
        self.model_config()  # bad overrides fail here, not at step 0

    def side_columns(self) -> int:
        """The side columns a training batch carries: the model's, and the false prior with ``prior_swap``."""
        return FALSE_PRIOR_COLUMN + 1 if self.prior_swap > 0 else self.model_config().side_channels

    def model_config(self) -> LLHAConfig:
        """The network this recipe trains: its profile with ``model_overrides``."""
        return resolve_config(self.profile, **dict(self.model_overrides))

    @classmethod
    def paper(cls) -> "TrainConfig":
        """The paper's hyper-parameters (GPU): batch 32, lr 1e-4, alpha after 20k, 500k its."""
        return cls(
            recipe="paper",
            profile="paper",
            iterations=500_000,
            batch_size=32,
            max_matches=2000,
            lr=1e-4,
            lr_decay_at=1.0,
            essential_start=20_000,
            label_rule="spec",
            rotate_in_plane=False,
            validate_every=10_000,
        )


MODEL_FIELDS = ("side_info", "att_sigmoid", "stages")  # recipe options that change the network, not the loop
RECIPES = ("cpu", "paper")
MIXES = ("proportional", "equal")


def recipe_config(name: str = "cpu", **changes) -> TrainConfig:
    """The named recipe (``cpu``: the 2-core recipe, ``paper``: the paper's
    hyper-parameters) with ``changes`` applied (``recipe=`` sets the id stored in the
    checkpoint); changes that are None are left out, and :data:`MODEL_FIELDS` go into
    ``model_overrides``. Raises ``ValueError`` on a bad recipe, field or value."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r} (choose from {', '.join(RECIPES)})")
    cfg = TrainConfig.paper() if name == "paper" else TrainConfig()
    changes = {k: v for k, v in changes.items() if v is not None}
    overrides = dict(cfg.model_overrides)
    overrides.update({k: changes.pop(k) for k in MODEL_FIELDS if k in changes})
    unknown = set(changes) - {f.name for f in dataclasses.fields(TrainConfig)}
    if unknown:
        raise ValueError(f"unknown training options: {', '.join(sorted(unknown))}")
    return dataclasses.replace(cfg, model_overrides=tuple(sorted(overrides.items())), **changes)


def mix_weights(sizes: list[int], mix: str = "proportional") -> np.ndarray | None:
    """Sampling probability of every record of several datasets (concatenated in order):
    ``proportional`` (None: every record equally likely) or ``equal`` (every dataset
    drawn equally often)."""
    if mix not in MIXES:
        raise ValueError(f"unknown mix {mix!r} (choose from {', '.join(MIXES)})")
    if mix == "proportional" or len(sizes) < 2:
        return None
    w = np.concatenate([np.full(n, 1.0 / (n * len(sizes))) for n in sizes])
    return w / w.sum()


def hard_pair_weights(
    inlier_fractions: np.ndarray, power: float, base: np.ndarray | None = None, floor: float = 0.01
) -> np.ndarray | None:
    """Sampling probability of every record, ``base`` (None: uniform) times
    ``max(fraction, floor) ** -power``: with ``power`` > 0 pairs with few inliers (``inlier_fractions``,
    N in [0, 1], at the training labels) are drawn more often; 0 returns ``base`` unchanged."""
    if power < 0 or not np.isfinite(power):
        raise ValueError(f"hard-pair power must be >= 0, got {power}")
    if power == 0:
        return base
    f = np.maximum(np.asarray(inlier_fractions, np.float64), floor)
    w = f**-power * (np.full(len(f), 1.0 / len(f)) if base is None else np.asarray(base, np.float64))
    return w / w.sum()


def _roll2d(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def roll_cameras(corr: np.ndarray, virtual: np.ndarray, side: np.ndarray, a1: float, a2: float):
    """Rotate camera 1 about its optical axis by ``a1`` and camera 2 by ``a2`` (radians,
    ``p' = Rz p``, :func:`_roll2d`). In normalised coordinates this is exact (the pose
    becomes ``Rz2 R Rz1^T``, ``Rz2 t``), so label distances are unchanged and the virtual
    correspondences (N x 4, on the true geometry) stay on the new geometry when rotated
    alike. A SIFT keypoint's orientation turns with its image (by ``+a``, OpenCV's angles in
    this convention; ``tests/test_losses.py`` checks it on rotated images), so the frame
    change's orientation (side columns :data:`~llha_cli.features.FRAME_TURN_COLUMNS`, where
    ``side`` has them) turns by ``a2 - a1``. -> (corr, virtual, side), float32."""
    r1, r2 = _roll2d(a1), _roll2d(a2)
    out = []
    for a in (corr, virtual):
        b = np.empty_like(a)
        b[:, :2] = a[:, :2] @ r1.T
        b[:, 2:4] = a[:, 2:4] @ r2.T
        out.append(b.astype(np.float32))
    side = np.array(side, np.float32)
    if side.shape[1] > max(FRAME_TURN_COLUMNS):
        cos, sin = FRAME_TURN_COLUMNS
        side[:, [cos, sin]] = side[:, [cos, sin]] @ _roll2d(a2 - a1).T.astype(np.float32)
    return out[0], out[1], side


def augment_roll(corr: np.ndarray, virtual: np.ndarray, side: np.ndarray, rng: np.random.Generator):
    """:func:`roll_cameras` by two angles drawn uniformly in [-pi, pi) from ``rng``."""
    a1 = rng.uniform(-math.pi, math.pi)
    a2 = rng.uniform(-math.pi, math.pi)
    return roll_cameras(corr, virtual, side, a1, a2)


def _virtual_of(rec: PairRecord) -> np.ndarray:
    """The record's 400 virtual correspondences, computed once (``cv2.correctMatches``
    is the slow part of batch assembly)."""
    v = getattr(rec, "_virtual", None)
    if v is None:
        v = virtual_correspondences(essential_from_pose(rec.R, rec.t))
        rec._virtual = v
    return v


def restrict_to_candidates(
    records: list[PairRecord], rule: str, sample_weights: np.ndarray | None = None
) -> tuple[list[PairRecord], np.ndarray | None]:
    """Every record with only the matches of candidate ``rule`` (:meth:`PairRecord.candidates`),
    and the sampling weights of those kept: a record left with fewer than
    :data:`~llha_cli.defaults.MIN_MATCHES` is dropped (a batch is cut to its smallest pair)."""
    restricted = [r.candidates(rule) for r in records]
    keep = [i for i, r in enumerate(restricted) if len(r) >= MIN_MATCHES]
    if not keep:
        raise ValueError(f"no training pair keeps {MIN_MATCHES} matches under the candidate rule {rule!r}")
    if sample_weights is not None:
        w = np.asarray(sample_weights, np.float64)[keep]
        sample_weights = w / w.sum()
    return [restricted[i] for i in keep], sample_weights


def swap_in_false_prior(side: np.ndarray) -> np.ndarray:
    """``side`` (N x S, S > :data:`~llha_cli.data.records.FALSE_PRIOR_COLUMN`) with the prior
    pose's column replaced by the false matches' prior (a copy)."""
    side = np.array(side, np.float32)
    side[:, PRIOR_COLUMN] = side[:, FALSE_PRIOR_COLUMN]
    return side


def make_batch(records: list[PairRecord], idx: np.ndarray, cfg: TrainConfig, rng: np.random.Generator) -> dict:
    """Subsample every pair to a common N (the smallest in the batch, capped), augment,
    label, and attach the virtual correspondences of the essential loss."""
    n = min(cfg.max_matches, min(len(records[i]) for i in idx))
    read = cfg.model_config().side_channels
    corr, side, labels, virtual = [], [], [], []
    for i in idx:
        rec = records[i]
        sel = np.sort(rng.choice(len(rec), n, replace=False))
        c, sd = rec.corr[sel], rec.side[sel]
        v = _virtual_of(rec)
        if cfg.rotate_in_plane:
            c, v, sd = augment_roll(c, v, sd, rng)
        if cfg.prior_swap > 0 and rng.random() < cfg.prior_swap:
            sd = swap_in_false_prior(sd)
        sd = sd[:, :read]  # datasets may carry more columns than the model reads
        corr.append(c)
        side.append(sd)
        labels.append(rec.labels(cfg.label_rule, cfg.pixel_threshold)[sel])
        virtual.append(v)
    return {
        "corr": torch.from_numpy(np.stack(corr)).float(),
        "side": torch.from_numpy(np.stack(side)).float(),
        "labels": torch.from_numpy(np.stack(labels)).float(),
        "virtual": torch.from_numpy(np.stack(virtual)).float(),
    }


def side_input(model: LLHANet, side: torch.Tensor) -> torch.Tensor | None:
    """The side channels this model takes: none, ratio, or ratio + mutual."""
    s = model.config.side_channels
    return side[..., :s] if s else None


def teacher_logits(teacher: LLHANet, batch: dict) -> torch.Tensor:
    """The teacher's final logits on ``batch`` (B x N), in eval mode and without gradients."""
    teacher.eval()
    with torch.no_grad():
        return teacher(batch["corr"], side_input(teacher, batch["side"]))["outputs"][-1][0]


def train_step(
    model: LLHANet,
    optimizer: torch.optim.Optimizer,
    batch: dict,
    alpha: float,
    rank_weight: float = 0.0,
    teacher: LLHANet | None = None,
    distill_weight: float = 0.0,
    precision_weight: float = 0.0,
) -> dict:
    """One Adam step; skipped (and reported) when the loss or a gradient is not finite,
    which happens when eigh's eigenvalues nearly coincide. With a ``teacher`` and a
    positive ``distill_weight`` every output is also pulled toward the teacher's scores."""
    distill = teacher is not None and distill_weight > 0
    target = teacher_logits(teacher, batch) if distill else None
    model.train()
    out = model(batch["corr"], side_input(model, batch["side"]))
    loss, parts = total_loss(out["outputs"], batch["labels"], batch["virtual"], alpha, rank_weight=rank_weight,
                             teacher_logits=target, distill_weight=distill_weight,
                             precision_weight=precision_weight)  # fmt: skip
    optimizer.zero_grad(set_to_none=True)
    if not torch.isfinite(loss):
        return {"loss": float("nan"), "skipped": True, **parts}
    loss.backward()
    finite = all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
    if not finite:
        optimizer.zero_grad(set_to_none=True)
        return {"loss": float(loss.detach()), "skipped": True, **parts}
    optimizer.step()
    return {"loss": float(loss.detach()), "skipped": False, **parts}


def train(
    cfg: TrainConfig,
    train_records: list[PairRecord],
    out_dir: str | Path,
    validate: Callable[[LLHANet], dict] | None = None,
    select_key: str = "select",
    resume: bool = True,
    progress: Callable[[int, dict], None] | None = None,
    data_note: str = "",
    init: str | Path | None = None,
    sample_weights: np.ndarray | None = None,
    teacher: str | Path | None = None,
) -> Path:
    """Train and return the path of the best checkpoint.

    ``sample_weights`` (one per record, summing to 1) sets how often each record is
    drawn; uniform when None. ``validate(model) -> dict`` is called every ``cfg.validate_every`` iterations and at
    the end; the checkpoint with the highest ``metrics[select_key]`` becomes
    ``best.safetensors``. ``teacher``: a checkpoint whose scores the model learns with
    weight ``cfg.distill_weight`` (knowledge distillation; any profile with the same side
    information)."""
    if (teacher is None) != (cfg.distill_weight == 0):
        raise ValueError("distillation needs both a teacher checkpoint and distill_weight > 0")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model_config())
    if init is not None:
        start = load_model(init)
        meta_init = f"{init} (sha256 {file_sha256(init)})"
        problem = growth_problem(start.config, model.config)
        if problem:
            raise ValueError(f"{init}: cannot start from it: {problem}")
        if start.config == model.config:
            model.load_state_dict(start.state_dict())
        else:
            meta_init += "; grown: " + describe_growth(start.config, model.config)
            model = grow_model(start, model.config)
    else:
        meta_init = ""
    teacher_model, meta_teacher = None, ""
    if teacher is not None:
        teacher_model = load_model(teacher)
        if teacher_model.config.side_info != model.config.side_info:
            raise ValueError(f"{teacher}: its side information differs from the recipe's model")
        for p in teacher_model.parameters():
            p.requires_grad_(False)
        meta_teacher = f"{teacher} (sha256 {file_sha256(teacher)})"
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    loop = {"iteration": 0, "best": -math.inf, "best_iteration": -1, "skipped": 0, "wall_s": 0.0}
    last, state_path = out / "last.safetensors", out / "state.safetensors"
    if resume and state_path.exists():
        loop = load_training_state(model, optimizer, state_path)
    atomic_write_text(out / "train_config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
    log = open(out / "log.jsonl", "a")
    meta = {"data": data_note, "train_config": dataclasses.asdict(cfg), "init": meta_init}
    if meta_teacher:
        meta["teacher"] = meta_teacher

    def checkpoint(path: Path, metrics: dict | None = None):
        save_model(
            model,
            path,
            recipe=cfg.recipe,
            iterations=loop["iteration"],
            wall_s=round(loop["wall_s"], 1),
            metrics=metrics or {},
            **meta,
        )

    t0 = time.time()
    wall0 = loop["wall_s"]
    if cfg.candidates != "all":
        train_records, sample_weights = restrict_to_candidates(train_records, cfg.candidates, sample_weights)
    n_rec = len(train_records)
    while loop["iteration"] < cfg.iterations:
        it = loop["iteration"]
        rng = np.random.default_rng([cfg.seed, it])
        idx = rng.choice(n_rec, cfg.batch_size, replace=n_rec < cfg.batch_size, p=sample_weights)
        batch = make_batch(train_records, idx, cfg, rng)
        lr = cfg.lr * (0.1 if it >= cfg.lr_decay_at * cfg.iterations else 1.0)
        for g in optimizer.param_groups:
            g["lr"] = lr
        alpha = essential_weight(it, cfg.essential_start, cfg.essential_weight)
        stats = train_step(
            model,
            optimizer,
            batch,
            alpha,
            rank_weight=cfg.rank_weight,
            teacher=teacher_model,
            distill_weight=cfg.distill_weight,
            precision_weight=cfg.precision_weight,
        )
        loop["iteration"] = it + 1
        loop["skipped"] += int(stats["skipped"])
        loop["wall_s"] = wall0 + time.time() - t0
        if progress:
            progress(it + 1, stats)
        if (it + 1) % 50 == 0:
            row = {"it": it + 1, "lr": lr, "alpha": alpha, **stats, "wall_s": round(loop["wall_s"], 1)}
            log.write(json.dumps(row) + "\n")
            log.flush()
        done = loop["iteration"] >= cfg.iterations
        if (it + 1) % cfg.validate_every == 0 or done:
            metrics = validate(model) if validate else {}
            model.train()
            score = metrics.get(select_key, -float(stats["loss"]) if math.isfinite(stats["loss"]) else -math.inf)
            log.write(json.dumps({"it": it + 1, "validation": metrics}) + "\n")
            log.flush()
            if score > loop["best"]:
                loop["best"], loop["best_iteration"] = float(score), it + 1
                checkpoint(out / "best.safetensors", metrics)
            checkpoint(last)
            save_training_state(model, optimizer, state_path, loop)
    log.close()
    return out / "best.safetensors"
