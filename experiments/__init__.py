"""The thesis's experiments: train, validate, compare, draw, reproduce.

``python -m experiments --help`` lists the commands. The modules, one step each:
:mod:`experiments.config` (one config per experiment, presets ``thesis`` and
``quick``), :mod:`experiments.train`, :mod:`experiments.lockstep` (trained
models and the two baselines behind one lockstep interface),
:mod:`experiments.validate` (100 fixed seeds, batched), :mod:`experiments.tables`
(Welch tests over the per-episode CSVs), :mod:`experiments.figures`,
:mod:`experiments.reproduce`; :mod:`experiments.paths` says where each writes
and :mod:`experiments.provenance` what goes into every ``config.json``.
"""

from experiments.config import EXPERIMENTS, VALIDATION_SEEDS, ExperimentConfig, get_config

__all__ = ["EXPERIMENTS", "VALIDATION_SEEDS", "ExperimentConfig", "get_config"]
