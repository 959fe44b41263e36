"""What every figure of the package shares: the matplotlib entry, the saving, one label and colour per experiment.

The figures themselves live by kind: :mod:`experiments.figures` (maps and
episodes: Figs 5.1-5.3, 7.2, 7.4, and the registry of every thesis figure),
:mod:`experiments.curves` (training and evaluation curves and validation boxes
for any list of runs: Figs 7.1 and 7.3, a band when there is more than one
seed) and :mod:`experiments.beyond` (the study figures).

>>> label("wildfire_drqn"), colour("flood_dqn_team")
('DRQN, independent reward', '#8c564b')
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

DPI = 130
#: The running average of the training curves, in episodes, as the thesis's Fig 7.1.
RUNNING_WINDOW = 21

#: One label and one colour per experiment, in every figure.
EXPERIMENT_STYLE: dict[str, tuple[str, str]] = {
    "wildfire_dqn_independent": ("DQN, independent reward", "#1f77b4"),
    "wildfire_dqn_team": ("DQN, team reward", "#d62728"),
    "wildfire_drqn": ("DRQN, independent reward", "#2ca02c"),
    "flood_dqn": ("DQN, independent reward", "#9467bd"),
    "flood_dqn_team": ("DQN, team reward", "#8c564b"),
}


def label(experiment: str) -> str:
    """The experiment's label in figures (its name where it has none)."""
    return EXPERIMENT_STYLE.get(experiment, (experiment, ""))[0]


def colour(experiment: str) -> str:
    """The experiment's colour in figures (grey where it has none)."""
    return EXPERIMENT_STYLE.get(experiment, ("", "#7f7f7f"))[1] or "#7f7f7f"


def pyplot() -> Any:
    """``matplotlib.pyplot`` on a non-interactive backend unless one was chosen."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: Path) -> Path:
    """Write ``fig`` as PNG to ``path`` (folders made; atomically), close it, return ``path``."""
    from experiments import storage

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    storage.save_with(lambda tmp: fig.savefig(tmp, dpi=DPI, bbox_inches="tight", format=path.suffix[1:]), path)
    pyplot().close(fig)
    return path


def missing(ax: Any, text: str) -> None:
    """Say on an empty panel what is missing."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, wrap=True, color="0.3")


__all__ = ["DPI", "EXPERIMENT_STYLE", "RUNNING_WINDOW", "colour", "label", "missing", "pyplot", "save"]
