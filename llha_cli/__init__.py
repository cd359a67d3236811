"""llha: learned two-view correspondence filtering (LLHA-Net) and relative pose."""

from .lazy import lazy_attributes

__version__ = "0.35.0"

# Public names, imported on first use (PEP 562): ``import llha_cli.cli`` stays torch-free,
# so the command line starts fast and reports bad inputs quickly.
_EXPORTS = {
    "CheckpointError": "checkpoint",
    "load_model": "checkpoint",
    "save_model": "checkpoint",
    "LLHAConfig": "config",
    "LLHANet": "model",
    "PROFILES": "config",
    "build_model": "model",
    "Matcher": "pipeline",
    "MatchResult": "pipeline",
    "match_pair": "pipeline",
    "MatcherConfig": "matcher_config",
    "LlhaError": "errors",
    "ConfigError": "errors",
    "estimate_focal_factor": "self_calibration",
    "estimate_focal_by_cycles": "self_calibration",
    "contradicted_pairs": "rotation_cycles",
}

__all__ = [
    "__version__",
    "CheckpointError",
    "LLHAConfig",
    "LLHANet",
    "PROFILES",
    "build_model",
    "load_model",
    "save_model",
    "Matcher",
    "MatchResult",
    "match_pair",
    "MatcherConfig",
    "LlhaError",
    "ConfigError",
    "estimate_focal_factor",
    "estimate_focal_by_cycles",
    "contradicted_pairs",
]


__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
del lazy_attributes
