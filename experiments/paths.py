"""Where every command reads and writes (relative to a results folder, default ``results/``).

::

    results/
      training/<experiment>/<preset>_seed<s>/   train: model.zip, training_log.csv,
                                                config.json, tensorboard/
      validation/<task>/<policy>/               validate: episodes.csv, config.json
      tables/                                   compare: <table>.csv, <table>.md, config.json
    thesis_figures/                             figures: fig_*.png (+ config.json)

``<policy>`` is ``<experiment>__<preset>`` for a trained model, ``random`` or
``heuristic`` for the baselines.
"""

from __future__ import annotations

from pathlib import Path

RESULTS = Path("results")
FIGURES = Path("thesis_figures")

MODEL_NAME = "model.zip"
TRAINING_LOG = "training_log.csv"
EPISODES_CSV = "episodes.csv"
BASELINES = ("random", "heuristic")


def run_dir(experiment: str, preset: str, seed: int, results: str | Path = RESULTS) -> Path:
    """Folder of one training run."""
    return Path(results) / "training" / experiment / f"{preset}_seed{seed}"


def model_path(experiment: str, preset: str, seed: int = 0, results: str | Path = RESULTS) -> Path:
    return run_dir(experiment, preset, seed, results) / MODEL_NAME


def training_log(experiment: str, preset: str, seed: int = 0, results: str | Path = RESULTS) -> Path:
    return run_dir(experiment, preset, seed, results) / TRAINING_LOG


def policy_name(experiment: str, preset: str) -> str:
    """Name of a trained model's validation folder."""
    return f"{experiment}__{preset}"


def validation_dir(task: str, policy: str, results: str | Path = RESULTS) -> Path:
    """Folder of one policy's validation episodes on ``task``."""
    return Path(results) / "validation" / task / policy


def validation_csv(task: str, policy: str, results: str | Path = RESULTS) -> Path:
    return validation_dir(task, policy, results) / EPISODES_CSV


def tables_dir(results: str | Path = RESULTS) -> Path:
    return Path(results) / "tables"


__all__ = [
    "BASELINES", "EPISODES_CSV", "FIGURES", "MODEL_NAME", "RESULTS", "TRAINING_LOG", "model_path", "policy_name",
    "run_dir", "tables_dir", "training_log", "validation_csv", "validation_dir",
]
