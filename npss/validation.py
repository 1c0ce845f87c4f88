"""Boundary checks shared by every ``Config`` dataclass (tasks, learners and plugins alike).

:func:`check_finite` runs in :func:`npss.registry.make_config` before a dataclass' own
``__post_init__``: a non-finite number (NaN, inf, -inf), alone or inside a list, is refused with
one line naming the key the user typed (``learner.epsilon must be finite, got inf``). The range of
each value is then checked by the dataclass itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def _non_finite(value: Any) -> Any:
    """The first non-finite number in ``value`` (a number or a nested list), else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        try:
            return None if math.isfinite(value) else value
        except OverflowError:  # an int too large for a float
            return value
    if hasattr(value, "dtype") and hasattr(value, "tolist"):  # numpy scalars and arrays
        return _non_finite(value.tolist())
    if isinstance(value, list | tuple):
        for item in value:
            bad = _non_finite(item)
            if bad is not None:
                return bad
    return None


def check_finite(options: Mapping[str, Any], what: str) -> None:
    """Raise ValueError naming ``<what>.<key>`` for the first non-finite number in ``options``."""
    for key, value in options.items():
        bad = _non_finite(value)
        if bad is not None:
            raise ValueError(f"{what}.{key} must be finite, got {bad}")


__all__ = ["check_finite"]
