"""The identity of a run: what every command resolves folders, files and names through.

Two kinds of run are validated and compared:

:class:`TrainedRun`
    One network of a training run: experiment, preset, training seed and
    snapshot (``best``, the network selected on held-out seeds, ``last``, or
    a kept evaluated network ``swarm_steps_<k>``, 7 digits, in the run's
    ``snapshots/``). It owns the training folder, the model file, the validation folder and
    the name ``EXP__PRESET__seedS_SNAPSHOT``.
:class:`BaselineRun`
    A policy that is not trained (``random``, ``heuristic``) under one
    condition of the studies: the swarm size N and the camera range. Its name
    is the policy alone at the thesis's conditions (N = 2, 500 m), else the
    policy and the condition that differs (``heuristic__n5``,
    ``random__cam100``).

A third kind, :class:`BenchmarlRun`, is one network of a run of BenchMARL's
algorithms (:mod:`experiments.benchmarl_runs`), named
``benchmarl-ALGORITHM__PRESET__seedS_SNAPSHOT``.

One folder-name format holds for every validation, ``results/validation/TASK/NAME/``,
and :func:`parse_run` reads any such name back; :func:`validated_runs` lists
the runs whose validation a results folder holds. Nothing else builds or
parses these names.

Examples
--------
>>> run = TrainedRun("wildfire_drqn", "cpu", 3, "best")
>>> run.name, run.task, run.model_file("results").as_posix()
('wildfire_drqn__cpu__seed3_best', 'wildfire', 'results/training/wildfire_drqn/cpu_seed3/best.zip')
>>> parse_run("wildfire_drqn__cpu__seed3_best") == run
True
>>> BaselineRun("heuristic", n_drones=5).name, parse_run("random__cam100")
('heuristic__n5', BaselineRun(policy='random', n_drones=2, camera_range_m=100.0))
>>> parse_run("no such run") is None
True
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments import paths

#: Snapshots of a training run: the network selected on held-out seeds, and the last one.
SNAPSHOTS: tuple[str, ...] = paths.SNAPSHOTS
#: The thesis's conditions, at which a baseline's name is its policy alone.
THESIS_N_DRONES = 2
THESIS_CAMERA_RANGE_M = 500.0

#: A kept evaluated network of a run (``experiments.callbacks.snapshot_label``).
KEPT_SNAPSHOT = re.compile(r"^swarm_steps_\d{7}$")
_TRAINED = re.compile(
    r"^(?P<experiment>\w+?)__(?P<preset>[a-z]+)__seed(?P<seed>\d+)_(?P<snapshot>best|last|swarm_steps_\d{7})$"
)
#: BenchMARL's algorithms that this package trains and validates (:mod:`experiments.benchmarl_runs`).
BENCHMARL_ALGORITHMS: tuple[str, ...] = ("mappo", "ippo", "qmix", "vdn")
_BENCHMARL = re.compile(
    r"^benchmarl-(?P<algorithm>[a-z]+)__(?P<preset>[a-z]+)__seed(?P<seed>\d+)_(?P<snapshot>best|last)$"
)
_BASELINE = re.compile(r"^(?P<policy>random|heuristic)(?:__n(?P<n>\d+)|__cam(?P<cam>\d+(?:\.\d+)?))?$")


@dataclass(frozen=True, order=True)
class TrainedRun:
    """One network of a training run (module docstring)."""

    experiment: str
    preset: str
    seed: int
    snapshot: str = "best"

    def __post_init__(self) -> None:
        if self.snapshot not in SNAPSHOTS and not KEPT_SNAPSHOT.match(self.snapshot):
            raise ValueError(f"snapshot must be one of {SNAPSHOTS} or swarm_steps_<7 digits>, got {self.snapshot!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"the training seed must be an integer >= 0, got {self.seed!r}")

    @property
    def config(self) -> Any:
        """The experiment's :class:`~experiments.config.ExperimentConfig` under this preset."""
        from experiments.config import get_config

        return get_config(self.experiment, self.preset)

    @property
    def task(self) -> str:
        return str(self.config.task)

    @property
    def name(self) -> str:
        """``EXP__PRESET__seedS_SNAPSHOT``: the name of its validation folder."""
        return f"{self.experiment}__{self.preset}__seed{self.seed}_{self.snapshot}"

    def training_dir(self, results: str | Path = paths.RESULTS) -> Path:
        """``training/EXP/PRESET_seedS/``: the run's folder (both snapshots share it)."""
        return paths.run_dir(self.experiment, self.preset, self.seed, results)

    def model_file(self, results: str | Path = paths.RESULTS) -> Path:
        """``best.zip``, ``model.zip`` (the last network) or ``snapshots/swarm_steps_<k>.zip`` in the training folder."""
        if KEPT_SNAPSHOT.match(self.snapshot):
            return self.training_dir(results) / "snapshots" / f"{self.snapshot}.zip"
        name = paths.BEST_MODEL_NAME if self.snapshot == "best" else paths.MODEL_NAME
        return self.training_dir(results) / name

    def validation_dir(self, results: str | Path = paths.RESULTS, changes: dict | None = None) -> Path:
        return paths.validation_dir(self.task, self.name, results, changes)

    def episodes_csv(self, results: str | Path = paths.RESULTS) -> Path:
        return self.validation_dir(results) / paths.EPISODES_CSV

    def with_snapshot(self, snapshot: str) -> TrainedRun:
        return TrainedRun(self.experiment, self.preset, self.seed, snapshot)


@dataclass(frozen=True, order=True)
class BaselineRun:
    """A policy that is not trained, under one condition (module docstring)."""

    policy: str
    n_drones: int = THESIS_N_DRONES
    camera_range_m: float | None = None

    def __post_init__(self) -> None:
        if self.policy not in paths.BASELINES:
            raise ValueError(f"unknown baseline {self.policy!r}; choose one of {', '.join(paths.BASELINES)}")
        n, camera = self.n_drones, self.camera_range_m
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_drones must be a positive integer, got {n!r}")
        if camera is not None:
            if isinstance(camera, bool) or not isinstance(camera, (int, float)) or not camera > 0:
                raise ValueError(f"camera_range_m must be a positive number, got {camera!r}")
            # the thesis's camera is no condition: one name, one folder
            object.__setattr__(self, "camera_range_m", None if camera == THESIS_CAMERA_RANGE_M else float(camera))
        if n != THESIS_N_DRONES and self.camera_range_m is not None:
            raise ValueError(
                f"one condition differs from the thesis's at a time: got {n} drones and a {camera:g} m camera"
            )

    @property
    def name(self) -> str:
        """``POLICY``, ``POLICY__nN`` or ``POLICY__camR``."""
        if self.n_drones != THESIS_N_DRONES:
            return f"{self.policy}__n{self.n_drones}"
        if self.camera_range_m is not None:
            return f"{self.policy}__cam{self.camera_range_m:g}"
        return self.policy

    def env_params(self) -> dict[str, Any]:
        """Environment parameters of the condition beyond N (the camera range)."""
        return {} if self.camera_range_m is None else {"camera_max_range_m": self.camera_range_m}

    def make_policy(self, random_seed: int = 0) -> Any:
        """The lockstep policy: the random one (seeded), or the hand-written controller built for the camera.

        At a reduced camera range the controller reads that camera's range
        rings (:class:`surveillance_env.aircraft.AircraftParams`).
        """
        from experiments.lockstep import HeuristicLockstep, RandomPolicy

        if self.policy == "random":
            return RandomPolicy(random_seed)
        if self.camera_range_m is None:
            return HeuristicLockstep()
        from surveillance_env.aircraft import AircraftParams

        return HeuristicLockstep(aircraft=AircraftParams(camera_max_range_m=self.camera_range_m))

    def validation_dir(self, task: str, results: str | Path = paths.RESULTS, changes: dict | None = None) -> Path:
        return paths.validation_dir(task, self.name, results, changes)

    def episodes_csv(self, task: str, results: str | Path = paths.RESULTS) -> Path:
        return self.validation_dir(task, results) / paths.EPISODES_CSV


@dataclass(frozen=True, order=True)
class BenchmarlRun:
    """One network of a BenchMARL training run on the wildfire (:mod:`experiments.benchmarl_runs`).

    Its training folder is ``training/benchmarl_ALGORITHM/PRESET_seedS/`` (``best.pt``,
    ``last.pt``), its validation folder's name ``benchmarl-ALGORITHM__PRESET__seedS_SNAPSHOT``.

    >>> run = BenchmarlRun("mappo", "cpu", 1, "last")
    >>> run.name, run.training_dir("results").as_posix()
    ('benchmarl-mappo__cpu__seed1_last', 'results/training/benchmarl_mappo/cpu_seed1')
    >>> parse_run(run.name) == run
    True
    """

    algorithm: str
    preset: str
    seed: int
    snapshot: str = "best"
    task: str = "wildfire"

    def __post_init__(self) -> None:
        if self.algorithm not in BENCHMARL_ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(BENCHMARL_ALGORITHMS)}, got {self.algorithm!r}")
        if self.snapshot not in SNAPSHOTS:
            raise ValueError(f"snapshot must be one of {SNAPSHOTS}, got {self.snapshot!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"the training seed must be an integer >= 0, got {self.seed!r}")

    @property
    def experiment(self) -> str:
        """``benchmarl_ALGORITHM``: the name its training folder is kept under."""
        return f"benchmarl_{self.algorithm}"

    @property
    def name(self) -> str:
        return f"benchmarl-{self.algorithm}__{self.preset}__seed{self.seed}_{self.snapshot}"

    def training_dir(self, results: str | Path = paths.RESULTS) -> Path:
        return paths.run_dir(self.experiment, self.preset, self.seed, results)

    def model_file(self, results: str | Path = paths.RESULTS) -> Path:
        return self.training_dir(results) / f"{self.snapshot}.pt"

    def validation_dir(self, results: str | Path = paths.RESULTS, changes: dict | None = None) -> Path:
        return paths.validation_dir(self.task, self.name, results, changes)

    def episodes_csv(self, results: str | Path = paths.RESULTS) -> Path:
        return self.validation_dir(results) / paths.EPISODES_CSV

    def with_snapshot(self, snapshot: str) -> BenchmarlRun:
        return BenchmarlRun(self.algorithm, self.preset, self.seed, snapshot, self.task)


def parse_run(name: str) -> TrainedRun | BaselineRun | BenchmarlRun | None:
    """The run a validation folder's name stands for, or None for a name of no run."""
    match = _BENCHMARL.match(name)
    if match:
        return BenchmarlRun(match["algorithm"], match["preset"], int(match["seed"]), match["snapshot"])
    match = _TRAINED.match(name)
    if match:
        return TrainedRun(match["experiment"], match["preset"], int(match["seed"]), match["snapshot"])
    match = _BASELINE.match(name)
    if match:
        if match["n"] is not None:
            return BaselineRun(match["policy"], n_drones=int(match["n"]))
        cam = float(match["cam"]) if match["cam"] is not None else None
        return BaselineRun(match["policy"], camera_range_m=cam)
    return None


def validated_runs(task: str, results: str | Path = paths.RESULTS) -> list[TrainedRun | BaselineRun | BenchmarlRun]:
    """Every run whose validation ``results`` holds for ``task`` (folders with an ``episodes.csv``), sorted by name."""
    root = Path(results) / "validation" / task
    if not root.is_dir():
        return []
    found = []
    for folder in sorted(root.iterdir()):
        run = parse_run(folder.name)
        if run is not None and (folder / paths.EPISODES_CSV).is_file():
            found.append(run)
    return found


def trained_runs(
    task: str,
    results: str | Path = paths.RESULTS,
    experiment: str | None = None,
    preset: str | None = None,
    snapshot: str | None = None,
) -> list[TrainedRun]:
    """The validated :class:`TrainedRun` of ``task``, optionally of one experiment, preset and snapshot."""
    return [
        run
        for run in validated_runs(task, results)
        if isinstance(run, TrainedRun)
        and (experiment is None or run.experiment == experiment)
        and (preset is None or run.preset == preset)
        and (snapshot is None or run.snapshot == snapshot)
    ]


def find_validations(
    task: str, experiment: str, preset: str, results: str | Path = paths.RESULTS
) -> dict[tuple[str, int], Path]:
    """``{(snapshot, seed): episodes.csv}`` of every validated best and last network of ``experiment`` under
    ``preset`` (what the tables compare; a kept snapshot's validation is not one of them). A BenchMARL run's
    experiment is ``benchmarl_ALGORITHM`` (:attr:`BenchmarlRun.experiment`)."""
    return {
        (run.snapshot, run.seed): run.episodes_csv(results)
        for run in validated_runs(task, results)
        if isinstance(run, (TrainedRun, BenchmarlRun))
        and run.experiment == experiment
        and run.preset == preset
        and run.snapshot in SNAPSHOTS
    }


def median_seed(experiment: str, preset: str, results: str | Path = paths.RESULTS) -> tuple[int, str]:
    """The training seed of the median validation of ``experiment`` under ``preset``, and why it was chosen.

    The seeds are ranked by the mean episode metric of their validation (the
    selected snapshot where the seed has one, else the last network); with
    an even count the lower of the two middle seeds. Without any validation:
    seed 0.
    """
    from experiments.config import get_config
    from experiments.validate import read_episodes

    found = find_validations(get_config(experiment, preset).task, experiment, preset, results)
    means = {}
    for (snapshot, seed), csv in found.items():
        if snapshot == "best" or ("best", seed) not in found:
            means[seed] = float(read_episodes(csv)["metric"].mean())
    if not means:
        return 0, "no validated seed"
    ranked = sorted(means, key=lambda s: (means[s], s))
    seed = ranked[(len(ranked) - 1) // 2]
    return seed, f"the median of its {len(ranked)} validated seed{'s' if len(ranked) > 1 else ''}"


def training_seeds(experiment: str, preset: str, results: str | Path = paths.RESULTS) -> list[int]:
    """Training seeds of ``experiment`` under ``preset`` with a finished training folder, in order."""
    root = Path(results) / "training" / experiment
    seeds = []
    if root.is_dir():
        for folder in root.iterdir():
            head, _, seed = folder.name.rpartition("_seed")
            if head == preset and seed.isdigit() and (folder / paths.MODEL_NAME).is_file():
                seeds.append(int(seed))
    return sorted(seeds)


__all__ = [
    "BENCHMARL_ALGORITHMS",
    "SNAPSHOTS",
    "BaselineRun",
    "BenchmarlRun",
    "TrainedRun",
    "find_validations",
    "median_seed",
    "parse_run",
    "trained_runs",
    "training_seeds",
    "validated_runs",
]
