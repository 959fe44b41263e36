"""Training: one experiment config, one seed, one run folder.

:func:`train` builds the swarm's ``VecEnv`` (:class:`surveillance_env.SwarmVecEnv`,
E swarms x N drones) and the model (:class:`algorithms.MultiAgentDQN` or
:class:`algorithms.DRQN`) from an :class:`~experiments.config.ExperimentConfig`,
learns, and writes into its folder (:func:`experiments.paths.run_dir`):

``model.zip``
    The trained network (loads without unpickling code).
``training_log.csv``
    One row per finished swarm episode: ``episode``, ``swarm_steps`` (when it
    ended), ``mean_drone_return`` (under the training reward scheme),
    ``episode_metric`` (sum over steps and drones of the individual rewards,
    comparable across schemes), ``env`` and ``wall_time_s``.
``tensorboard/``
    SB3's scalars (loss, Q, exploration rate, by transitions) and, under
    ``episodes/``, the two per-episode numbers by swarm steps.
``config.json``
    The config, seed, package version, git commit; at the end also the
    measured speed (swarm steps per second, seconds per update).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from experiments import paths
from experiments.config import ExperimentConfig, check_training_seed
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

    def _on_training_start(self) -> None:
        self._file = self.csv_path.open("w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(LOG_COLUMNS)
        if self.tensorboard_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.tensorboard_dir))
        self._t0 = time.perf_counter()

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
    """A tqdm bar over swarm steps, showing the last episode metric and epsilon."""

    def __init__(self, total_swarm_steps: int, n_drones: int, episodes: EpisodeLogCallback, desc: str) -> None:
        super().__init__()
        self.total = int(total_swarm_steps)
        self.n_drones = int(n_drones)
        self.episodes = episodes
        self.desc = desc
        self._bar: Any = None
        self._done = 0

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(total=self.total, desc=self.desc, unit="swarm step", unit_scale=True, smoothing=0.05)

    def _on_step(self) -> bool:
        now = self.num_timesteps // self.n_drones
        self._bar.update(now - self._done)
        self._done = now
        if self.episodes.last_metric is not None and self.n_calls % 50 == 0:
            self._bar.set_postfix(
                episodes=self.episodes.episodes,
                metric=f"{self.episodes.last_metric:.0f}",
                eps=f"{self.model.exploration_rate:.2f}",
                refresh=False,
            )
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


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


def make_env(cfg: ExperimentConfig, seed: int) -> Any:
    """The training ``VecEnv`` of ``cfg`` (E swarms x N drones), seeded with ``seed``."""
    from surveillance_env import SwarmVecEnv

    return SwarmVecEnv(
        cfg.task,
        n_envs=cfg.n_envs,
        n_drones=cfg.n_drones,
        reward_scheme=cfg.reward_scheme,
        seed=seed,
        **cfg.env_params(),
    )


def make_model(cfg: ExperimentConfig, env: Any, seed: int, tensorboard_log: str | None = None) -> Any:
    """A fresh model of ``cfg`` on ``env``."""
    if cfg.algorithm == "drqn":
        from algorithms.drqn import DRQN as model_class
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


def train(
    cfg: ExperimentConfig,
    seed: int = 0,
    out: str | Path | None = None,
    progress: bool = True,
    tensorboard: bool = True,
) -> Path:
    """Train ``cfg`` with ``seed``; returns the run folder (module docstring).

    Parameters
    ----------
    cfg : ExperimentConfig
    seed : int
        Seeds the model (initial weights, exploration) and the environments.
    out : path, optional
        Run folder; default :func:`experiments.paths.run_dir`.
    progress : bool
        Show a tqdm bar.
    tensorboard : bool
        Write TensorBoard logs into ``out/tensorboard``.
    """
    import torch as th

    check_training_seed(cfg, seed)
    out = Path(out) if out is not None else paths.run_dir(cfg.name, cfg.preset, seed)
    out.mkdir(parents=True, exist_ok=True)
    th.set_num_threads(cfg.torch_threads)
    tb_dir = out / "tensorboard" if tensorboard else None
    record = run_record(
        "train",
        experiment=cfg.name,
        preset=cfg.preset,
        changed_from_preset=cfg.changes_from_preset(),
        seed=seed,
        config=cfg.to_dict(),
        status="running",
    )
    write_config(out, record)

    env = make_env(cfg, seed)
    model = make_model(cfg, env, seed, tensorboard_log=str(tb_dir) if tb_dir else None)
    timer = _UpdateTimer(model.train)
    model.train = timer  # instance attribute: SB3's learn() calls self.train(...)
    episodes = EpisodeLogCallback(out / paths.TRAINING_LOG, cfg.n_drones, tb_dir / "episodes" if tb_dir else None)
    callbacks: list[BaseCallback] = [episodes]
    if progress:
        callbacks.append(
            ProgressBarCallback(
                cfg.algo.total_swarm_steps, cfg.n_drones, episodes, f"training {cfg.name} ({cfg.preset})"
            )
        )
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(callback=CallbackList(callbacks), tb_log_name=cfg.name, log_interval=cfg.n_envs * cfg.n_drones)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    del model.train  # back to the class's method before saving
    model.save(out / paths.MODEL_NAME)
    env.close()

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
    write_config(out, record)
    return out


__all__ = ["EpisodeLogCallback", "LOG_COLUMNS", "ProgressBarCallback", "make_env", "make_model", "train"]
