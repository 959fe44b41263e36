"""Training: one experiment config, one seed, one run folder.

:func:`train` builds the swarm's ``VecEnv`` (:class:`surveillance_env.SwarmVecEnv`,
E swarms x N drones) and the model (:class:`algorithms.MultiAgentDQN` or
:class:`algorithms.DRQN`) from an :class:`~experiments.config.ExperimentConfig`,
learns, and writes into its folder (:func:`experiments.paths.run_dir`):

``model.zip``
    The network at the end of training (loads without unpickling code). Its
    ``metadata`` records the task, N, experiment, preset, reward scheme,
    training seed, environment parameters and which snapshot it is;
    validation checks them.
``best.zip``
    With ``eval_every``: the snapshot whose greedy policy scored best on the
    held-out :data:`~experiments.config.EVALUATION_SEEDS`.
``evaluations.csv``
    One row per evaluation: ``swarm_steps``, ``mean_metric``, ``std_metric``,
    ``episodes``, ``wall_time_s`` (also in TensorBoard as ``eval/mean_metric``).
``training_log.csv``
    One row per finished swarm episode: ``episode``, ``swarm_steps`` (when it
    ended), ``mean_drone_return`` (under the training reward scheme),
    ``episode_metric`` (sum over steps and drones of the individual rewards,
    comparable across schemes), ``env`` and ``wall_time_s``.
``tensorboard/``
    SB3's scalars (loss, Q, exploration rate, by transitions) and, under
    ``episodes/``, the two per-episode numbers by swarm steps.
``config.json``
    The config, seed, package version, git commit, ``status`` (running,
    interrupted, failed, finished); at the end also the measured speed
    (swarm steps per second, seconds per update).

Safety. Every setting is checked before anything is written. The run writes
into ``<run>.partial/`` (:func:`experiments.paths.partial_dir`) and renames
it into place only when it has finished, so the run folder only ever holds
a finished run, and a finished run is never overwritten unless asked
(``overwrite=True``; the old run stays until the new one has finished).
Settings that differ from the preset's send the run under ``scratch/``.

Checkpoints. With ``checkpoint_every`` the run saves a checkpoint
(:mod:`algorithms.checkpoint`) into its partial folder every that many swarm
steps; SIGINT (Ctrl-C) and SIGTERM save one at the next rollout boundary and
end the run as ``interrupted`` (:class:`TrainingInterrupted`), without a
traceback. ``resume=True`` continues from the checkpoint, and the finished
run equals the uninterrupted one bit for bit (weights, training log,
evaluations; only wall times differ).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from algorithms.callbacks import BestSnapshotCallback
from experiments import paths
from experiments.config import EVALUATION_SEEDS, ExperimentConfig, check_training_seed
from experiments.provenance import run_record, write_config

LOG_COLUMNS = ["episode", "swarm_steps", "mean_drone_return", "episode_metric", "env", "wall_time_s"]


class EpisodeLogCallback(BaseCallback):
    """Writes one CSV row (and TensorBoard points) per finished swarm episode."""

    def __init__(self, csv_path: Path, n_drones: int, tensorboard_dir: Path | None = None) -> None:
        super().__init__()
        self.csv_path = Path(csv_path)
        self.n_drones = int(n_drones)
        self.tensorboard_dir = tensorboard_dir
        self.episodes = 0
        self.last_metric: float | None = None
        self._file: Any = None
        self._writer: Any = None
        self._csv: Any = None
        self._t0 = time.perf_counter()
        self._resumed: dict[str, Any] | None = None

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps: the counts and how much of the CSV was written."""
        if self._file is not None:
            self._file.flush()
        return {
            "episodes": self.episodes,
            "last_metric": self.last_metric,
            "csv_bytes": self.csv_path.stat().st_size if self.csv_path.exists() else 0,
            "elapsed_s": time.perf_counter() - self._t0,
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state`: the CSV is cut back to what it held then (later rows come again)."""
        self._resumed = dict(state)
        self.episodes, self.last_metric = int(state["episodes"]), state["last_metric"]

    def _on_training_start(self) -> None:
        if self._resumed is None:
            self._file = self.csv_path.open("w", newline="")
            self._csv = csv.writer(self._file)
            self._csv.writerow(LOG_COLUMNS)
            self._t0 = time.perf_counter()
        else:
            with self.csv_path.open("r+b") as f:
                f.truncate(int(self._resumed["csv_bytes"]))
            self._file = self.csv_path.open("a", newline="")
            self._csv = csv.writer(self._file)
            self._t0 = time.perf_counter() - float(self._resumed["elapsed_s"])
        if self.tensorboard_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.tensorboard_dir))

    def _on_step(self) -> bool:
        dones = self.locals["dones"]
        infos = self.locals["infos"]
        n = self.n_drones
        swarm_steps = self.num_timesteps // n
        for e in range(len(dones) // n):
            k = e * n
            if not dones[k] or "episode" not in infos[k]:
                continue
            self.episodes += 1
            mean_return = float(np.mean([infos[k + i]["episode"]["r"] for i in range(n)]))
            metric = float(infos[k]["episode"]["metric"])
            self.last_metric = metric
            self._csv.writerow(
                [
                    self.episodes,
                    swarm_steps,
                    repr(mean_return),
                    repr(metric),
                    e,
                    round(time.perf_counter() - self._t0, 2),
                ]
            )
            if self._writer is not None:
                self._writer.add_scalar("episode/mean_drone_return", mean_return, swarm_steps)
                self._writer.add_scalar("episode/metric", metric, swarm_steps)
        if self.episodes and self._file is not None:
            self._file.flush()
        return True

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class ProgressBarCallback(BaseCallback):
    """Progress over swarm steps: a tqdm bar (last episode metric, epsilon) and/or a ``progress.json``.

    The file (rewritten at most every ``every_s`` seconds, and at the end)
    holds ``swarm_steps``, ``total_swarm_steps``, ``updates``, ``episodes``,
    ``last_metric``, ``best_eval``, ``elapsed_s`` and ``eta_s``: what a sweep
    shows for each of its runs.
    """

    def __init__(
        self,
        total_swarm_steps: int,
        n_drones: int,
        episodes: EpisodeLogCallback,
        desc: str,
        bar: bool = True,
        file: Path | None = None,
        evaluation: BestSnapshotCallback | None = None,
        every_s: float = 5.0,
    ) -> None:
        super().__init__()
        self.total = int(total_swarm_steps)
        self.n_drones = int(n_drones)
        self.episodes = episodes
        self.desc = desc
        self.show_bar, self.file, self.evaluation, self.every_s = bar, file, evaluation, float(every_s)
        self._bar: Any = None
        self._done = 0
        self._t0 = time.perf_counter()
        self._start_steps = 0
        self._last_write = float("-inf")

    def _on_training_start(self) -> None:
        self._done = self._start_steps = self.num_timesteps // self.n_drones
        self._t0 = time.perf_counter()
        if self.show_bar:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self._done,
                desc=self.desc,
                unit="swarm step",
                unit_scale=True,
                smoothing=0.05,
            )

    def _write(self, now: int) -> None:
        elapsed = time.perf_counter() - self._t0
        rate = (now - self._start_steps) / elapsed if elapsed > 0 else 0.0
        best = self.evaluation.best_score if self.evaluation is not None and self.evaluation.history else None
        record = {
            "swarm_steps": now,
            "total_swarm_steps": self.total,
            "updates": int(self.model._n_updates),
            "episodes": self.episodes.episodes,
            "last_metric": self.episodes.last_metric,
            "best_eval": best,
            "elapsed_s": round(elapsed, 1),
            "eta_s": round((self.total - now) / rate, 1) if rate > 0 else None,
        }
        assert self.file is not None
        partial = self.file.with_name(self.file.name + ".writing")
        partial.write_text(json.dumps(record))
        os.replace(partial, self.file)
        self._last_write = time.perf_counter()

    def _on_step(self) -> bool:
        now = self.num_timesteps // self.n_drones
        if self._bar is not None:
            self._bar.update(now - self._done)
            if self.episodes.last_metric is not None and self.n_calls % 50 == 0:
                self._bar.set_postfix(
                    episodes=self.episodes.episodes,
                    metric=f"{self.episodes.last_metric:.0f}",
                    eps=f"{self.model.exploration_rate:.2f}",
                    refresh=False,
                )
        self._done = now
        if self.file is not None and time.perf_counter() - self._last_write >= self.every_s:
            self._write(now)
        return True

    def _on_training_end(self) -> None:
        if self.file is not None:
            self._write(self.num_timesteps // self.n_drones)
        if self._bar is not None:
            self._bar.close()


EVAL_COLUMNS = ["swarm_steps", "mean_metric", "std_metric", "episodes", "wall_time_s"]
#: Every evaluation episode: the score options of the selection study are computed from these.
EVAL_EPISODE_COLUMNS = ["swarm_steps", "seed", "metric"]
EVAL_EPISODES_CSV = "evaluation_episodes.csv"
SNAPSHOTS_DIR = "snapshots"


def snapshot_name(swarm_steps: int) -> str:
    """File name of the network evaluated at ``swarm_steps`` (``keep_snapshots``).

    >>> snapshot_name(75_000)
    'swarm_steps_0075000.zip'
    """
    return f"swarm_steps_{swarm_steps:07d}.zip"


def _append_rows(path: Path, columns: list[str], rows: list[list[Any]]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(columns)
        writer.writerows(rows)


class EvaluationCallback(BestSnapshotCallback):
    """Checkpoint selection: the greedy policy on held-out seeds every ``every`` swarm steps; keeps the best.

    Each evaluation flies ``seeds`` with :func:`experiments.validate.validate_policy`
    (float64 Q-values, as validation), writes a row of :data:`EVAL_COLUMNS`
    to ``csv_path`` and ``eval/mean_metric`` to TensorBoard.
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        csv_path: Path,
        seeds: tuple[int, ...],
        tensorboard_dir: Path | None = None,
    ) -> None:
        assert cfg.eval_every is not None
        super().__init__(self._evaluate, cfg.eval_every)
        self.cfg, self.csv_path, self.seeds, self.tensorboard_dir = cfg, Path(csv_path), tuple(seeds), tensorboard_dir
        self.episodes_path = self.csv_path.parent / EVAL_EPISODES_CSV
        self._t0 = time.perf_counter()
        self._resumed: dict[str, Any] | None = None
        self._writer: Any = None

    def _evaluate(self, model: Any) -> float:
        from experiments.lockstep import ModelPolicy
        from experiments.validate import validate_policy

        policy = ModelPolicy(model, f"{self.cfg.name} snapshot", chunk_rows=len(self.seeds) * self.cfg.n_drones)
        df = validate_policy(
            policy, self.cfg.task, self.seeds, self.cfg.n_drones, self.cfg.env_params(), progress=False
        )
        mean, std = float(df.metric.mean()), float(df.metric.std(ddof=1)) if len(df) > 1 else 0.0
        steps = int(model.num_timesteps) // self.cfg.n_drones
        _append_rows(
            self.episodes_path,
            EVAL_EPISODE_COLUMNS,
            [[steps, int(s), repr(float(m))] for s, m in zip(df.seed, df.metric)],
        )
        _append_rows(
            self.csv_path,
            EVAL_COLUMNS,
            [[steps, repr(mean), repr(std), len(df), round(time.perf_counter() - self._t0, 2)]],
        )
        if self.cfg.keep_snapshots:
            folder = self.csv_path.parent / SNAPSHOTS_DIR
            folder.mkdir(exist_ok=True)
            written = model.save(folder / (snapshot_name(steps) + ".tmp"))
            Path(written).replace(folder / snapshot_name(steps))
        if self.tensorboard_dir is not None:
            if self._writer is None:  # one events file for all the evaluations of this process
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(str(self.tensorboard_dir))
            self._writer.add_scalar("eval/mean_metric", mean, steps)
            self._writer.flush()
        return mean

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _on_training_end(self) -> None:
        super()._on_training_end()  # the final evaluation
        self.close()

    def state(self) -> dict[str, Any]:
        return {
            "history": list(self.history),
            "best_score": self.best_score,
            "best_swarm_steps": self.best_swarm_steps,
            "best_state": self.best_state,
            "next": self._next,
            "csv_bytes": self.csv_path.stat().st_size if self.csv_path.exists() else 0,
            "episodes_csv_bytes": self.episodes_path.stat().st_size if self.episodes_path.exists() else 0,
            "elapsed_s": time.perf_counter() - self._t0,
        }

    def restore(self, state: dict[str, Any]) -> None:
        self.history = [tuple(h) for h in state["history"]]
        self.best_score, self.best_swarm_steps = state["best_score"], state["best_swarm_steps"]
        self.best_state, self._next = state["best_state"], state["next"]
        for path, key in ((self.csv_path, "csv_bytes"), (self.episodes_path, "episodes_csv_bytes")):
            if path.exists():
                with path.open("r+b") as f:
                    f.truncate(int(state.get(key, 0)))
        self._t0 = time.perf_counter() - float(state["elapsed_s"])


class _UpdateTimer:
    """Wraps a model's ``train`` to measure the seconds spent in gradient updates."""

    def __init__(self, train_fn: Any) -> None:
        self.train_fn = train_fn
        self.seconds = 0.0
        self.gradient_steps = 0

    def __call__(self, gradient_steps: int, batch_size: int = 100) -> None:
        t0 = time.perf_counter()
        self.train_fn(gradient_steps, batch_size)
        self.seconds += time.perf_counter() - t0
        self.gradient_steps += gradient_steps


class TrainingInterrupted(Exception):
    """A run ended by SIGINT or SIGTERM; its checkpoint is in :attr:`folder` (resume with ``resume=True``)."""

    def __init__(self, folder: Path, swarm_steps: int, signal_name: str) -> None:
        self.folder, self.swarm_steps, self.signal_name = folder, swarm_steps, signal_name
        super().__init__(
            f"{signal_name}: run interrupted at {swarm_steps} swarm steps; its checkpoint is in "
            f"{folder.as_posix()}/ (continue with --resume)"
        )


class RunFolderError(RuntimeError):
    """A run that would damage or be confused with another: a finished run, an interrupted one, another config."""


class _StopRequest:
    """SIGINT / SIGTERM handlers that ask the run to stop at its next rollout boundary (a second signal stops now)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal_name is not None:
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def make_env(cfg: ExperimentConfig, seed: int) -> Any:
    """The training ``VecEnv`` of ``cfg`` (E swarms x N drones), seeded with ``seed``."""
    from surveillance_env import SwarmVecEnv

    return SwarmVecEnv(
        cfg.task,
        n_envs=cfg.n_envs,
        n_drones=cfg.n_drones,
        reward_scheme=cfg.reward_scheme,
        seed=seed,
        global_state=cfg.algorithm == "qmix",  # QMIX's mixer trains on the swarm's global state
        **cfg.env_params(),
    )


def make_model(cfg: ExperimentConfig, env: Any, seed: int, tensorboard_log: str | None = None) -> Any:
    """A fresh model of ``cfg`` on ``env``."""
    if cfg.algorithm == "drqn":
        from algorithms.drqn import DRQN as model_class
    elif cfg.algorithm == "qmix":
        from algorithms.qmix import QMIX as model_class
    else:
        from algorithms.madqn import MultiAgentDQN as model_class
    return model_class(
        env,
        cfg.algo,
        net=cfg.net,
        precision=cfg.precision,
        device=cfg.device,
        seed=seed,
        tensorboard_log=tensorboard_log,
        verbose=0,
    )


def run_metadata(cfg: ExperimentConfig, seed: int, snapshot: str, swarm_steps: int) -> dict[str, Any]:
    """What a model file says about itself (``model.metadata``): validation and compare check it."""
    return {
        "task": cfg.task,
        "n_drones": cfg.n_drones,
        "experiment": cfg.name,
        "preset": cfg.preset,
        "changed_from_preset": cfg.changes_from_preset(),
        "reward_scheme": cfg.reward_scheme,
        "algorithm": cfg.algorithm,
        "training_seed": seed,
        "env_params": cfg.env_params(),
        "snapshot": snapshot,
        "swarm_steps": int(swarm_steps),
    }


def run_status(run: str | Path) -> str | None:
    """``"finished"`` if the run folder holds a finished run, else the status of its partial folder, or None."""
    run = Path(run)
    for folder in (run, paths.partial_dir(run)):
        config = folder / "config.json"
        if config.is_file():
            try:
                status = json.loads(config.read_text()).get("status")
            except (OSError, ValueError):
                status = "unreadable"
            if folder == run and status == "finished":
                return "finished"
            if folder != run:
                return str(status)
    return None


def _prepare_folder(cfg: ExperimentConfig, seed: int, final: Path, resume: bool, overwrite: bool) -> bool:
    """Check what is there before anything is written; returns whether to resume from a checkpoint."""
    work = paths.partial_dir(final)
    if run_status(final) == "finished" and not overwrite:
        raise RunFolderError(
            f"{final.as_posix()}/ holds a finished run; pass --overwrite to train it again "
            "(the finished run stays until the new one has finished)"
        )
    checkpoint = work / paths.CHECKPOINT_NAME
    if not work.exists():
        return False
    if resume and checkpoint.is_file():
        stored = json.loads((work / "config.json").read_text())
        try:  # read back as a config: settings added since the run started take their defaults
            same = ExperimentConfig.from_dict(stored.get("config") or {}) == cfg
        except (TypeError, ValueError):
            same = False
        if not same or stored.get("seed") != seed:
            raise RunFolderError(
                f"the interrupted run in {work.as_posix()}/ has other settings than this one "
                "(compare its config.json); resume it with its own settings, or pass --overwrite"
            )
        return True
    if checkpoint.is_file() and not overwrite:
        raise RunFolderError(
            f"{work.as_posix()}/ holds an interrupted run with a checkpoint; pass --resume to continue it "
            "or --overwrite to start again"
        )
    shutil.rmtree(work)  # a run that died before its first checkpoint, or one to start again
    return False


def train(
    cfg: ExperimentConfig,
    seed: int = 0,
    out: str | Path | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    *,
    results: str | Path = paths.RESULTS,
    checkpoint_every: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress_file: bool = True,
    stop_at_swarm_steps: int | None = None,
) -> Path:
    """Train ``cfg`` with ``seed``; returns the finished run's folder (module docstring).

    Parameters
    ----------
    cfg : ExperimentConfig
    seed : int
        Seeds the model (initial weights, exploration) and the environment streams.
    out : path, optional
        Run folder; default :func:`experiments.paths.run_dir` (under
        ``scratch/`` when ``cfg`` differs from its preset).
    progress : bool
        Show a tqdm bar.
    tensorboard : bool
        Write TensorBoard logs into ``tensorboard/``.
    results : path
        Results folder for the default ``out``.
    checkpoint_every : int, optional
        Save a checkpoint every this many swarm steps (a signal always saves one).
    resume : bool
        Continue the interrupted run from its checkpoint (start afresh if there is none).
    overwrite : bool
        Replace a finished run (once the new one has finished) or discard an interrupted one.
    progress_file : bool
        Keep ``progress.json`` up to date in the partial folder.
    stop_at_swarm_steps : int, optional
        Behave as if SIGINT arrived at this many swarm steps (tests).

    Raises
    ------
    RunFolderError
        Before anything is written, when the folder holds a finished run
        (without ``overwrite``), an interrupted one (without ``resume`` or
        ``overwrite``), or an interrupted run of other settings.
    TrainingInterrupted
        After SIGINT / SIGTERM, once the checkpoint is written.
    """
    import torch as th

    from algorithms.checkpoint import StopTraining, load_checkpoint, remaining_timesteps, save_checkpoint
    from algorithms.memory import keep_freed_memory

    check_training_seed(cfg, seed)
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be a positive number of swarm steps, got {checkpoint_every!r}")
    changes = cfg.changes_from_preset()
    final = Path(out) if out is not None else paths.run_dir(cfg.name, cfg.preset, seed, results, changes)
    resuming = _prepare_folder(cfg, seed, final, resume, overwrite)
    work = paths.partial_dir(final)
    work.mkdir(parents=True, exist_ok=True)
    checkpoint = work / paths.CHECKPOINT_NAME
    th.set_num_threads(cfg.torch_threads)
    keep_freed_memory()  # no page faults for the updates' temporaries (algorithms.memory)
    tb_dir = work / "tensorboard" if tensorboard else None
    record = run_record(
        "train",
        experiment=cfg.name,
        preset=cfg.preset,
        changed_from_preset=changes,
        seed=seed,
        config=cfg.to_dict(),
        status="running",
    )
    previous = json.loads((work / "config.json").read_text()) if resuming else {}
    write_config(work, record)

    env = make_env(cfg, seed)
    model = make_model(cfg, env, seed, tensorboard_log=str(tb_dir) if tb_dir else None)
    timer = _UpdateTimer(model.train)
    model.train = timer  # instance attribute: SB3's learn() calls self.train(...)
    episodes = EpisodeLogCallback(work / paths.TRAINING_LOG, cfg.n_drones, tb_dir / "episodes" if tb_dir else None)
    callbacks: list[BaseCallback] = [episodes]
    evaluation = None
    if cfg.eval_every is not None:
        seeds = EVALUATION_SEEDS[: cfg.eval_episodes]
        evaluation = EvaluationCallback(
            cfg, work / paths.EVALUATIONS_CSV, seeds, tb_dir / "episodes" if tb_dir else None
        )
        callbacks.append(evaluation)
    if progress or progress_file:
        callbacks.append(
            ProgressBarCallback(
                cfg.algo.total_swarm_steps,
                cfg.n_drones,
                episodes,
                f"training {cfg.name} ({cfg.label}, seed {seed})",
                bar=progress,
                file=work / paths.PROGRESS_NAME if progress_file else None,
                evaluation=evaluation,
            )
        )
    spent = {"wall_s": 0.0, "cpu_s": 0.0, "update_s": 0.0, "gradient_steps": 0}
    if resuming:
        extra = load_checkpoint(model, checkpoint)
        episodes.restore(extra["episodes"])
        if evaluation is not None:
            evaluation.restore(extra["evaluation"])
        spent = extra["spent"]
        timer.seconds, timer.gradient_steps = spent["update_s"], spent["gradient_steps"]
        # where the run goes on from: the checkpoint's step (a run killed without a signal, e.g. with
        # its machine, goes on from its last periodic checkpoint, before the step it had reached)
        record["resumed"] = [*previous.get("resumed", []), model.swarm_steps]
        write_config(work, record)
    t0, c0 = time.perf_counter(), time.process_time()

    def state() -> dict[str, Any]:
        return {
            "episodes": episodes.state(),
            "evaluation": evaluation.state() if evaluation is not None else None,
            "spent": {
                "wall_s": spent["wall_s"] + time.perf_counter() - t0,
                "cpu_s": spent["cpu_s"] + time.process_time() - c0,
                "update_s": timer.seconds,
                "gradient_steps": timer.gradient_steps,
            },
        }

    next_checkpoint = [model.swarm_steps + checkpoint_every if checkpoint_every else None]

    with _StopRequest() as stop:

        def at_boundary(m: Any) -> None:
            if stop_at_swarm_steps is not None and m.swarm_steps >= stop_at_swarm_steps and stop.signal_name is None:
                stop.signal_name = "SIGINT"
            due = next_checkpoint[0] is not None and m.swarm_steps >= next_checkpoint[0]
            if stop.signal_name is None and not due:
                return
            save_checkpoint(m, checkpoint, extra=state())
            if due:
                next_checkpoint[0] = m.swarm_steps + checkpoint_every
            if stop.signal_name is not None:
                raise StopTraining

        model.boundary_hooks.append(at_boundary)
        try:
            kwargs = dict(
                callback=CallbackList(callbacks), tb_log_name=cfg.name, log_interval=cfg.n_envs * cfg.n_drones
            )
            if resuming:
                model.learn(remaining_timesteps(model), reset_num_timesteps=False, **kwargs)
            else:
                model.learn(**kwargs)
        except StopTraining:
            for callback in callbacks:  # close files; nothing is scored or moved
                if isinstance(callback, (EpisodeLogCallback, ProgressBarCallback)):
                    callback._on_training_end()
                elif isinstance(callback, EvaluationCallback):
                    callback.close()
            env.close()
            record.update(status="interrupted", interrupted_at_swarm_steps=model.swarm_steps, signal=stop.signal_name)
            write_config(work, record)
            raise TrainingInterrupted(work, model.swarm_steps, stop.signal_name or "signal") from None
        except BaseException as err:
            record.update(
                status="failed", error=f"{type(err).__name__}: {err}", failed_at_swarm_steps=model.swarm_steps
            )
            write_config(work, record)
            raise
    spent = state()["spent"]
    del model.train  # back to the class's method before saving
    model.metadata = run_metadata(cfg, seed, "last", model.swarm_steps)
    model.save(work / paths.MODEL_NAME)
    if evaluation is not None:
        model.policy.load_state_dict(evaluation.best_state)
        model.metadata = run_metadata(cfg, seed, "best", evaluation.best_swarm_steps)
        model.save(work / paths.BEST_MODEL_NAME)
    env.close()
    for leftover in (checkpoint, work / paths.PROGRESS_NAME):
        leftover.unlink(missing_ok=True)

    wall, cpu = spent["wall_s"], spent["cpu_s"]
    record.update(
        status="finished",
        device=str(model.device),
        swarm_steps=int(model.swarm_steps),
        episodes=episodes.episodes,
        gradient_steps=int(timer.gradient_steps),
        wall_time_s=round(wall, 1),
        cpu_time_s=round(cpu, 1),  # below wall time when other processes share the cores
        swarm_steps_per_s=round(model.swarm_steps / wall, 1) if wall > 0 else None,
        seconds_per_update=round(timer.seconds / timer.gradient_steps, 5) if timer.gradient_steps else None,
        seconds_in_updates=round(timer.seconds, 1),
    )
    if evaluation is not None:
        record.update(
            best_swarm_steps=evaluation.best_swarm_steps,
            best_eval_mean_metric=evaluation.best_score,
            evaluation_seeds=f"{EVALUATION_SEEDS[0]}:{EVALUATION_SEEDS[0] + cfg.eval_episodes}",
        )
    write_config(work, record)
    if final.exists():
        shutil.rmtree(final)  # only a finished run with overwrite=True gets here
    os.replace(work, final)
    return final


__all__ = [
    "EVAL_COLUMNS",
    "EpisodeLogCallback",
    "EvaluationCallback",
    "LOG_COLUMNS",
    "ProgressBarCallback",
    "RunFolderError",
    "TrainingInterrupted",
    "make_env",
    "make_model",
    "run_metadata",
    "run_status",
    "train",
]
