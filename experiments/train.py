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

import os
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from experiments import paths, storage
from experiments.callbacks import (
    EVAL_EPISODES_CSV,
    SNAPSHOTS_DIR,
    EpisodeLogCallback,
    EvaluationCallback,
    ProgressBarCallback,
    UpdateTimer,
)
from experiments.config import EVALUATION_SEEDS, ExperimentConfig, check_training_seed
from experiments.options import seeds_text
from experiments.provenance import run_record, write_config


class TrainingInterrupted(Exception):
    """A run ended by SIGINT or SIGTERM; its checkpoint is in ``folder`` (resume with ``resume=True``)."""

    def __init__(self, folder: Path, swarm_steps: int, signal_name: str) -> None:
        self.folder, self.swarm_steps, self.signal_name = folder, swarm_steps, signal_name
        super().__init__(
            f"{signal_name}: run interrupted at {swarm_steps} swarm steps; its checkpoint is in "
            f"{folder.as_posix()}/ (continue with --resume)"
        )


class RunFolderError(RuntimeError):
    """A run that would damage or be confused with another: a finished run, an interrupted one, another config."""


class _StopRequest:
    """SIGINT / SIGTERM / SIGHUP handlers that ask the run to stop at its next rollout boundary.

    A second SIGINT or SIGTERM stops it at once; SIGHUP, what a sweep's child gets when its sweep
    dies (:mod:`experiments.sweep`), may come more than once and only ever asks for the checkpoint.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal_name is not None:
            if signum == signal.SIGHUP:
                return
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> _StopRequest:
        self._mask = None
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
            # a run started with these signals blocked (inherited from its parent) still hears them
            self._mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, self.SIGNALS)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        if self._mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._mask)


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
                status = storage.read_record(folder).get("status")
            except storage.ResultError:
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
        stored = storage.read_record(work, required=True)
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
    check_training_seed(cfg, seed)
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be a positive number of swarm steps, got {checkpoint_every!r}")
    changes = cfg.changes_from_preset()
    if out is None:
        paths.existing_results(results)
    final = Path(out) if out is not None else paths.run_dir(cfg.name, cfg.preset, seed, results, changes)
    with storage.RunLock(final, "training run", resumable=True):  # one writer: a second train of this run stops here
        return _train_locked(
            cfg,
            seed,
            final,
            progress,
            tensorboard,
            checkpoint_every,
            resume,
            overwrite,
            progress_file,
            stop_at_swarm_steps,
        )


def _train_locked(
    cfg: ExperimentConfig,
    seed: int,
    final: Path,
    progress: bool,
    tensorboard: bool,
    checkpoint_every: int | None,
    resume: bool,
    overwrite: bool,
    progress_file: bool,
    stop_at_swarm_steps: int | None,
) -> Path:
    import torch as th

    from algorithms.checkpoint import (
        CheckpointError,
        StopTraining,
        load_checkpoint,
        remaining_timesteps,
        save_checkpoint,
    )
    from algorithms.memory import keep_freed_memory

    changes = cfg.changes_from_preset()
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
    previous = storage.read_record(work, required=True) if resuming else {}
    write_config(work, record)

    env = make_env(cfg, seed)
    model = make_model(cfg, env, seed, tensorboard_log=str(tb_dir) if tb_dir else None)
    timer = UpdateTimer(model.train)
    model.train = timer  # instance attribute: SB3's learn() calls self.train(...)
    episodes = EpisodeLogCallback(work / paths.TRAINING_LOG, cfg.n_drones, tb_dir / "episodes" if tb_dir else None)
    callbacks: list[BaseCallback] = [episodes]
    evaluation = None
    if cfg.eval_every is not None:
        seeds = EVALUATION_SEEDS[: cfg.eval_episodes]
        evaluation = EvaluationCallback(
            cfg, work / paths.EVALUATIONS_CSV, seeds, tb_dir / "episodes" if tb_dir else None, training_seed=seed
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
        try:
            extra = load_checkpoint(model, checkpoint)
        except CheckpointError as err:
            raise storage.UnreadableResultError(
                f"{err}: the run cannot resume from it; --overwrite starts it again"
            ) from None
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
    storage.save_with(model.save, work / paths.MODEL_NAME)
    if evaluation is not None:
        model.policy.load_state_dict(evaluation.best_state)
        model.metadata = run_metadata(cfg, seed, "best", evaluation.best_swarm_steps)
        storage.save_with(model.save, work / paths.BEST_MODEL_NAME)
    env.close()
    for leftover in (checkpoint, checkpoint.with_name(checkpoint.name + ".sha256"), work / paths.PROGRESS_NAME):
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
            evaluation_seeds=seeds_text(EVALUATION_SEEDS[: cfg.eval_episodes]),
        )
    write_config(work, storage.stamp(record, work, vouched_files(work)))
    if final.exists():
        shutil.rmtree(final)  # only a finished run with overwrite=True gets here
    os.replace(work, final)
    storage.fsync_folder(final.parent)
    return final


def vouched_files(folder: str | Path) -> list[str]:
    """The files of a finished run folder that its record holds digests of: models, snapshots, logs."""
    folder = Path(folder)
    names = [paths.MODEL_NAME, paths.BEST_MODEL_NAME, paths.TRAINING_LOG, paths.EVALUATIONS_CSV, EVAL_EPISODES_CSV]
    snapshots = sorted(p.relative_to(folder).as_posix() for p in (folder / SNAPSHOTS_DIR).glob("*.zip"))
    return [name for name in names if (folder / name).is_file()] + snapshots


__all__ = [
    "RunFolderError",
    "TrainingInterrupted",
    "make_env",
    "make_model",
    "run_metadata",
    "run_status",
    "train",
]
