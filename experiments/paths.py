"""Where every command reads and writes (relative to a results folder, default ``results/``).

::

    results/
      training/<experiment>/<preset>_seed<s>/   train: model.zip (last), best.zip, training_log.csv,
                                                evaluations.csv, config.json, tensorboard/
      training/<experiment>/<preset>_seed<s>.partial/
                                                a run in progress or interrupted (checkpoint.pt)
      validation/<task>/<policy>/               validate: episodes.csv, config.json
      tables/                                   compare: <table>.csv, <table>.md, config.json
      scratch/                                  runs and validations with non-preset settings
    thesis_figures/                             figures: fig_*.png (+ config.json)

``<policy>`` is a run's name (:mod:`experiments.runs`, which builds and parses
every name): ``<experiment>__<preset>__seed<s>_<snapshot>`` for a trained
network, ``random`` or ``heuristic`` (``heuristic__n5``, ``random__cam100`` at
other conditions) for the baselines.

A run writes into its ``.partial`` folder and renames it into place when it
finishes, so the canonical folder only ever holds a finished run. A run
whose settings differ from its preset's, and a validation on other seeds or
shorter episodes, go under ``scratch/`` with a short hash of what differs in
the folder name (:func:`variant_name`): they can never be taken for a preset
run.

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

import hashlib
import json
from pathlib import Path

#: The repository (or install prefix) holding the ``experiments`` package.
REPOSITORY = Path(__file__).resolve().parents[1]
RESULTS = REPOSITORY / "results"
FIGURES = REPOSITORY / "thesis_figures"

MODEL_NAME = "model.zip"
BEST_MODEL_NAME = "best.zip"
CHECKPOINT_NAME = "checkpoint.pt"
EVALUATIONS_CSV = "evaluations.csv"
PROGRESS_NAME = "progress.json"
TRAINING_LOG = "training_log.csv"
EPISODES_CSV = "episodes.csv"
BASELINES = ("random", "heuristic")


SCRATCH = "scratch"
PARTIAL_SUFFIX = ".partial"


def variant_name(changes: dict) -> str:
    """``""`` for no changes, else ``"-"`` and 8 hex digits of a hash of ``changes`` (sorted JSON).

    >>> variant_name({}), variant_name({"batch_size": 64})
    ('', '-2fdcb62e')
    """
    if not changes:
        return ""
    text = json.dumps(changes, sort_keys=True, default=str)
    return "-" + hashlib.sha256(text.encode()).hexdigest()[:8]


def run_dir(
    experiment: str, preset: str, seed: int, results: str | Path = RESULTS, changes: dict | None = None
) -> Path:
    """Folder of one training run; one with ``changes`` from its preset goes under ``scratch/``."""
    root = Path(results) / SCRATCH if changes else Path(results)
    return root / "training" / experiment / f"{preset}{variant_name(changes or {})}_seed{seed}"


def partial_dir(run: str | Path) -> Path:
    """Where the run of folder ``run`` writes until it finishes (and keeps its checkpoint if interrupted)."""
    run = Path(run)
    return run.with_name(run.name + PARTIAL_SUFFIX)


SNAPSHOTS = ("best", "last")


def validation_dir(task: str, policy: str, results: str | Path = RESULTS, changes: dict | None = None) -> Path:
    """Folder of one policy's validation episodes on ``task``; other seeds or settings go under ``scratch/``."""
    root = Path(results) / SCRATCH if changes else Path(results)
    return root / "validation" / task / f"{policy}{variant_name(changes or {})}"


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


def existing_results(results: str | Path) -> Path:
    """The results folder ``results`` if it is an existing folder; else a one-line :class:`MissingResultsError`."""
    path = require(results, "results folder")
    if not path.is_dir():
        raise MissingResultsError(
            f"results folder {path.as_posix()} is a file, not a folder; give a folder with --results"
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
    "BEST_MODEL_NAME",
    "CHECKPOINT_NAME",
    "EVALUATIONS_CSV",
    "PROGRESS_NAME",
    "SCRATCH",
    "SNAPSHOTS",
    "partial_dir",
    "variant_name",
    "EPISODES_CSV",
    "FIGURES",
    "MODEL_NAME",
    "MissingResultsError",
    "REPOSITORY",
    "RESULTS",
    "TRAINING_LOG",
    "existing_results",
    "for_record",
    "require",
    "run_dir",
    "tables_dir",
    "validation_csv",
    "validation_dir",
]
