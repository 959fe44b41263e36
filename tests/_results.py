"""Validation folders made by hand for the tests, written as :func:`experiments.validate.write_validation` writes them."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from experiments import paths, storage
from experiments.provenance import write_config


def write_episodes(folder: Path, df: pd.DataFrame, **record) -> Path:
    """``df`` as ``folder/episodes.csv`` with a record that vouches for it (its digest); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    storage.write_csv(folder / paths.EPISODES_CSV, df, float_format="%.17g")
    fields = {"command": "validate", "episodes": len(df), "metric_mean": float(df["metric"].mean()), **record}
    write_config(folder, storage.stamp(fields, folder, [paths.EPISODES_CSV]))
    return folder
