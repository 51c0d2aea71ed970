"""Checks shared by the simulators' config dataclasses; each raises ValueError naming a field."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import fields
import math
from typing import Any


def check_finite_numbers(config: Any) -> None:
    """Raise ValueError unless every field of the dataclass ``config`` is finite numbers.

    A field is a number or a tuple of numbers; a bool is not a number here.
    """
    for f in fields(config):
        value = getattr(config, f.name)
        for v in (value if isinstance(value, tuple) else (value,)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not math.isfinite(v):
                raise ValueError(f'{f.name} must be finite numbers, not {value!r}')


def check_positive(config: Any, names: Iterable[str]) -> None:
    """Raise ValueError naming the first of the fields ``names`` of ``config`` that is not > 0."""
    for name in names:
        if not getattr(config, name) > 0.0:
            raise ValueError(f'{name} must be positive, not {getattr(config, name)}')
