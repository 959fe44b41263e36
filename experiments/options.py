"""Command-line options generated from the config dataclasses: one ``--setting-name`` per field.

``python -m experiments train EXP --preset P --batch-size 64`` starts from the
preset and changes what is given (:func:`config_from_args`); every field of
:class:`~experiments.config.ExperimentConfig` and of every algorithm's config
is an option (:func:`add_config_options`), its help listing its value in each
preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Sequence
from typing import Any

from algorithms.policies import NET_NAMES as NETS
from algorithms.policies import PRECISIONS
from experiments.config import (
    _FIXED,
    ALGORITHMS,
    EXPERIMENTS,
    PRESETS,
    TASKS,
    ExperimentConfig,
    _algorithm_configs,
    check_device,
    get_config,
)
from surveillance_env.rewards import REWARD_SCHEMES


def parse_seeds(text: str) -> list[int]:
    """Seeds as every command writes them: ``"0-4"`` -> [0, 1, 2, 3, 4] (both ends included); ``"0,2,5"`` and
    ``"1-2,7"`` too; a seed listed twice counts once.

    >>> parse_seeds("0-4"), parse_seeds("1-2,7"), parse_seeds("10000-10002")
    ([0, 1, 2, 3, 4], [1, 2, 7], [10000, 10001, 10002])
    """
    if ":" in text:
        lo, _, hi = text.partition(":")
        hint = f" (e.g. {lo}-{int(hi) - 1})" if lo.strip().isdigit() and hi.strip().isdigit() else ""
        raise ValueError(f"seeds are written FIRST-LAST with both ends included{hint}, not {text!r}")
    seeds: list[int] = []
    for part in text.split(","):
        lo, dash, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise ValueError(f"seeds are written like 0-4 or 0,2,5; got {text!r}") from None
        if first < 0 or last < first:
            raise ValueError(f"seed range {part!r} is empty or negative")
        seeds.extend(s for s in range(first, last + 1) if s not in seeds)
    return seeds


def seeds_text(seeds: Sequence[int]) -> str:
    """``"FIRST-LAST"`` for consecutive seeds, else a comma list: what :func:`parse_seeds` reads.

    >>> seeds_text(range(10_000, 10_100)), seeds_text([3, 1])
    ('10000-10099', '3,1')
    """
    seeds = list(seeds)
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(str(s) for s in seeds)


def seeds_argument(text: str) -> list[int]:
    """:func:`parse_seeds` as an argparse ``type`` (its errors become usage errors)."""
    try:
        return parse_seeds(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _optional(parse):
    def convert(text: str):
        return None if text.lower() == "none" else parse(text)

    convert.__name__ = parse.__name__
    return convert


def _parser_for(hint: Any):
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        return _optional(_parser_for(inner))
    if hint is bool:
        return _parse_bool
    return hint


#: Options whose values form a closed set: argparse offers them as ``choices``.
_CHOICES: dict[str, tuple[str, ...]] = {
    "task": TASKS,
    "reward_scheme": REWARD_SCHEMES,
    "net": NETS,
    "precision": PRECISIONS,
    "algorithm": ALGORITHMS,
}


def _device_argument(text: str) -> str:
    try:
        return check_device(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _preset_defaults(name: str) -> str:
    """``"presets: thesis 2000, cpu 256, quick 256"``: the option's value in each preset (every experiment)."""
    parts = []
    for preset in PRESETS:
        values = {repr(EXPERIMENTS[exp][preset].flat().get(name)) for exp in EXPERIMENTS}
        values.discard("None") if len(values) > 1 else None
        parts.append(f"{preset} {values.pop()}" if len(values) == 1 else f"{preset}: per experiment")
    return "presets: " + ", ".join(parts)


def _options() -> list[tuple[str, Any, str]]:
    """(name, parser, help) of every option: ExperimentConfig's own fields, ``algorithm``, every algorithm's fields."""
    configs = _algorithm_configs()
    out: list[tuple[str, Any, str]] = []
    hints = typing.get_type_hints(ExperimentConfig)
    for f in dataclasses.fields(ExperimentConfig):
        if f.name not in _FIXED and f.name != "algo":
            parse = _device_argument if f.name == "device" else _parser_for(hints[f.name])
            out.append((f.name, parse, _preset_defaults(f.name)))
    out.append(("algorithm", str, "the experiment's algorithm: " + _preset_defaults("algorithm")))
    seen: set[str] = set()
    for algorithm, config_class in configs.items():  # the DQN's fields, then each algorithm's own
        hints = typing.get_type_hints(config_class)
        for f in dataclasses.fields(config_class):
            if f.name in seen:
                continue
            seen.add(f.name)
            only = f"{algorithm.upper()} only; " if algorithm != "dqn" else ""
            out.append((f.name, _parser_for(hints[f.name]), only + _preset_defaults(f.name)))
    return out


def option_names() -> tuple[str, ...]:
    """The settings :func:`add_config_options` offers (flat names, see :meth:`ExperimentConfig.replace`)."""
    return tuple(name for name, _, _ in _options())


def add_config_options(parser: argparse.ArgumentParser, title: str | None = None) -> None:
    """Add ``--setting-name VALUE`` for every setting, from the dataclasses' fields (default: the preset's)."""
    group = parser.add_argument_group(
        title or "experiment settings (default: the preset's value, listed per preset; --print-config shows them all)"
    )
    for name, parse, text in _options():
        choices = _CHOICES.get(name)
        group.add_argument(
            "--" + name.replace("_", "-"),
            dest=name,
            type=parse,
            choices=choices,
            default=argparse.SUPPRESS,
            metavar="{" + ",".join(choices) + "}" if choices else name.upper(),
            help=text,
        )


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """The preset named by ``args`` with the options that were given on top."""
    cfg = get_config(args.experiment, args.preset)
    changes = {name: getattr(args, name) for name in option_names() if hasattr(args, name)}
    return cfg.replace(**changes) if changes else cfg


__all__ = ["add_config_options", "config_from_args", "option_names", "parse_seeds", "seeds_argument", "seeds_text"]
