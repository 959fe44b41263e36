"""One configuration object per experiment, with a ``thesis`` and a ``quick`` preset.

An :class:`ExperimentConfig` holds every setting of one training run: the
task and swarm, the network and where it runs, and the algorithm's own
config, :attr:`ExperimentConfig.algo` (:class:`algorithms.SwarmDQNConfig` for
DQN, :class:`algorithms.drqn.DRQNConfig` for DRQN, whose defaults are the
thesis's), with the schedule in **swarm steps** (one decision of the whole
swarm, 0.1 s of flight; :mod:`algorithms.units` converts them to SB3's
counters). Settings are named flat everywhere (``cfg.replace(batch_size=64)``,
``--batch-size 64``), whichever of the two objects holds them. The command
line (``python -m experiments train EXP --preset P``) starts from a preset
and offers one option per field of both dataclasses (:func:`experiments.options.add_config_options`).

============================  ========  ============  ===========  ==========================
experiment                    task      algorithm     reward       thesis item
============================  ========  ============  ===========  ==========================
``wildfire_dqn_independent``  wildfire  DQN           independent  Table 7.1, Figs 7.1-7.3
``wildfire_dqn_team``         wildfire  DQN           team (mean)  Table 7.1, Fig 7.1
``wildfire_drqn``             wildfire  DRQN (L = 8)  independent  DRQN vs DQN
``flood_dqn``                 flood     DQN           independent  flood table, Figs 7.3, 7.4
``flood_dqn_team``            flood     DQN           team (mean)  flood table
============================  ========  ============  ===========  ==========================

Presets
-------
``thesis``
    The hyperparameters of the thesis (SPEC section 7) with its network:
    3e6 swarm steps, batches of 2000 transitions every 100 swarm steps,
    target copies every 1000, 10000 random swarm steps first, a buffer of
    100000 transitions, epsilon 1 -> 0.1 over 70 %, Adam 5e-4, gamma 0.99,
    one environment. A GPU job (30k updates of ~12 s each on 2 CPU cores).
``cpu``
    The quick schedule run longer (480k swarm steps; flood 400k), epsilon
    reaching 0.1 at 35 % of the run, a step size falling linearly from 5e-4
    to 1e-4, and checkpoint selection: every 48k swarm steps (flood 80k)
    the greedy policy flies the 10 held-out :data:`EVALUATION_SEEDS` and the
    best snapshot is kept (``best.zip``). What was tried and measured:
    ``results/tuning.md``.
``quick``
    The compact network and a budget sized by measurement for 2 CPU cores:
    8 swarms in lockstep, 400k swarm steps, batches of 256 every 32 swarm
    steps (12188 updates after the first 10000 swarm steps), epsilon
    1 -> 0.1 over the first half. The four committed quick runs
    (``results/training/*/quick_seed0/config.json``, which record their
    timings) took 751-957 s of CPU time each (12.5-16 min) and 2811-3204 s
    of wall time (47-53 min) on 2 CPU cores shared with other jobs, at
    0.20-0.23 s per update; a 120k-step probe of the preset already beat
    the random policy clearly.

Seeds
-----
A training run with seed ``s`` seeds the model with ``s`` and swarm ``e`` of
its ``n_envs`` with its own stream, a child of
``np.random.SeedSequence((TRAINING_STREAM_TAG, s))``
(:func:`surveillance_env.vec_env.training_streams`); later episodes of the
swarm draw from that stream. Two training seeds share no episode, and no
training episode is a validation episode: validation uses the fixed integer
seeds :data:`VALIDATION_SEEDS` (10000..10099), checkpoint selection the
integer seeds :data:`EVALUATION_SEEDS` (20000..20029; the wildfire flies the first 10), whose
streams lack the tag.

Examples
--------
>>> cfg = get_config("wildfire_dqn_team", "thesis")
>>> cfg.reward_scheme, cfg.algorithm, cfg.algo.batch_size, cfg.net
('team', 'dqn', 2000, 'thesis')
>>> get_config("flood_dqn", "quick").replace(total_swarm_steps=1000).algo.total_swarm_steps
1000
>>> get_config("wildfire_drqn", "quick").algo.trace_length
8
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from algorithms.policies import NET_NAMES as NETS
from algorithms.policies import PRECISIONS
from surveillance_env.rewards import REWARD_SCHEMES

#: The 100 validation seeds, shared by every model and baseline (SPEC section 8).
VALIDATION_SEEDS: tuple[int, ...] = tuple(range(10_000, 10_100))
#: Held-out seeds on which training scores its snapshots to select the best (never validated on).
EVALUATION_SEEDS: tuple[int, ...] = tuple(range(20_000, 20_030))

TASKS = ("wildfire", "flood")
ALGORITHMS = ("dqn", "drqn", "qmix")
PRESETS = ("thesis", "cpu", "quick")
_DEVICE = re.compile(r"auto|cpu|mps|cuda(:\d+)?")


def check_device(device: str) -> str:
    """``device`` if it names a torch device this package can train on (auto, cpu, cuda, cuda:N, mps)."""
    if not isinstance(device, str) or not _DEVICE.fullmatch(device):
        raise ValueError(f"device must be auto, cpu, cuda, cuda:N or mps, got {device!r}")
    return device


def _algorithm_configs() -> dict[str, type]:
    from algorithms.drqn import DRQNConfig
    from algorithms.madqn import SwarmDQNConfig
    from algorithms.qmix import QMIXConfig

    return {"dqn": SwarmDQNConfig, "drqn": DRQNConfig, "qmix": QMIXConfig}


def _default_algo() -> Any:
    return _algorithm_configs()["dqn"]()


#: The fields of ExperimentConfig that no option changes (the positional argument and --preset set them).
_FIXED = ("name", "preset")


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
    camera_range_m : float or None
        Range of the drones' cameras (``camera_max_range_m``, the outermost of
        the 30 rings); None keeps the thesis's 500 m. Shorter ranges see less
        with the same image shape (reduced observability).
    camera_fov_deg : float or None
        Field of view of the cameras, centred on the heading (``camera_fov_deg``);
        None keeps the thesis's 360 degrees.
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
    eval_every : int or None
        Checkpoint selection: every this many swarm steps (and at the end) the
        greedy policy flies the held-out :data:`EVALUATION_SEEDS` and the best
        snapshot is kept as ``best.zip`` beside the last one (a deviation from
        the thesis, which validated its last network). None: no evaluation.
    eval_episodes : int
        How many of the evaluation seeds each evaluation flies (1..30).
    keep_snapshots : bool
        Keep every evaluated network (``snapshots/swarm_steps_<k>.zip``), so
        that selection scores can be compared on validations of each one.
    algo : SwarmDQNConfig or DRQNConfig
        The algorithm and its hyperparameters (schedule in swarm steps, sizes
        in transitions; see those classes); its class says which algorithm
        (:attr:`algorithm`).
    """

    name: str = "custom"
    preset: str = "thesis"
    # -- task (SPEC sections 2-5) --------------------------------------------------------
    task: str = "wildfire"
    n_drones: int = 2  # thesis: two drones in every experiment
    reward_scheme: str = "independent"
    episode_steps: int | None = None  # task default: 5000 (wildfire), 10000 (flood)
    camera_range_m: float | None = None  # thesis: 500 m
    camera_fov_deg: float | None = None  # thesis: 360 degrees
    # -- network and where it runs (SPEC section 7) --------------------------------------
    net: str = "thesis"  # reference code's network, ~0.73 M parameters
    precision: str = "fp32"
    device: str = "auto"
    n_envs: int = 1  # the thesis stepped one environment
    torch_threads: int = 1  # measured: 2 threads on 2 shared cores ran 10-20x slower
    # -- checkpoint selection on held-out seeds (not in the thesis) ------------------------
    eval_every: int | None = None
    eval_episodes: int = 10
    keep_snapshots: bool = False
    # -- the algorithm: its own config, thesis defaults (algorithms.madqn / algorithms.drqn)
    algo: Any = field(default_factory=_default_algo)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {self.task!r}")
        for name in ("n_drones", "n_envs", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("episode_steps", "eval_every"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
        if not isinstance(self.keep_snapshots, bool):
            raise ValueError(f"keep_snapshots must be true or false, got {self.keep_snapshots!r}")
        if not isinstance(self.eval_episodes, int) or not 1 <= self.eval_episodes <= len(EVALUATION_SEEDS):
            raise ValueError(
                f"eval_episodes must be an integer in 1..{len(EVALUATION_SEEDS)}, got {self.eval_episodes!r}"
            )
        for name, allowed in (("reward_scheme", REWARD_SCHEMES), ("net", NETS), ("precision", PRECISIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        check_device(self.device)
        for name, top in (("camera_range_m", None), ("camera_fov_deg", 360.0)):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < float("inf"):
                raise ValueError(f"{name} must be a positive number or None, got {value!r}")
            if top is not None and value > top:
                raise ValueError(f"{name} must be at most {top:g}, got {value!r}")
        base = _algorithm_configs()["dqn"]
        if not isinstance(self.algo, base):
            raise TypeError(f"algo must be a {base.__name__} or DRQNConfig, got {type(self.algo).__name__}")

    # -- names -----------------------------------------------------------------------------
    @property
    def algorithm(self) -> str:
        """``"dqn"``, ``"drqn"`` or ``"qmix"``: which algorithm :attr:`algo` configures."""
        for name, config_class in _algorithm_configs().items():
            if type(self.algo) is config_class:
                return name
        return "dqn"  # a subclass of the DQN's config the package does not name

    @classmethod
    def own_names(cls) -> tuple[str, ...]:
        """The settings this class holds itself (not the algorithm's)."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name != "algo")

    def setting_names(self) -> tuple[str, ...]:
        """Every setting of this config, flat: own fields, ``algorithm``, then the fields of :attr:`algo`."""
        return (*self.own_names(), "algorithm", *(f.name for f in dataclasses.fields(self.algo)))

    # -- derived objects -----------------------------------------------------------------
    def replace(self, **changes: Any) -> ExperimentConfig:
        """A copy with ``changes``, named flat (``batch_size=64``, ``algorithm="drqn"``, ``net="compact"``).

        ``algorithm`` switches the class of :attr:`algo`, keeping the fields both
        have; an ``algo`` object replaces it whole. Unknown names raise a
        ``TypeError`` that lists the valid ones.
        """
        changes = dict(changes)
        algo = changes.pop("algo", self.algo)
        if "algorithm" in changes:
            configs = _algorithm_configs()
            wanted = changes.pop("algorithm")
            if wanted not in configs:
                raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {wanted!r}")
            if type(algo) is not configs[wanted]:
                keep = {f.name for f in dataclasses.fields(configs[wanted])}
                algo = configs[wanted](**{k: v for k, v in dataclasses.asdict(algo).items() if k in keep})
        own = {k: changes.pop(k) for k in list(changes) if k in self.own_names()}
        if changes:
            algo_names = {f.name for f in dataclasses.fields(algo)}
            unknown = sorted(set(changes) - algo_names)
            if unknown:
                hints = [
                    f"{', '.join(names)}: {other.upper()} only"
                    for other, names in _fields_only_in(unknown).items()
                    if other != self.algorithm
                ]
                hint = f" ({'; '.join(hints)}, and this config trains {self.algorithm.upper()})" if hints else ""
                valid = ", ".join(n for n in self.setting_names() if n not in _FIXED)
                raise TypeError(f"unknown experiment setting(s) {unknown}{hint}; valid: {valid}")
            algo = dataclasses.replace(algo, **changes)
        return dataclasses.replace(self, **own, algo=algo)

    def flat(self) -> dict[str, Any]:
        """Every setting by its flat name (:meth:`setting_names`)."""
        return {
            **{k: getattr(self, k) for k in self.own_names()},
            "algorithm": self.algorithm,
            **dataclasses.asdict(self.algo),
        }

    def changes_from_preset(self) -> dict[str, Any]:
        """Settings (flat names) that differ from the named preset (all of them if the experiment is not registered)."""
        try:
            base = get_config(self.name, self.preset)
        except ValueError:
            return self.flat()
        ref = base.flat()
        return {k: v for k, v in self.flat().items() if k not in ref or ref[k] != v}

    @property
    def label(self) -> str:
        """The preset's name, with ``*`` when some field was changed (as tables name it)."""
        return self.preset + ("*" if self.changes_from_preset() else "")

    def env_params(self) -> dict[str, Any]:
        """Keyword parameters of :class:`surveillance_env.SurveillanceEnv` beyond task, N and scheme."""
        params: dict[str, Any] = {}
        if self.episode_steps is not None:
            params["episode_steps"] = self.episode_steps
        if self.camera_range_m is not None:
            params["camera_max_range_m"] = float(self.camera_range_m)
        if self.camera_fov_deg is not None:
            params["camera_fov_deg"] = float(self.camera_fov_deg)
        return params

    def to_dict(self) -> dict[str, Any]:
        """The own fields, ``algorithm``, and ``algo`` as a dict (what a run's ``config.json`` holds)."""
        return {
            **{k: getattr(self, k) for k in self.own_names()},
            "algorithm": self.algorithm,
            "algo": dataclasses.asdict(self.algo),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExperimentConfig:
        """Inverse of :meth:`to_dict`; also reads the flat configs of earlier runs.

        Before the algorithm's config was composed, runs stored every setting in
        one flat dict, and DQN runs carried the DRQN fields too (unused): those
        are dropped for DQN. Settings the old format lacked keep their defaults.
        """
        data = dict(data)
        algorithm = data.pop("algorithm", "dqn")
        configs = _algorithm_configs()
        if algorithm not in configs:
            raise ValueError(f"unknown algorithm {algorithm!r} in the stored config")
        own = {k: data.pop(k) for k in list(data) if k in cls.own_names()}
        if "algo" in data:
            algo_data = data.pop("algo")
        else:  # the flat format
            algo_data = {
                k: data.pop(k) for k in list(data) if k in {f.name for f in dataclasses.fields(configs["drqn"])}
            }
            if algorithm == "dqn":
                dqn_names = {f.name for f in dataclasses.fields(configs["dqn"])}
                algo_data = {k: v for k, v in algo_data.items() if k in dqn_names}
        if data:
            raise ValueError(f"unknown experiment setting(s) {sorted(data)} in the stored config")
        unknown = sorted(set(algo_data) - {f.name for f in dataclasses.fields(configs[algorithm])})
        if unknown:
            raise ValueError(f"unknown {algorithm} setting(s) {unknown} in the stored config")
        return cls(**own, algo=configs[algorithm](**algo_data))


def _fields_only_in(names: list[str]) -> dict[str, list[str]]:
    """Of ``names``, those that are fields of one algorithm's config only, by algorithm."""
    configs = _algorithm_configs()
    dqn_names = {f.name for f in dataclasses.fields(configs["dqn"])}
    out: dict[str, list[str]] = {}
    for algorithm, config_class in configs.items():
        own = {f.name for f in dataclasses.fields(config_class)} - dqn_names
        found = sorted(set(names) & own)
        if found:
            out[algorithm] = found
    return out


def _config(name: str, preset: str, algorithm: str = "dqn", **settings: Any) -> ExperimentConfig:
    return ExperimentConfig(name=name, preset=preset, algo=_algorithm_configs()[algorithm]()).replace(**settings)


def _thesis(name: str, **settings: Any) -> ExperimentConfig:
    return _config(name, "thesis", **settings)


def _quick(name: str, **settings: Any) -> ExperimentConfig:
    """The quick preset of an experiment: the thesis's settings with this budget on top."""
    budget: dict[str, Any] = dict(
        net="compact",  # ~23x fewer multiply-adds than the thesis net (algorithms.policies)
        device="cpu",  # the 2-core target machine; batches this small gain little on a GPU
        # 8 swarms in lockstep: one policy call per 8 swarm steps (~1.5 ms for 16 rows), and
        # still 15 points in time on the training curves (16 envs gave only 7)
        n_envs=8,
        total_swarm_steps=400_000,  # 80 wildfire episodes (10 rounds of 8), 2/15 of the thesis run
        batch_size=256,  # 0.033 s per update on an idle core vs 0.76 s at 2000 (measured, compact net)
        train_every=32,  # 12188 updates after learning_starts; replay ratio 4 (thesis: 10)
        target_update_every=1024,  # thesis 1000, rounded to whole VecEnv steps of 8 swarms
        learning_starts=10_000,  # thesis
        buffer_size=100_000,  # thesis: the last 50k swarm steps of 2 drones
        # epsilon reaches 0.1 at 200k swarm steps; a 120k-step probe with this schedule already
        # beat the random policy by ~600 (validation metric -2930 vs -3540 on 6 seeds)
        exploration_fraction=0.5,
    )
    budget.update(settings.pop("quick", {}))
    return _config(name, "quick", **settings, **budget)


def _cpu(name: str, **settings: Any) -> ExperimentConfig:
    """The cpu preset: the quick schedule, longer, with checkpoint selection (see results/tuning.md)."""
    budget: dict[str, Any] = dict(
        net="compact",
        device="cpu",
        n_envs=8,
        total_swarm_steps=480_000,  # 96 wildfire episodes (12 rounds of 8 swarms)
        batch_size=256,
        train_every=32,
        target_update_every=1024,
        learning_starts=10_000,
        buffer_size=100_000,
        # epsilon reaches 0.1 at 168k swarm steps, leaving 65 % of the run to exploit and refine
        exploration_fraction=0.35,
        # the quick runs' greedy scores swung by ~1000 between snapshots 40k steps apart: a step
        # size falling to a fifth damps the late swings
        final_learning_rate=1e-4,
        # 10 greedy evaluations on 10 held-out seeds (~36 s each on one core in float64; they fly the
        # certified actions, the same ones, faster: results/benchmarks.md, validation)
        eval_every=48_000,
        eval_episodes=10,
    )
    budget.update(settings.pop("cpu", {}))
    return _config(name, "cpu", **settings, **budget)


def _experiment(
    name: str, quick: dict[str, Any] | None = None, cpu: dict[str, Any] | None = None, **settings: Any
) -> dict[str, ExperimentConfig]:
    return {
        "thesis": _thesis(name, **settings),
        "cpu": _cpu(name, cpu=cpu or {}, **settings),
        "quick": _quick(name, quick=quick or {}, **settings),
    }


#: Camera ranges (m) of the reduced-observability study; 500 m is the thesis's camera.
BEYOND_CAMERA_RANGES_M: tuple[int, ...] = (500, 200, 100)
#: Swarm sizes of the scaling study; 2 is the thesis's.
BEYOND_SWARM_SIZES: tuple[int, ...] = (1, 2, 3, 5)

#: Footprint radius (m) of the coverage that wildfire validations record
#: (:func:`surveillance_env.coverage.coverage`): the inner 17 of the 30 range rings, where
#: the camera samples the ground densely (with the full 500 m two drones see every burning cell).
COVERAGE_RANGE_M = 100.0

#: The cpu preset of every flood experiment, both rewards (results/tuning.md, "The flood"):
#: 60 flood episodes (twice as long as the wildfire's), epsilon 0.1 at 210k swarm steps; 8
#: evaluations on 30 held-out seeds (10 selected poorly: floods that vanish dominate a
#: 10-episode mean), every evaluated network kept for the selection study.
FLOOD_CPU: dict[str, Any] = dict(total_swarm_steps=600_000, eval_every=75_000, eval_episodes=30, keep_snapshots=True)

#: experiment name -> preset name -> config.
EXPERIMENTS: dict[str, dict[str, ExperimentConfig]] = {
    "wildfire_dqn_independent": _experiment("wildfire_dqn_independent", task="wildfire", reward_scheme="independent"),
    "wildfire_dqn_team": _experiment("wildfire_dqn_team", task="wildfire", reward_scheme="team"),
    "wildfire_drqn": _experiment("wildfire_drqn", task="wildfire", reward_scheme="independent", algorithm="drqn"),
    **{
        name: _experiment(
            name,
            task="flood",
            reward_scheme=scheme,
            # 40 flood episodes of 10000 steps (5 rounds of 8): the last round ends inside the budget
            quick=dict(total_swarm_steps=400_000),
            cpu=FLOOD_CPU,
        )
        for name, scheme in (("flood_dqn", "independent"), ("flood_dqn_team", "team"))
    },
    # -- beyond the thesis (README "Beyond the thesis"): centralized training ----------------
    "wildfire_qmix": _experiment("wildfire_qmix", task="wildfire", reward_scheme="team", algorithm="qmix"),
    # -- memory when the drones see less (thesis 8.2.1): 500 m is wildfire_dqn_independent / _drqn
    **{
        name: _experiment(name, task="wildfire", reward_scheme="independent", camera_range_m=float(r), **algo)
        for r in BEYOND_CAMERA_RANGES_M
        if r != 500
        for name, algo in (
            (f"wildfire_dqn_cam{r}", {}),
            (f"wildfire_drqn_cam{r}", {"algorithm": "drqn"}),
            (f"wildfire_drqn32_cam{r}", {"algorithm": "drqn", "trace_length": 32}),
        )
    },
    # -- swarm size (the thesis flew 2 drones: wildfire_dqn_independent) ---------------------
    **{
        f"wildfire_dqn_n{n}": _experiment(
            f"wildfire_dqn_n{n}", task="wildfire", reward_scheme="independent", n_drones=n
        )
        for n in BEYOND_SWARM_SIZES
        if n != 2
    },
}


#: The thesis's experiments (Tables 7.1 and 7.2, DRQN vs DQN, the flood); the others go beyond it.
THESIS_EXPERIMENTS: tuple[str, ...] = (
    "wildfire_dqn_independent",
    "wildfire_dqn_team",
    "wildfire_drqn",
    "flood_dqn",
    "flood_dqn_team",
)


def validated_snapshots(name: str) -> tuple[str, ...]:
    """The snapshots a sweep validates by default for experiment ``name``.

    The thesis's experiments: ``("best", "last")`` (their tables show the
    selected snapshot beside the last network, which the thesis validated).
    The studies beyond the thesis compare selected snapshots only, so their
    experiments validate ``("best",)``: a validation costs 5-17 min of one
    core, a third of a run. A run without a selected snapshot validates its
    last network instead (:func:`experiments.sweep.validate_run`).

    >>> validated_snapshots("wildfire_drqn"), validated_snapshots("wildfire_qmix")
    (('best', 'last'), ('best',))
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    return ("best", "last") if name in THESIS_EXPERIMENTS else ("best",)


def get_config(name: str, preset: str = "quick") -> ExperimentConfig:
    """The config of experiment ``name`` under ``preset``."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return EXPERIMENTS[name][preset]


def check_training_seed(cfg: ExperimentConfig, seed: int) -> None:
    """Refuse a training seed that is not an integer >= 0.

    Training streams (:func:`surveillance_env.vec_env.training_streams`) are
    tagged SeedSequences, so no training seed can fly a validation episode.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"the training seed must be an integer >= 0, got {seed!r}")


__all__ = [
    "ALGORITHMS",
    "EVALUATION_SEEDS",
    "EXPERIMENTS",
    "ExperimentConfig",
    "PRESETS",
    "TASKS",
    "THESIS_EXPERIMENTS",
    "VALIDATION_SEEDS",
    "check_training_seed",
    "get_config",
    "validated_snapshots",
]
