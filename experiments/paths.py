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

The default folders are those of the repository this package was loaded from
(:data:`REPOSITORY`), whatever the working directory; every command takes
``--results`` for another one. Commands that read results (compare, figures,
reproduce, validating a trained model) stop with a :class:`MissingResultsError`
naming the folder or file they lack, instead of writing tables from nothing.

Examples
--------
>>> (RESULTS.parent == REPOSITORY, RESULTS.name, FIGURES.name)
(True, 'results', 'thesis_figures')
>>> require(REPOSITORY / "no_such_folder", "results folder")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
experiments.paths.MissingResultsError: results folder .../no_such_folder does not exist ...
"""

from __future__ import annotations

from pathlib import Path

#: The repository (or install prefix) holding the ``experiments`` package.
REPOSITORY = Path(__file__).resolve().parents[1]
RESULTS = REPOSITORY / "results"
FIGURES = REPOSITORY / "thesis_figures"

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


class MissingResultsError(FileNotFoundError):
    """A results folder or file that a command reads does not exist."""


def require(path: str | Path, what: str) -> Path:
    """``path`` if it exists; else a :class:`MissingResultsError` that says what is missing and where."""
    path = Path(path)
    if not path.exists():
        raise MissingResultsError(
            f"{what} {path.resolve().as_posix()} does not exist (working directory {Path.cwd().as_posix()}); "
            f"give the results folder with --results (default: {RESULTS.as_posix()})"
        )
    return path


def for_record(path: str | Path) -> str:
    """``path`` relative to the repository when inside it (as runs record their inputs), else absolute."""
    path = Path(path).resolve()
    try:
        return path.relative_to(REPOSITORY).as_posix()
    except ValueError:
        return path.as_posix()


__all__ = [
    "BASELINES",
    "EPISODES_CSV",
    "FIGURES",
    "MODEL_NAME",
    "MissingResultsError",
    "REPOSITORY",
    "RESULTS",
    "TRAINING_LOG",
    "for_record",
    "model_path",
    "policy_name",
    "require",
    "run_dir",
    "tables_dir",
    "training_log",
    "validation_csv",
    "validation_dir",
]
