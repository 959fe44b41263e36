"""Validators shared by the parameter dataclasses.

One helper per kind of value, each raising a ``ValueError`` that names the
parameter and the accepted range, and returning the value as a plain Python
``float`` / ``int`` / ``bool`` (so that a NumPy scalar passed in does not
change the precision of later arithmetic):

- :func:`require_real`: a finite real number, Python or NumPy, not a bool, in an
  optional range (:func:`require_positive`, :func:`require_non_negative`);
- :func:`require_int`: an integer, Python or NumPy, not a bool, in an optional range;
- :func:`require_bool`: ``True`` or ``False`` (NumPy's too);
- :func:`require_choice`: one of a fixed set of values.

:func:`validate_fields` runs one such check per field of a frozen dataclass
(the factories :func:`real`, :func:`integer`, ... build them) and stores the
normalised values; a field without a check is a programming error.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

Check = Callable[[Any, str], Any]


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _check_range(
    v: float, name: str, kind: str, low, high, low_open: bool, high_open: bool, value: Any, note: str
) -> None:
    too_low = low is not None and (v <= low if low_open else v < low)
    too_high = high is not None and (v >= high if high_open else v > high)
    if too_low or too_high:
        raise ValueError(f"{name} must be {kind}{_range_text(low, high, low_open, high_open)}{note}, got {value!r}")


def require_real(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    note: str = "",
) -> float:
    """``value`` as a float if it is a finite real number in the range, else ``ValueError``.

    Python and NumPy numbers (``np.float32(20.0)``, ``np.int64(3)``) are
    accepted; bools, strings, NaN and infinities are not. The range is
    ``[low, high]``, each end left out when None, open where ``low_open`` /
    ``high_open``; ``note`` is added to the message (why the range).
    """
    kind = "a finite number"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be {kind}{_range_text(low, high, low_open, high_open)}{note}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be {kind}{_range_text(low, high, low_open, high_open)}{note}, got {value!r}")
    _check_range(v, name, kind, low, high, low_open, high_open, value, note)
    return v


def require_positive(value: Any, name: str, high: float | None = None, note: str = "") -> float:
    """A finite number > 0 (and <= ``high`` if given); see :func:`require_real`."""
    return require_real(value, name, 0.0, high, low_open=True, note=note)


def require_non_negative(value: Any, name: str, high: float | None = None, note: str = "") -> float:
    """A finite number >= 0 (and <= ``high`` if given); see :func:`require_real`."""
    return require_real(value, name, 0.0, high, note=note)


def require_int(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an int if it is an integer in ``[low, high]``, else ``ValueError``.

    Python and NumPy integers are accepted; bools and floats (even ``2.0``) are not.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer{_range_text(low, high, False, False)}, got {value!r}")
    v = int(value)
    _check_range(v, name, "an integer", low, high, False, False, value, "")
    return v


def require_bool(value: Any, name: str) -> bool:
    """``value`` as a bool if it is ``True`` or ``False`` (Python or NumPy), else ``ValueError``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def require_choice(value: Any, name: str, choices: Iterable[Any]) -> Any:
    """``value`` if it is one of ``choices``, else ``ValueError`` listing them."""
    choices = tuple(choices)
    if not any(isinstance(value, type(c)) and value == c for c in choices):
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


# -- checks for validate_fields ----------------------------------------------------------------


def real(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    note: str = "",
) -> Check:
    """A check for :func:`validate_fields`: :func:`require_real` with this range."""
    return lambda value, name: require_real(value, name, low, high, low_open=low_open, high_open=high_open, note=note)


def positive(high: float | None = None, note: str = "") -> Check:
    """A check: a finite number > 0 (and <= ``high``)."""
    return real(0.0, high, low_open=True, note=note)


def non_negative(high: float | None = None, note: str = "") -> Check:
    """A check: a finite number >= 0 (and <= ``high``)."""
    return real(0.0, high, note=note)


def integer(low: int | None = None, high: int | None = None) -> Check:
    """A check: :func:`require_int` with this range."""
    return lambda value, name: require_int(value, name, low, high)


def boolean() -> Check:
    """A check: :func:`require_bool`."""
    return require_bool


def choice(choices: Iterable[Any]) -> Check:
    """A check: :func:`require_choice` among ``choices``."""
    choices = tuple(choices)
    return lambda value, name: require_choice(value, name, choices)


def validate_fields(obj: Any, checks: Mapping[str, Check]) -> None:
    """Run ``checks[field](value, field)`` on every field of the frozen dataclass ``obj``.

    The checked (normalised) values replace the given ones. Every field must
    have a check, so that a new field cannot be left unvalidated.
    """
    names = [f.name for f in dataclasses.fields(obj)]
    missing = sorted(set(names) - set(checks))
    extra = sorted(set(checks) - set(names))
    if missing or extra:
        raise TypeError(f"{type(obj).__name__}: no check for {missing}, checks of unknown fields {extra}")
    for name in names:
        object.__setattr__(obj, name, checks[name](getattr(obj, name), name))


def split_params(params: Mapping[str, Any], targets: Iterable[type]) -> list[dict[str, Any]]:
    """Route flat keyword parameters to the dataclasses that declare them.

    Returns one dict of keyword arguments per target, in order. Unknown keys
    raise a ``ValueError`` that names them and lists the accepted ones; a name
    declared by two targets is a programming error (``TypeError``), so that no
    parameter is silently sent to one model when the user meant the other.
    """
    targets = list(targets)
    routed: list[dict[str, Any]] = [{} for _ in targets]
    owner: dict[str, int] = {}
    for i, cls in enumerate(targets):
        for f in dataclasses.fields(cls):
            if f.name in owner:
                raise TypeError(
                    f"parameter {f.name!r} is declared by both {targets[owner[f.name]].__name__} and {cls.__name__}"
                )
            owner[f.name] = i
    unknown = sorted(k for k in params if k not in owner)
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)}; accepted: {', '.join(sorted(owner))}")
    for key, value in params.items():
        routed[owner[key]][key] = value
    return routed
