"""Small validators shared by the parameter dataclasses."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any


def require_positive(value: Any, name: str) -> None:
    """Raise ``ValueError`` unless ``value`` is a number > 0 (bools are flags and pass)."""
    if isinstance(value, bool):
        return
    if not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def require_non_negative(value: Any, name: str) -> None:
    """Raise ``ValueError`` unless ``value`` is a number >= 0."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not value >= 0:
        raise ValueError(f"{name} must be a non-negative number, got {value!r}")


def split_params(params: Mapping[str, Any], targets: Iterable[type]) -> list[dict[str, Any]]:
    """Route flat keyword parameters to the dataclasses that declare them.

    Returns one dict of keyword arguments per target, in order. Unknown keys
    raise a ``ValueError`` that names them and lists the accepted ones.
    """
    targets = list(targets)
    routed: list[dict[str, Any]] = [{} for _ in targets]
    owner: dict[str, int] = {}
    for i, cls in enumerate(targets):
        for f in dataclasses.fields(cls):
            owner.setdefault(f.name, i)
    unknown = sorted(k for k in params if k not in owner)
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(unknown)}; accepted: {', '.join(sorted(owner))}"
        )
    for key, value in params.items():
        routed[owner[key]][key] = value
    return routed
