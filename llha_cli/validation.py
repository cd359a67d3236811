"""Checks shared by the config dataclasses: a bad value fails at construction, with a
one-line message, not deep inside a training run."""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing


def is_real_number(value) -> bool:
    """A finite real number (int, float or a numpy scalar of one), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def is_integer(value) -> bool:
    """An integer (int or a numpy integer), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_literal_fields(config) -> None:
    """Raise ``ValueError`` when a dataclass field annotated ``Literal[...]`` holds a value
    outside its choices."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        hint = hints.get(f.name)
        if typing.get_origin(hint) is typing.Literal:
            choices = typing.get_args(hint)
            value = getattr(config, f.name)
            if value not in choices:
                raise ValueError(f"{f.name}={value!r}: choose from {', '.join(map(str, choices))}")


def check_positive(**values: float) -> None:
    """Raise ``ValueError`` naming the first of ``values`` that is not > 0."""
    for name, v in values.items():
        if not v > 0:
            raise ValueError(f"{name}={v!r}: must be positive")
