"""BenchMARL's algorithms trained on the wildfire, selected and validated as this package's own runs.

:func:`train_benchmarl` trains one of :data:`ALGORITHMS` (MAPPO, IPPO, QMIX,
VDN) with one training seed under the :class:`Protocol` of a preset, and
writes a run folder as :mod:`experiments.train` does, with the policy in
place of the DQN::

    results/training/benchmarl_<algorithm>/<preset>_seed<s>/
        best.pt, last.pt      the policy's state dict: the best greedy evaluation, and the end of training
        training_log.csv      one row per finished training episode (mean drone return)
        evaluations.csv       the greedy evaluations on the held-out seeds (as the DQN's)
        config.json           the protocol, BenchMARL's settings, the digests of the files above

:func:`validate_benchmarl` flies a snapshot on the 100 validation seeds
through :class:`~experiments.benchmarl_tasks.BenchmarlPolicy` (the float64
network's actions, most of them proven from float32: the CSV is the same on
any x86-64 CPU) into
``results/validation/<task>/benchmarl-<algorithm>__<preset>__seed<s>_<snapshot>/``
(:class:`experiments.runs.BenchmarlRun`). ``python -m experiments benchmarl``
does both for a grid of algorithms and seeds, skipping what is done.

The protocol is the cpu preset's, in BenchMARL's units. BenchMARL counts
frames as swarm steps (one per swarm and step), the unit of the DQN's
budget, so a run collects ``total_swarm_steps`` frames from the same
``n_envs`` swarms, and every ``eval_every`` frames its deterministic policy
flies the same held-out evaluation seeds as the DQN's (the best is kept).
The off-policy algorithms (QMIX, VDN) get the DQN's replay settings: the
same epsilon schedule, replay memory (in swarm steps), random steps first,
one update of 128 swarm transitions (256 drone transitions) every 32 swarm
steps, a hard target copy every 1024 swarm steps. The on-policy ones (MAPPO,
IPPO) collect 6000 frames a batch (BenchMARL's default) and take
:attr:`Protocol.ppo_epochs` passes over it in minibatches of 400 (BenchMARL's
default is 45 passes: on one CPU core that would be 7900 s of updates a run,
against 1200 s for the whole DQN run; 5 cost about 900 s). Every algorithm
uses the DQN's initial step size, constant, and BenchMARL's defaults for the
rest (clipping, GAE's lambda, the mixer). The networks are BenchMARL's CNN
shaped as the compact Q-network: 3 convolutions 3x3 of stride 2 with 16, 32,
32 channels, then 2 dense layers of 64 over the image and the features;
MAPPO's critic is an MLP of the global state.

MAPPO and IPPO learn from the independent reward (as ``wildfire_dqn_independent``),
QMIX and VDN from the team reward (as ``wildfire_qmix``: a mixer fits one
value for the swarm). MAPPO's critic and QMIX's mixer read the swarm's global
state; IPPO's critic is a second CNN over each drone's own observation.

Needs ``pip install -c constraints.txt -e ".[benchmarl]"``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import os
import tempfile
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch
from benchmarl.experiment.callback import Callback

from experiments import paths, storage
from experiments.config import EVALUATION_SEEDS, VALIDATION_SEEDS, get_config
from experiments.provenance import run_record, write_config
from experiments.runs import BenchmarlRun

#: Algorithm -> (BenchMARL config class name, reward scheme it learns from).
ALGORITHMS: dict[str, tuple[str, str]] = {
    "mappo": ("MappoConfig", "independent"),
    "ippo": ("IppoConfig", "independent"),
    "qmix": ("QmixConfig", "team"),
    "vdn": ("VdnConfig", "team"),
}
#: The algorithms that read the swarm's global state (a centralized critic, QMIX's mixer).
CENTRALIZED = ("mappo", "qmix")
LOG_COLUMNS = ["episode", "swarm_steps", "mean_drone_return", "env", "wall_time_s"]
EVALUATION_COLUMNS = ["swarm_steps", "mean_metric", "std_metric", "episodes", "wall_time_s"]


def check_algorithm(algorithm: str) -> str:
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    return algorithm


@dataclass(frozen=True)
class Protocol:
    """What one BenchMARL run is given (module docstring); :func:`protocol` makes it from a preset."""

    task: str = "wildfire"
    n_drones: int = 2
    frames: int = 480_000
    n_envs: int = 8
    eval_every: int | None = 48_000
    eval_episodes: int = 10
    learning_rate: float = 5e-4
    gamma: float = 0.99
    # on-policy
    ppo_frames_per_batch: int = 6000
    ppo_minibatch: int = 400
    ppo_epochs: int = 5
    # off-policy
    replay_frames_per_batch: int = 1600
    train_every: int = 32
    train_batch: int = 128
    memory: int = 50_000
    random_frames: int = 10_000
    initial_eps: float = 1.0
    final_eps: float = 0.1
    anneal_frames: int = 168_000
    target_every: int = 1024
    env_params: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("frames", "n_envs", "ppo_frames_per_batch", "replay_frames_per_batch", "train_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("ppo_frames_per_batch", "replay_frames_per_batch"):
            if getattr(self, name) % self.n_envs:
                raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of n_envs ({self.n_envs})")
        if self.replay_frames_per_batch % self.train_every:
            raise ValueError(
                f"replay_frames_per_batch ({self.replay_frames_per_batch}) must be a multiple of train_every "
                f"({self.train_every})"
            )
        if not 1 <= self.eval_episodes <= len(EVALUATION_SEEDS):
            raise ValueError(f"eval_episodes must be in 1..{len(EVALUATION_SEEDS)}, got {self.eval_episodes!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def protocol(preset: str = "cpu", task: str = "wildfire", **changes: Any) -> Protocol:
    """The protocol of ``preset``: the DQN's budget, evaluations and replay settings (module docstring)."""
    experiment = {"wildfire": "wildfire_dqn_independent", "flood": "flood_dqn"}.get(task)
    if experiment is None:
        raise ValueError(f"task must be wildfire or flood, got {task!r}")
    cfg = get_config(experiment, preset)
    algo = cfg.algo
    frames = int(algo.total_swarm_steps)
    base = Protocol(
        task=task,
        n_drones=int(cfg.n_drones),
        frames=frames,
        n_envs=int(cfg.n_envs),
        eval_every=cfg.eval_every,
        eval_episodes=int(cfg.eval_episodes),
        learning_rate=float(algo.learning_rate),
        gamma=float(algo.gamma),
        train_every=int(algo.train_every),
        memory=int(algo.buffer_size) // int(cfg.n_drones),
        random_frames=int(algo.learning_starts),
        initial_eps=float(algo.exploration_initial_eps),
        final_eps=float(algo.exploration_final_eps),
        anneal_frames=int(round(float(algo.exploration_fraction) * frames)),
        target_every=int(algo.target_update_every),
    )
    return dataclasses.replace(base, **changes)


# -- BenchMARL's objects ----------------------------------------------------------------------------
def _cnn() -> Any:
    from benchmarl.models import CnnConfig

    return CnnConfig(
        cnn_num_cells=[16, 32, 32],
        cnn_kernel_sizes=3,
        cnn_strides=2,
        cnn_paddings=1,
        cnn_activation_class=torch.nn.ReLU,
        mlp_num_cells=[64, 64],
        mlp_layer_class=torch.nn.Linear,
        mlp_activation_class=torch.nn.ReLU,
    )


def experiment_config(p: Protocol, save_folder: str | Path) -> Any:
    """BenchMARL's :class:`~benchmarl.experiment.ExperimentConfig` for the protocol (module docstring)."""
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    settings = {
        "max_n_frames": p.frames,
        "gamma": p.gamma,
        "lr": p.learning_rate,
        "on_policy_collected_frames_per_batch": p.ppo_frames_per_batch,
        "on_policy_n_envs_per_worker": p.n_envs,
        "on_policy_n_minibatch_iters": p.ppo_epochs,
        "on_policy_minibatch_size": p.ppo_minibatch,
        "off_policy_collected_frames_per_batch": p.replay_frames_per_batch,
        "off_policy_n_envs_per_worker": p.n_envs,
        "off_policy_n_optimizer_steps": p.replay_frames_per_batch // p.train_every,
        "off_policy_train_batch_size": p.train_batch,
        "off_policy_memory_size": p.memory,
        "off_policy_init_random_frames": p.random_frames,
        "exploration_eps_init": p.initial_eps,
        "exploration_eps_end": p.final_eps,
        "exploration_anneal_frames": p.anneal_frames,
        "soft_target_update": False,
        "hard_target_update_frequency": max(1, p.target_every // p.train_every),  # in updates
        # our own evaluations (the held-out seeds, float64) replace BenchMARL's
        "evaluation": False,
        "loggers": [],
        "create_json": False,
        "render": False,
        "checkpoint_interval": 0,
        "checkpoint_at_end": False,
        "save_folder": str(save_folder),
    }
    for key, value in settings.items():
        setattr(cfg, key, value)
    return cfg


def make_experiment(
    algorithm: str, seed: int, p: Protocol, save_folder: str | Path, callbacks: list[Any] | None = None
) -> Any:
    """BenchMARL's :class:`~benchmarl.experiment.Experiment` of one run (not started)."""
    import benchmarl.algorithms as algorithms
    from benchmarl.experiment import Experiment
    from benchmarl.models import MlpConfig

    from experiments.benchmarl_tasks import get_task

    name, scheme = ALGORITHMS[check_algorithm(algorithm)]
    centralized = algorithm in CENTRALIZED
    task = get_task(p.task, n_drones=p.n_drones, reward_scheme=scheme, global_state=centralized, **p.env_params)
    return Experiment(
        task=task,
        algorithm_config=getattr(algorithms, name).get_from_yaml(),
        model_config=_cnn(),
        # MAPPO's critic reads the global state; IPPO's each drone's own image and features
        critic_model_config=MlpConfig.get_from_yaml() if centralized else _cnn(),
        seed=int(seed),
        config=experiment_config(p, save_folder),
        callbacks=callbacks,
    )


def run_folder(algorithm: str, preset: str, seed: int, results: str | Path = paths.RESULTS) -> Path:
    return BenchmarlRun(algorithm, preset, seed, "last").training_dir(results)


# -- training ---------------------------------------------------------------------------------------
class Recorder(Callback):
    """``training_log.csv`` from the collected batches; the greedy evaluations, the best snapshot kept."""

    def __init__(self, folder: Path, p: Protocol, progress: bool) -> None:
        super().__init__()
        self.folder, self.p, self.progress = Path(folder), p, progress
        self.returns = np.zeros(p.n_envs)
        self.episodes = 0
        self.next_eval = p.eval_every
        self.best = -np.inf
        self.t0 = time.perf_counter()
        self.evaluations: list[list[Any]] = []
        self._log: Any = None

    def __getstate__(self) -> dict[str, Any]:  # BenchMARL pickles its callbacks with the experiment's name
        return {k: v for k, v in self.__dict__.items() if k not in ("_log", "experiment")}

    def _writer(self) -> Any:
        if self._log is None:
            self._log = (self.folder / paths.TRAINING_LOG).open("w", newline="")
            self._log.write(",".join(LOG_COLUMNS) + "\n")
        return csv.writer(self._log)

    def on_batch_collected(self, batch: Any) -> None:
        from surveillance_env.torchrl_env import GROUP

        writer = self._writer()
        rewards = batch.get(("next", GROUP, "reward"))[..., 0].mean(-1).numpy()  # (E, T): mean over drones
        done = batch.get(("next", "done"))[..., 0].numpy()
        start = self.experiment.total_frames - batch.numel()
        for t in range(rewards.shape[1]):
            self.returns += rewards[:, t]
            for e in np.flatnonzero(done[:, t]):
                self.episodes += 1
                steps = start + (t + 1) * rewards.shape[0]
                wall = round(time.perf_counter() - self.t0, 2)
                writer.writerow([self.episodes, steps, repr(float(self.returns[e])), int(e), wall])
                self.returns[e] = 0.0
        self._log.flush()

    def on_train_end(self, training_td: Any, group: str) -> None:
        if self.next_eval is not None and self.experiment.total_frames >= self.next_eval:
            self.evaluate()
            while self.next_eval <= self.experiment.total_frames:
                self.next_eval += self.p.eval_every

    def evaluate(self) -> None:
        """The deterministic policy on the held-out evaluation seeds (float64, as the DQN's evaluations)."""
        from experiments.benchmarl_tasks import BenchmarlPolicy
        from experiments.validate import validate_policy

        policy = BenchmarlPolicy(self.experiment.policy, self.p.n_drones)
        seeds = EVALUATION_SEEDS[: self.p.eval_episodes]
        df = validate_policy(policy, self.p.task, seeds, self.p.n_drones, self.p.env_params, progress=False)
        mean = float(df["metric"].mean())
        frames = int(self.experiment.total_frames)
        wall = round(time.perf_counter() - self.t0, 2)
        self.evaluations.append([frames, mean, float(df["metric"].std(ddof=0)), len(df), wall])
        rows = "".join(",".join(map(repr, r)) + "\n" for r in self.evaluations)
        storage.write_text(self.folder / paths.EVALUATIONS_CSV, ",".join(EVALUATION_COLUMNS) + "\n" + rows)
        if mean > self.best:
            self.best = mean
            save_policy(self.experiment.policy, self.folder / "best.pt")
        if self.progress:
            print(f"  {frames} swarm steps: evaluation {mean:.1f} (best {self.best:.1f})", flush=True)

    def close(self) -> None:
        if self._log is not None:
            self._log.close()


@contextlib.contextmanager
def _benchmarl_progress_bar(progress: bool) -> Iterator[None]:
    """BenchMARL's own iteration bar, shown only with ``progress`` (its Experiment has no switch for it)."""
    if progress:
        yield
        return
    import benchmarl.experiment.experiment as module
    from tqdm import tqdm

    with mock.patch.object(module, "tqdm", functools.partial(tqdm, disable=True)):
        yield


def save_policy(policy: torch.nn.Module, path: Path) -> Path:
    return storage.save_with(lambda tmp: torch.save(policy.state_dict(), tmp), path)


def train_benchmarl(
    algorithm: str,
    seed: int,
    preset: str = "cpu",
    results: str | Path = paths.RESULTS,
    p: Protocol | None = None,
    progress: bool = True,
    out: str | Path | None = None,
) -> Path:
    """Train one BenchMARL run (module docstring); returns its finished folder.

    Writes into ``FOLDER.partial/`` and renames it into place when it
    finishes (an interrupted run starts again: BenchMARL's runs here take
    15-25 min of one core). A finished folder is an error: the caller skips it.
    """
    import shutil

    check_algorithm(algorithm)
    p = p or protocol(preset)
    folder = Path(out) if out is not None else run_folder(algorithm, preset, seed, results)
    if (folder / storage.CONFIG_NAME).is_file():
        raise storage.ResultError(f"{storage.shown(folder)} is a finished run: remove it to train it again")
    work = paths.partial_dir(folder)
    torch.set_num_threads(1)
    with storage.RunLock(folder, "BenchMARL run"):
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        record = run_record(
            "benchmarl-train",
            algorithm=algorithm,
            preset=preset,
            seed=int(seed),
            protocol=p.to_dict(),
            reward_scheme=ALGORITHMS[algorithm][1],
            status="running",
        )
        write_config(work, record)
        recorder = Recorder(work, p, progress)
        t0, c0 = time.perf_counter(), time.process_time()
        with tempfile.TemporaryDirectory() as scratch:
            experiment = make_experiment(algorithm, seed, p, scratch, callbacks=[recorder])
            record["benchmarl"] = {
                "algorithm": repr(experiment.algorithm_config),
                "model": repr(experiment.model_config),
                "critic_model": repr(experiment.critic_model_config),
                "experiment": {k: _plain(v) for k, v in sorted(vars(experiment.config).items()) if k != "save_folder"},
            }
            try:
                with _benchmarl_progress_bar(progress):
                    experiment.run()
            finally:
                recorder.close()
            save_policy(experiment.policy, work / "last.pt")
            if not (work / "best.pt").is_file():  # no evaluation: the last network is the selected one
                shutil.copyfile(work / "last.pt", work / "best.pt")
        record.update(
            status="finished",
            total_frames=int(experiment.total_frames),
            best_evaluation=None if not recorder.evaluations else recorder.best,
            wall_time_s=round(time.perf_counter() - t0, 1),
            cpu_time_s=round(time.process_time() - c0, 1),
        )
        files = [n for n in ("best.pt", "last.pt", paths.TRAINING_LOG, paths.EVALUATIONS_CSV) if (work / n).is_file()]
        write_config(work, storage.stamp(record, work, files))
        os.replace(work, folder)
        storage.fsync_folder(folder.parent)
    return folder


def _plain(value: Any) -> Any:
    return value if isinstance(value, (int, float, str, bool, type(None), list, dict)) else repr(value)


# -- the trained policy, again ------------------------------------------------------------------------
def load_policy(folder: str | Path, snapshot: str = "best") -> tuple[Any, dict[str, Any]]:
    """The trained policy of a run folder (BenchMARL's module, float32 as trained) and the run's record.

    The file must match the digest its record holds.
    """
    folder = Path(folder)
    record = storage.read_record(folder, required=True)
    if record.get("command") != "benchmarl-train" or record.get("status") != "finished":
        raise storage.UnreadableResultError(f"{storage.shown(folder)} holds no finished BenchMARL run")
    path = storage.verify_file(folder / f"{snapshot}.pt")
    fields = {f.name for f in dataclasses.fields(Protocol)}
    p = Protocol(**{k: v for k, v in record["protocol"].items() if k in fields})
    with tempfile.TemporaryDirectory() as scratch, warnings.catch_warnings():
        # the experiment is built only for its policy: its collector, never run, need not warn about itself
        warnings.filterwarnings("ignore", "SyncDataCollector has been deprecated", DeprecationWarning)
        warnings.filterwarnings("ignore", "init_random_frames", UserWarning)
        experiment = make_experiment(record["algorithm"], record["seed"], dataclasses.replace(p, n_envs=1), scratch)
        policy = experiment.policy
        policy.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        experiment.close()
    return policy, record


def benchmarl_policy(run: BenchmarlRun, results: str | Path = paths.RESULTS, folder: str | Path | None = None) -> Any:
    """The lockstep policy (:class:`~experiments.benchmarl_tasks.BenchmarlPolicy`) of one snapshot of a run."""
    from experiments.benchmarl_tasks import BenchmarlPolicy

    folder = Path(folder) if folder is not None else run.training_dir(results)
    policy, record = load_policy(folder, run.snapshot)
    return BenchmarlPolicy(
        policy,
        int(record["protocol"]["n_drones"]),
        name=run.name,
        source=paths.for_record(folder / f"{run.snapshot}.pt"),
    )


def validate_benchmarl(
    run: BenchmarlRun,
    results: str | Path = paths.RESULTS,
    seeds: Any = VALIDATION_SEEDS,
    progress: bool = True,
    episode_steps: int | None = None,
) -> Path:
    """Fly one snapshot on the validation seeds into its validation folder; returns the folder."""
    from experiments.validate import run_validation

    policy = benchmarl_policy(run, results)
    record = storage.read_record(run.training_dir(results), required=True)
    env_params = dict(record["protocol"].get("env_params") or {})
    if episode_steps is not None:
        env_params["episode_steps"] = int(episode_steps)
    folder = run.validation_dir(results)
    run_validation(
        policy,
        run.task,
        folder,
        seeds,
        int(record["protocol"]["n_drones"]),
        env_params,
        progress=progress,
        extra={"training_seed": run.seed, "snapshot": run.snapshot, "algorithm": run.algorithm},
    )
    return folder


def sweep_benchmarl(
    algorithms: list[str],
    seeds: list[int],
    preset: str = "cpu",
    results: str | Path = paths.RESULTS,
    snapshots: tuple[str, ...] = ("best", "last"),
    progress: bool = True,
    p: Protocol | None = None,
    validation_seeds: Any = VALIDATION_SEEDS,
    episode_steps: int | None = None,
) -> list[Path]:
    """Train every (algorithm, seed) run that is not finished, then validate its snapshots; returns the
    validation folders. Run it again after an interruption: what is done is skipped. Several sweeps can
    share a grid (one per core): a run that another one is training or validating is skipped."""
    done = []
    for seed in seeds:
        for algorithm in algorithms:
            run = BenchmarlRun(algorithm, preset, int(seed), "best")
            folder = run.training_dir(results)
            try:
                if not (folder / storage.CONFIG_NAME).is_file():
                    print(f"benchmarl {algorithm} seed {seed}: training -> {storage.shown(folder)}", flush=True)
                    train_benchmarl(algorithm, seed, preset, results, p=p, progress=progress)
                for snapshot in snapshots:
                    target = run.with_snapshot(snapshot)
                    if not target.episodes_csv(results).is_file():
                        print(f"benchmarl {algorithm} seed {seed}: validating {snapshot}", flush=True)
                        validate_benchmarl(target, results, validation_seeds, progress, episode_steps)
                    done.append(target.validation_dir(results))
            except storage.RunLockedError as err:  # another sweep has it: this one goes on with the rest
                print(f"benchmarl {algorithm} seed {seed}: skipped, {err}", flush=True)
    return done


__all__ = [
    "ALGORITHMS",
    "Protocol",
    "benchmarl_policy",
    "load_policy",
    "make_experiment",
    "protocol",
    "sweep_benchmarl",
    "train_benchmarl",
    "validate_benchmarl",
]
