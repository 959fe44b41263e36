"""One configuration object per experiment, with a ``thesis`` and a ``quick`` preset.

An :class:`ExperimentConfig` holds every hyperparameter of one training run:
the task and swarm, the algorithm and its network, and the schedule in
**swarm steps** (one decision of the whole swarm, 0.1 s of flight;
:mod:`algorithms.units` converts them to SB3's counters). The command line
(``python -m experiments train EXP --preset P``) starts from a preset and
offers one option per field (:func:`add_config_options`).

============================  ========  ============  ===========  ==========================
experiment                    task      algorithm     reward       thesis item
============================  ========  ============  ===========  ==========================
``wildfire_dqn_independent``  wildfire  DQN           independent  Table 7.1, Figs 7.1-7.3
``wildfire_dqn_team``         wildfire  DQN           team (mean)  Table 7.1, Fig 7.1
``wildfire_drqn``             wildfire  DRQN (L = 8)  independent  DRQN vs DQN
``flood_dqn``                 flood     DQN           independent  flood table, Figs 7.3, 7.4
============================  ========  ============  ===========  ==========================

Presets
-------
``thesis``
    The hyperparameters of the thesis (SPEC section 7) with its network:
    3e6 swarm steps, batches of 2000 transitions every 100 swarm steps,
    target copies every 1000, 10000 random swarm steps first, a buffer of
    100000 transitions, epsilon 1 -> 0.1 over 70 %, Adam 5e-4, gamma 0.99,
    one environment. A GPU job (30k updates of ~12 s each on 2 CPU cores).
``quick``
    The compact network and a budget sized by measurement for 2 CPU cores:
    8 swarms in lockstep, 400k swarm steps, batches of 256 every 32 swarm
    steps (12500 updates), epsilon 1 -> 0.1 over the first half. About 8
    minutes per run on an idle core (projected from :data:`QUICK_TIMING`),
    several times that when other jobs share the cores; a 120k-step probe of
    it already beat the random policy clearly.

Seeds
-----
A training run with seed ``s`` seeds the model with ``s`` and environment ``e``
of its ``n_envs`` with ``s + e * N`` (SB3's convention, see
:class:`surveillance_env.SwarmVecEnv`); later episodes draw from those
generators. Validation uses the fixed seeds :data:`VALIDATION_SEEDS`
(10000..10099), which no training run may start from (:func:`check_training_seed`).

Examples
--------
>>> cfg = get_config("wildfire_dqn_team", "thesis")
>>> cfg.reward_scheme, cfg.batch_size, cfg.net
('team', 2000, 'thesis')
>>> get_config("flood_dqn", "quick").replace(total_swarm_steps=1000).total_swarm_steps
1000
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import Any

#: The 100 validation seeds, shared by every model and baseline (SPEC section 8).
VALIDATION_SEEDS: tuple[int, ...] = tuple(range(10_000, 10_100))

TASKS = ("wildfire", "flood")
ALGORITHMS = ("dqn", "drqn")
PRESETS = ("thesis", "quick")

#: Measurements behind the quick preset: 2 CPU cores shared with other jobs, torch 2.13 CPU with
#: one thread, compact network, 2 drones. "idle" numbers were taken with the machine otherwise
#: quiet, "loaded" ones with a load average of ~4 on the 2 cores (wall-clock seconds).
#: Projection for one quick run (12500 updates + 400k swarm steps of acting): ~8 min idle. Quoted by the docs and reports; the code does not use them.
QUICK_TIMING: dict[str, float] = {
    "env_swarm_steps_per_s": 55_000.0,  # one wildfire SurveillanceEnv, step_swarm only (results/benchmarks.md)
    "predict_ms_rows_16": 1.5,  # compact net, greedy, 16 drone rows (8 envs x 2 drones), idle
    "update_s_batch_256_idle": 0.033,  # one MultiAgentDQN gradient step, batch 256
    "update_s_batch_2000_idle": 0.76,  # the thesis batch with the compact net
    "update_s_batch_256_loaded": 0.103,  # measured inside learn(), 60k-step wildfire run
    "drqn_update_s_batch_256_loaded": 0.091,  # 32 traces of 8 (+1) steps
    "acting_ms_per_swarm_step_loaded": 0.29,  # learn() minus updates, wildfire (flood: 0.28)
    "learn_swarm_steps_per_s_loaded": 337.0,  # learn() overall, wildfire, 60k steps, 1563 updates
}


@dataclass(frozen=True)
class ExperimentConfig:
    """Every setting of one training run (defaults: the thesis's, SPEC section 7).

    Attributes
    ----------
    name : str
        Experiment name (a key of :data:`EXPERIMENTS`).
    preset : str
        The preset these settings started from (``"thesis"`` or ``"quick"``);
        :meth:`changes_from_preset` tells what was changed on top.
    task : {"wildfire", "flood"}
    n_drones : int
        N, drones per swarm (thesis: 2).
    reward_scheme : {"independent", "team", "team_sum"}
        Training reward (SPEC section 4); validation always reports the
        episode metric, the sum of the individual rewards.
    episode_steps : int or None
        Episode length in steps; None keeps the task's (5000 wildfire, 10000
        flood). Only the smoke tests shorten it.
    algorithm : {"dqn", "drqn"}
        :class:`algorithms.MultiAgentDQN` or :class:`algorithms.DRQN`.
    net : {"thesis", "compact"}
        Q-network (:mod:`algorithms.policies`).
    precision : {"fp32", "bf16"}
        Forward-pass precision (bf16: autocast + channels-last).
    device : str
        Torch device, ``"auto"`` picks a GPU when there is one.
    n_envs : int
        E, swarms stepped together (the thesis stepped one).
    torch_threads : int
        Intra-op threads of torch (1: best on a shared 2-core machine; more
        threads were 10x slower there).
    total_swarm_steps, batch_size, train_every, gradient_steps, target_update_every,
    learning_starts, buffer_size, exploration_fraction, exploration_initial_eps,
    exploration_final_eps, learning_rate, gamma, max_grad_norm
        As :class:`algorithms.SwarmDQNConfig` (periods in swarm steps, sizes in
        transitions).
    trace_length, burn_in, lstm_hidden_size, n_lstm_layers
        DRQN only, as :class:`algorithms.drqn.DRQNConfig`.
    """

    name: str = "custom"
    preset: str = "thesis"
    # -- task (SPEC sections 2-5) --------------------------------------------------------
    task: str = "wildfire"
    n_drones: int = 2  # thesis: two drones in every experiment
    reward_scheme: str = "independent"
    episode_steps: int | None = None  # task default: 5000 (wildfire), 10000 (flood)
    # -- algorithm and network (SPEC section 7) ------------------------------------------
    algorithm: str = "dqn"
    net: str = "thesis"  # reference code's network, ~0.73 M parameters
    precision: str = "fp32"
    device: str = "auto"
    n_envs: int = 1  # the thesis stepped one environment
    torch_threads: int = 1  # measured: 2 threads on 2 shared cores ran 10-20x slower
    # -- schedule, in swarm steps / transitions (SPEC section 7, thesis values) ----------
    total_swarm_steps: int = 3_000_000
    batch_size: int = 2000
    train_every: int = 100
    gradient_steps: int = 1
    target_update_every: int = 1000
    learning_starts: int = 10_000
    buffer_size: int = 100_000
    exploration_fraction: float = 0.7
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.1
    learning_rate: float = 5e-4
    gamma: float = 0.99
    max_grad_norm: float = 10.0  # Stable Baselines' default, kept by the thesis
    # -- DRQN (SPEC section 7) -----------------------------------------------------------
    trace_length: int = 8  # thesis: traces of 8 and 20 steps
    burn_in: int | None = None  # None: the first half of each trace (thesis)
    lstm_hidden_size: int | None = None  # None: LSTM(100) for the thesis net, 64 compact
    n_lstm_layers: int = 1

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {self.task!r}")
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {self.algorithm!r}")
        for name in ("n_drones", "n_envs", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.episode_steps is not None and (not isinstance(self.episode_steps, int) or self.episode_steps < 1):
            raise ValueError(f"episode_steps must be a positive integer or None, got {self.episode_steps!r}")
        # The algorithm's own config checks the rest, with its own messages.
        self.algorithm_config()

    # -- derived objects -----------------------------------------------------------------
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def replace(self, **changes: Any) -> ExperimentConfig:
        """A copy with ``changes``; unknown names raise a ``TypeError`` that lists the valid ones."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise TypeError(f"unknown experiment setting(s) {unknown}; valid: {', '.join(self.field_names())}")
        return dataclasses.replace(self, **changes)

    def changes_from_preset(self) -> dict[str, Any]:
        """Fields that differ from the named preset (all fields if the experiment is not registered)."""
        try:
            base = get_config(self.name, self.preset)
        except ValueError:
            return self.to_dict()
        return {k: v for k, v in self.to_dict().items() if getattr(base, k) != v}

    @property
    def label(self) -> str:
        """The preset's name, with ``*`` when some field was changed (as tables name it)."""
        return self.preset + ("*" if self.changes_from_preset() else "")

    def env_params(self) -> dict[str, Any]:
        """Keyword parameters of :class:`surveillance_env.SurveillanceEnv` beyond task, N and scheme."""
        return {} if self.episode_steps is None else {"episode_steps": self.episode_steps}

    def algorithm_config(self) -> Any:
        """The :class:`algorithms.SwarmDQNConfig` (or ``DRQNConfig``) these settings make."""
        if self.algorithm == "drqn":
            from algorithms.drqn import DRQNConfig as config_class
        else:
            from algorithms.madqn import SwarmDQNConfig as config_class
        names = {f.name for f in dataclasses.fields(config_class)}
        return config_class(**{k: v for k, v in dataclasses.asdict(self).items() if k in names})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExperimentConfig:
        """Inverse of :meth:`to_dict` (e.g. from a run's ``config.json``)."""
        unknown = sorted(set(data) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"unknown experiment setting(s) {unknown} in the stored config")
        return cls(**data)


def _thesis(name: str, **fields: Any) -> ExperimentConfig:
    return ExperimentConfig(name=name, preset="thesis", **fields)


def _quick(name: str, **fields: Any) -> ExperimentConfig:
    """The quick preset of an experiment: the thesis's settings with this budget on top."""
    budget: dict[str, Any] = dict(
        net="compact",  # ~23x fewer multiply-adds than the thesis net (algorithms.policies)
        device="cpu",  # the 2-core target machine; batches this small gain little on a GPU
        # 8 swarms in lockstep: one policy call per 8 swarm steps (~1.5 ms for 16 rows), and
        # still 15 points in time on the training curves (16 envs gave only 7)
        n_envs=8,
        total_swarm_steps=400_000,  # 80 wildfire episodes (10 rounds of 8), 2/15 of the thesis run
        batch_size=256,  # 0.033 s per update on an idle core vs 0.76 s at 2000 (measured, compact net)
        train_every=32,  # 12500 updates; replay ratio 4 (thesis: 10)
        target_update_every=1024,  # thesis 1000, rounded to whole VecEnv steps of 8 swarms
        learning_starts=10_000,  # thesis
        buffer_size=100_000,  # thesis: the last 50k swarm steps of 2 drones
        # epsilon reaches 0.1 at 200k swarm steps; a 120k-step probe with this schedule already
        # beat the random policy by ~600 (validation metric -2930 vs -3540 on 6 seeds)
        exploration_fraction=0.5,
    )
    budget.update(fields.pop("quick", {}))
    return ExperimentConfig(name=name, preset="quick", **fields, **budget)


def _experiment(name: str, quick: dict[str, Any] | None = None, **fields: Any) -> dict[str, ExperimentConfig]:
    return {"thesis": _thesis(name, **fields), "quick": _quick(name, quick=quick or {}, **fields)}


#: experiment name -> preset name -> config.
EXPERIMENTS: dict[str, dict[str, ExperimentConfig]] = {
    "wildfire_dqn_independent": _experiment("wildfire_dqn_independent", task="wildfire", reward_scheme="independent"),
    "wildfire_dqn_team": _experiment("wildfire_dqn_team", task="wildfire", reward_scheme="team"),
    "wildfire_drqn": _experiment("wildfire_drqn", task="wildfire", reward_scheme="independent", algorithm="drqn"),
    "flood_dqn": _experiment(
        "flood_dqn",
        task="flood",
        reward_scheme="independent",
        # 40 flood episodes of 10000 steps (5 rounds of 8): the last round ends inside the budget
        quick=dict(total_swarm_steps=400_000),
    ),
}


def get_config(name: str, preset: str = "quick") -> ExperimentConfig:
    """The config of experiment ``name`` under ``preset``."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return EXPERIMENTS[name][preset]


def check_training_seed(cfg: ExperimentConfig, seed: int) -> None:
    """Refuse a training seed whose environment seeds would reuse validation seeds."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"the training seed must be an integer >= 0, got {seed!r}")
    env_seeds = {seed + e * cfg.n_drones for e in range(cfg.n_envs)}
    clash = sorted(env_seeds & set(VALIDATION_SEEDS))
    if clash:
        raise ValueError(
            f"training seed {seed} would start environments from validation seed(s) {clash[:5]}; "
            f"use a seed below {min(VALIDATION_SEEDS) - cfg.n_envs * cfg.n_drones}"
        )


# -- command-line options generated from the dataclass ------------------------------------
_FIXED = ("name", "preset")  # chosen by the positional argument and --preset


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


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--field-name VALUE`` for every field of :class:`ExperimentConfig` (default: the preset's)."""
    hints = typing.get_type_hints(ExperimentConfig)
    group = parser.add_argument_group("experiment settings (default: the preset's value)")
    for f in dataclasses.fields(ExperimentConfig):
        if f.name in _FIXED:
            continue
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=_parser_for(hints[f.name]),
            default=argparse.SUPPRESS,
            metavar=f.name.upper(),
            help=f"thesis default: {f.default!r}",
        )


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """The preset named by ``args`` with the options that were given on top."""
    cfg = get_config(args.experiment, args.preset)
    changes = {
        name: getattr(args, name)
        for name in cfg.field_names()
        if name not in _FIXED and hasattr(args, name)
    }
    return cfg.replace(**changes) if changes else cfg


__all__ = [
    "ALGORITHMS", "EXPERIMENTS", "ExperimentConfig", "PRESETS", "QUICK_TIMING", "TASKS", "VALIDATION_SEEDS",
    "add_config_options", "check_training_seed", "config_from_args", "get_config",
]
