"""The commands of ``python -m experiments``: one function per command, each taking the parsed arguments.

The parser is :mod:`experiments.cli`; what each command computes lives in the
module it calls (training, validation, tables, figures, sweeps, reproduce,
the report). A command returns its exit status: 0, 1 when ``reproduce``
found a difference, 2 for an error it reports in one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import paths
from experiments.config import VALIDATION_SEEDS, get_config
from experiments.options import config_from_args, option_names


def _seeds(args: argparse.Namespace) -> list[int]:
    seeds = list(args.seeds) if args.seeds else list(VALIDATION_SEEDS)
    if args.n_seeds is not None:
        seeds = seeds[: args.n_seeds]
    return seeds


def _env_params(args: argparse.Namespace) -> dict:
    return {} if getattr(args, "episode_steps", None) is None else {"episode_steps": args.episode_steps}


def cmd_train(args: argparse.Namespace) -> int:
    from experiments.train import RunFolderError, TrainingInterrupted, train

    try:
        cfg = config_from_args(args)
    except (TypeError, ValueError) as err:
        print(f"python -m experiments train: error: {err}", file=sys.stderr)
        return 2
    if args.print_config:
        for k, v in cfg.flat().items():
            print(f"{k} = {v!r}")
        return 0
    try:
        run = train(
            cfg,
            args.seed,
            args.out,
            progress=not args.no_progress,
            tensorboard=not args.no_tensorboard,
            results=args.results,
            checkpoint_every=args.checkpoint_every or None,
            resume=args.resume,
            overwrite=args.overwrite,
        )
    except RunFolderError as err:
        print(f"python -m experiments train: error: {err}", file=sys.stderr)
        return 2
    except TrainingInterrupted as err:
        print(err, file=sys.stderr)
        return 130
    print(f"trained {cfg.name} ({cfg.label}, seed {args.seed}): {run.as_posix()}/")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from experiments.lockstep import ModelMismatchError, load_model
    from experiments.runs import BaselineRun, TrainedRun
    from experiments.validate import validate_baseline, validate_trained, validation_changes

    seeds = _seeds(args)
    if args.policy in paths.BASELINES:
        task = args.task or "wildfire"
        base = BaselineRun(args.policy, n_drones=args.n_drones)
        changes = validation_changes(seeds, episode_steps=args.episode_steps)
        out = Path(args.out) if args.out else base.validation_dir(task, args.results, changes)
        df = validate_baseline(
            base,
            task,
            args.results,
            seeds,
            _env_params(args),
            folder=out,
            random_seed=args.random_seed,
            progress=not args.no_progress,
            coverage=args.coverage,
        )
        name = base.name
    else:
        cfg = get_config(args.policy, args.preset)
        if args.task and args.task != cfg.task:
            print(f"{args.policy} is a {cfg.task} experiment, not {args.task}", file=sys.stderr)
            return 2
        task = cfg.task
        snapshot = args.snapshot
        if args.model:
            model_file = Path(args.model)
        else:
            if snapshot is None:  # the selected snapshot where the run kept one
                best = TrainedRun(args.policy, args.preset, args.train_seed, "best").model_file(args.results)
                snapshot = "best" if best.is_file() else "last"
            model_file = TrainedRun(args.policy, args.preset, args.train_seed, snapshot).model_file(args.results)
        paths.require(model_file, "model file")
        meta = load_model(model_file, args.device).metadata or {}  # which run the file holds
        run = TrainedRun(
            args.policy,
            args.preset,
            int(meta.get("training_seed", args.train_seed)),
            meta.get("snapshot", snapshot or "last"),
        )
        name = run.name
        changes = validation_changes(seeds, meta.get("changed_from_preset"), args.episode_steps)
        out = Path(args.out) if args.out else paths.validation_dir(task, name, args.results, changes)
        try:
            df = validate_trained(
                run if args.model else TrainedRun(args.policy, args.preset, args.train_seed, snapshot),
                args.results,
                seeds,
                _env_params(args),  # on top of the experiment's own environment (e.g. a reduced camera)
                folder=out,
                model_file=model_file,
                progress=not args.no_progress,
                coverage=args.coverage,
                device=args.device,
                chunk_rows=args.chunk_rows,
                check_identity=not args.model,
            )
        except ModelMismatchError as err:
            print(f"python -m experiments validate: error: {err}", file=sys.stderr)
            return 2
    print(
        f"{task}/{name}: mean episode metric {df.metric.mean():.1f} (std {df.metric.std():.1f}) over {len(df)} episodes "
        f"-> {(out / paths.EPISODES_CSV).as_posix()}"
    )
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from experiments import tables
    from experiments.evidence import IncomparableError

    out = Path(args.out) if args.out else tables.tables_out(args.results, args.preset)
    try:
        made = tables.make_tables(args.results, args.preset, out, names=args.tables)
    except IncomparableError as err:
        print(f"python -m experiments compare: error: {err}", file=sys.stderr)
        return 2
    for table in made:
        print(tables.to_markdown(table))
    print(f"tables written to {out.as_posix()}/")
    return 0


def cmd_figures(args: argparse.Namespace) -> int:
    from experiments.figures import FIGURES, make_figures
    from experiments.provenance import digests, figures_record, write_config

    before = digests(Path(args.out) / FIGURES[k] for k in (args.only or FIGURES) if k in FIGURES)
    written = make_figures(
        args.results,
        args.out,
        args.preset,
        names=args.only,
        env_params=_env_params(args),
        progress=not args.no_progress,
    )
    write_config(args.out, figures_record(args.out, args.preset, [p.name for p in written]), outputs_before=before)
    for p in written:
        print(p.as_posix())
    return 0


def cmd_beyond(args: argparse.Namespace) -> int:
    from experiments import beyond
    from experiments.evidence import IncomparableError

    studies = list(dict.fromkeys(args.studies or beyond.STUDIES))
    paths.existing_results(args.results)
    if args.validate_baselines:
        for study in studies:
            for csv in beyond.validate_baselines(study, args.results, progress=not args.no_progress):
                print(f"validated {csv.as_posix()}")
    tables_out = Path(args.tables_out) if args.tables_out else paths.tables_dir(args.results) / "beyond"
    figures_out = Path(args.figures_out) if args.figures_out else paths.FIGURES
    try:
        written = beyond.make_beyond(args.results, tables_out, figures_out, args.preset, studies, args.snapshot)
    except IncomparableError as err:
        print(f"python -m experiments beyond: error: {err}", file=sys.stderr)
        return 2
    for path in written:
        print(path.as_posix())
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from experiments.report import README, ReportError, write_report

    paths.existing_results(args.results)
    readme = None if args.no_readme else (Path(args.readme) if args.readme else README)
    try:
        changed = write_report(args.results, readme)
    except ReportError as err:
        print(f"python -m experiments report: error: {err}", file=sys.stderr)
        return 2
    for path in changed:
        print(f"wrote {Path(path).as_posix()}")
    if not changed:
        print("report unchanged")
    return 0


def cmd_restamp(args: argparse.Namespace) -> int:
    from experiments.committed import restamp

    for path in args.folders:
        stamped = restamp(path)
        for folder, changed in stamped:
            print(f"{folder.as_posix()}: {'stamped' if changed else 'unchanged'}")
        if not stamped:
            print(f"{Path(path).as_posix()}: no finished run or validation", file=sys.stderr)
            return 1
    return 0


def cmd_benchmarl(args: argparse.Namespace) -> int:
    try:
        from experiments import benchmarl_runs
    except ImportError as err:
        print(
            f"python -m experiments benchmarl: error: {err}; it needs the benchmarl extra: "
            'pip install -c constraints.txt -e ".[benchmarl]"',
            file=sys.stderr,
        )
        return 2
    changes = {k: v for k, v in (("frames", args.frames), ("eval_every", args.eval_every)) if v is not None}
    if args.episode_steps is not None:
        changes["env_params"] = {"episode_steps": args.episode_steps}
    results = Path(args.results)
    if changes or args.n_seeds:  # a smoke run is no preset run: it goes under scratch/
        results = results / paths.SCRATCH / f"benchmarl{paths.variant_name({**changes, 'n_seeds': args.n_seeds})}"
    try:
        p = benchmarl_runs.protocol(args.preset, **changes)
        folders = benchmarl_runs.sweep_benchmarl(
            args.algorithms,
            list(args.seeds),
            args.preset,
            results,
            snapshots=tuple(args.snapshots.split(",")),
            progress=not args.no_progress,
            p=p,
            validation_seeds=VALIDATION_SEEDS[: args.n_seeds] if args.n_seeds else VALIDATION_SEEDS,
            episode_steps=args.episode_steps,
        )
    except (TypeError, ValueError) as err:
        print(f"python -m experiments benchmarl: error: {err}", file=sys.stderr)
        return 2
    for folder in folders:
        print(f"validated: {folder.as_posix()}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from experiments.sweep import SweepInterrupted, plan, sweep

    overrides = {name: getattr(args, name) for name in option_names() if hasattr(args, name)}
    try:
        seeds = args.seeds
        validation_seeds = tuple(VALIDATION_SEEDS[: args.n_seeds] if args.n_seeds else VALIDATION_SEEDS)
        specs = plan(
            args.experiments,
            seeds,
            args.preset,
            args.results,
            overrides=overrides,
            checkpoint_every=args.checkpoint_every or None,
            validation_seeds=validation_seeds,
            snapshots=tuple(args.snapshots.split(",")) if args.snapshots else None,
        )
    except (TypeError, ValueError) as err:
        print(f"python -m experiments sweep: error: {err}", file=sys.stderr)
        return 2
    try:
        results = sweep(
            specs,
            args.jobs,
            args.backend,
            args.address,
            args.report_every,
            gpus_per_run=args.gpus_per_run,
        )
    except SweepInterrupted:
        print(
            "sweep interrupted: the runs in progress saved checkpoints; run the same command to resume", file=sys.stderr
        )
        return 130
    except RuntimeError as err:
        print(f"python -m experiments sweep: error: {err}", file=sys.stderr)
        return 1
    print(f"sweep finished: {len(results)} runs trained and validated under {Path(args.results).as_posix()}/")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from experiments.reproduce import reproduce

    overrides = {k: getattr(args, k) for k in option_names() if hasattr(args, k)}
    summary = reproduce(
        args.preset,
        args.retrain,
        args.results,
        args.figures,
        _seeds(args),
        args.jobs,
        overrides,
        _env_params(args),
        progress=not args.no_progress,
        model_device=args.model_device,
        gifs=not args.no_gifs,
        all_=args.all,
        sample=args.sample,
        every_folder=args.every_folder,
    )
    problems = []
    for check in summary["differing"]:
        problems.append(f"{check.label}: episodes of seeds {', '.join(map(str, check.differing))} differ")
    problems += summary["failed"]
    if problems:
        print(
            "python -m experiments reproduce: error: not reproduced bit for bit (the tables and figures were still "
            "written):\n  " + "\n  ".join(problems),
            file=sys.stderr,
        )
        return 1
    return 0
