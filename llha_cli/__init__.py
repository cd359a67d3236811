"""llha: learned two-view correspondence filtering (LLHA-Net) and relative pose."""

__version__ = "0.1.0"

from .checkpoint import CheckpointError, load_model, save_model  # noqa: E402
from .model import LLHAConfig, LLHANet, PROFILES, build_model  # noqa: E402

__all__ = ["__version__", "CheckpointError", "LLHAConfig", "LLHANet", "PROFILES", "build_model", "load_model", "save_model"]
