"""The LLHA-Net configuration (torch-free): what a checkpoint's metadata stores and both
forwards (:mod:`llha_cli.model` in torch, :mod:`llha_cli.numpy_model` in numpy) build from."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from .validation import check_literal_fields

BN_EPS = 1e-5  # torch's BatchNorm2d default
IN_EPS = 1e-5  # the PCN / PIHA instance norms
CLUSTER_IN_EPS = 1e-3  # the instance norms of DiffPool / DiffUnpool / OAFilter (OANet's)

# "ratio+mutual+frame" adds each match's keypoint frame change (log2 scale ratio, cos and sin of
# the orientation change; llha_cli.features.keypoint_frame_change): 0.18, data version 3
# each option reads the first columns of :func:`llha_cli.features.side_information`; "prior" adds the
# candidates' distance to the ratio-test pipeline's pose (llha_cli.prior_pose)
PRIOR_COLUMN = 5  # side_information's column of the prior pose's residual
SIDE_INFO_CHANNELS = {"none": 0, "ratio": 1, "ratio+mutual": 2, "ratio+mutual+frame": 5, "ratio+mutual+frame+prior": 6}


@dataclass(frozen=True)
class LLHAConfig:
    """Everything needed to rebuild an LLHA-Net; saved in checkpoint metadata.

    The ``ha_conv``, ``att_sigmoid``, ``global_pool`` and ``side_info`` fields are the
    spec's Decisions, kept as named options.
    """

    channels: int = 128  # width of every stage
    bottleneck: int = 64  # width inside PIHA / HA
    clusters: int = 500  # K of DiffPool / OAFilter / DiffUnpool
    piha_before_pool: int = 3
    piha_after_pool: int = 3  # after the 256->128 PIHA, so 3 + 1 + 3 = 7 per stage
    oa_filters: int = 3
    stages: int = 3
    integration_piha: int = 3  # after the 384->128 PIHA
    ha_conv: Literal["squeezed", "literal"] = "squeezed"
    ha_squeeze: int = 16
    att_sigmoid: bool = True
    global_pool: Literal["mean", "max"] = "mean"
    side_info: Literal["none", "ratio", "ratio+mutual", "ratio+mutual+frame", "ratio+mutual+frame+prior"] = "none"
    eight_point_dtype: Literal["float32", "float64"] = "float64"
    # The fed-back residual is clamped here (normalised units, 1e-4 is the inlier
    # threshold): beyond it every match is an outlier, and unbounded values make the
    # next stage hypersensitive to float rounding near the epipoles. 0 = raw (spec).
    residual_clamp: float = 1.0

    def __post_init__(self):
        check_literal_fields(self)
        for name in ("channels", "bottleneck", "clusters", "stages", "ha_squeeze"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r}: must be at least 1")
        if self.bottleneck % 4:
            raise ValueError(f"bottleneck={self.bottleneck}: LLF needs a multiple of 4")
        if self.residual_clamp < 0:
            raise ValueError(f"residual_clamp={self.residual_clamp!r}: must be >= 0 (0 = no clamp)")

    @property
    def side_channels(self) -> int:
        return SIDE_INFO_CHANNELS[self.side_info]

    @property
    def reads_prior(self) -> bool:
        """Whether the network reads the prior pose's residual (:mod:`llha_cli.prior_pose`)."""
        return self.side_channels > PRIOR_COLUMN

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LLHAConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        return cls(**d)


# the depth of both CPU-sized profiles: one PIHA around the pooling, two stages, one integrating PIHA
_SHALLOW = {"piha_before_pool": 1, "piha_after_pool": 1, "stages": 2, "integration_piha": 1}

PROFILES: dict[str, LLHAConfig] = {
    # The paper's network: 3.94 M parameters.
    "paper": LLHAConfig(),
    # Same code, sized for training and inference on 2 CPU cores (see README for the
    # measurement that chose it).
    "cpu": LLHAConfig(
        **_SHALLOW, channels=64, bottleneck=32, clusters=64, oa_filters=2, ha_squeeze=8, side_info="ratio+mutual"
    ),  # fmt: skip
    # The cpu profile's depth at the paper's width (566,739 parameters; its forward 1.7x the cpu profile's at
    # N = 2000, benchmarks/model_wide_0.29.txt): issue 20's "profile between cpu and paper" (model card, run 30).
    "wide": LLHAConfig(
        **_SHALLOW, channels=128, bottleneck=64, clusters=64, oa_filters=2, ha_squeeze=16, side_info="ratio+mutual"
    ),  # fmt: skip
    # Half the cpu profile's width (about 2x faster at 4000 matches): for the many pairs of a
    # mapping batch; trained by distilling a cpu checkpoint (``llha train --teacher``).
    "fast": LLHAConfig(
        **_SHALLOW, channels=32, bottleneck=16, clusters=64, oa_filters=2, ha_squeeze=4, side_info="ratio+mutual"
    ),  # fmt: skip
    # A very small variant for tests and quick experiments.
    "tiny": LLHAConfig(**_SHALLOW, channels=32, bottleneck=16, clusters=16, oa_filters=1, ha_squeeze=4),
}


def resolve_config(profile_or_config: str | LLHAConfig | dict, **overrides) -> LLHAConfig:
    """A config from a profile name, a config or a dict, with field overrides."""
    if isinstance(profile_or_config, LLHAConfig):
        cfg = profile_or_config
    elif isinstance(profile_or_config, dict):
        cfg = LLHAConfig.from_dict(profile_or_config)
    elif isinstance(profile_or_config, str):
        if profile_or_config not in PROFILES:
            raise ValueError(f"unknown profile {profile_or_config!r} (choose from {', '.join(PROFILES)})")
        cfg = PROFILES[profile_or_config]
    else:
        raise TypeError(f"expected a profile name, LLHAConfig or dict, got {type(profile_or_config).__name__}")
    return dataclasses.replace(cfg, **overrides) if overrides else cfg
