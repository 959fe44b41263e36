"""The thesis's experiments: train, validate, tabulate, draw, report, reproduce.

``python -m experiments --help`` lists the commands. The modules are split by
what a thing is, so that the file list says where it lives; a run flows
through them top to bottom:

What a run is
    :mod:`~experiments.config` (one config per experiment; presets ``thesis``,
    ``cpu``, ``quick``; study conditions such as the camera range and N are
    config fields), :mod:`~experiments.options` (the command-line options
    generated from the configs), :mod:`~experiments.runs` (the identity of a
    trained run and of a baseline: every folder, file and name is resolved
    there, and only there), :mod:`~experiments.paths` (the folder layout) and
    :mod:`~experiments.provenance` (what every ``config.json`` records).
Training
    :mod:`~experiments.train` (one run, checkpoints, resume),
    :mod:`~experiments.callbacks` (its logs, progress and greedy evaluations)
    and :mod:`~experiments.sweep` (experiments x seeds, locally or on Ray).
Validation
    :mod:`~experiments.lockstep` (trained networks and the baselines behind one
    lockstep interface, greedy on float64 Q-values) and
    :mod:`~experiments.validate` (the one validation path of every command:
    a trained run or a baseline on the 100 validation seeds).
Analysis
    :mod:`~experiments.stats` (IQM, bootstrap intervals, probability of
    improvement), :mod:`~experiments.evidence` (aggregates, tests, the one
    verdict rule and the number formats of every table),
    :mod:`~experiments.tables` (the thesis's tables as data, every preset
    through the same path), :mod:`~experiments.studies` and
    :mod:`~experiments.beyond` (the studies beyond the thesis: their
    specification, and their tables and findings).
Figures
    :mod:`~experiments.plotting` (what every figure shares: one label and
    colour per experiment), :mod:`~experiments.maps` (Figs 5.1-5.3 and the
    episodes flown over the maps), :mod:`~experiments.figures` (the registry,
    Figs 7.2 and 7.4), :mod:`~experiments.curves` (Figs 7.1 and 7.3 and the
    validation boxes, over any list of runs) and
    :mod:`~experiments.study_figures`.
Pipeline
    :mod:`~experiments.jobs` (the pool of worker processes and their progress
    lines), :mod:`~experiments.committed` (checking the committed validations
    bit for bit), :mod:`~experiments.reproduce` (the main job),
    :mod:`~experiments.report` (``results/REPORT.md`` and the README's block,
    from the tables), :mod:`~experiments.cli` and :mod:`~experiments.commands`
    (the command line).
"""

from experiments.config import EXPERIMENTS, VALIDATION_SEEDS, ExperimentConfig, get_config

__all__ = ["EXPERIMENTS", "VALIDATION_SEEDS", "ExperimentConfig", "get_config"]
