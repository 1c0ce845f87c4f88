"""Boundary checks shared by every ``Config`` dataclass (tasks, learners and plugins alike).

:func:`check_types` and :func:`check_finite` run in :func:`npss.registry.make_config` before a
dataclass' own ``__post_init__``: a value of the wrong type for its field's annotation (a string
for a number, a bool for an integer, a number for a bool) and a non-finite number (NaN, inf,
-inf), alone or inside a list, are refused with one line naming the key the user typed
(``learner.epsilon must be a number, got '0.5'``; ``learner.epsilon must be finite, got inf``).
The range of each value is then checked by the dataclass itself.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np

#: How the annotations of config fields read in an error message.
_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` fits the annotation ``hint`` (bool, int, float, str, lists and tuples
    of them, unions); other annotations are not checked here."""
    is_bool = isinstance(value, bool | np.bool_)
    if hint is bool:
        return is_bool
    if hint is int:
        return isinstance(value, int | np.integer) and not is_bool
    if hint is float:
        return isinstance(value, int | float | np.integer | np.floating) and not is_bool
    if hint is str:
        return isinstance(value, str)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in args)
    if hint is type(None):
        return value is None
    if origin in (list, tuple):
        if not isinstance(value, list | tuple | np.ndarray):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(map(_matches, value, args))
        return all(_matches(item, args[0]) for item in value) if args else True
    return True


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (list, tuple) and args:
        if origin is tuple and args[-1] is not Ellipsis:
            return f"a list of {len(args)} values, each {_describe(args[0])}"
        return f"a list, each item {_describe(args[0])}"
    return _NAMES.get(hint, str(hint))


def check_types(cls: type, options: Mapping[str, Any], what: str) -> None:
    """Raise ValueError naming ``<what>.<key>`` for the first option whose value does not fit
    the annotation of its field in the dataclass ``cls`` (unresolvable annotations: no check)."""
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):
        return
    fields = {f.name for f in dataclasses.fields(cls)}
    for key, value in options.items():
        if key in fields and key in hints and not _matches(value, hints[key]):
            raise ValueError(f"{what}.{key} must be {_describe(hints[key])}, got {value!r}")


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


__all__ = ["check_finite", "check_types"]
