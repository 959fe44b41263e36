"""Command line: ``python -m experiments {train,validate,compare,figures,beyond,report,sweep,reproduce} ...``.

Run ``python -m experiments COMMAND --help`` for the options of each command.
:func:`build_parser` makes the parser (one subparser per command, the
training options generated from the config dataclasses), :func:`main` runs
a command of :mod:`experiments.commands`.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")  # Landlab's and torch's threads slow small machines down
os.environ.setdefault("MPLBACKEND", "Agg")

from experiments import paths, storage  # noqa: E402
from experiments.commands import (  # noqa: E402
    cmd_benchmarl,
    cmd_beyond,
    cmd_compare,
    cmd_figures,
    cmd_report,
    cmd_reproduce,
    cmd_restamp,
    cmd_sweep,
    cmd_train,
    cmd_validate,
)
from experiments.config import COVERAGE_RANGE_M, EXPERIMENTS, PRESETS  # noqa: E402
from experiments.options import add_config_options, seeds_argument  # noqa: E402
from experiments.reproduce import FULL_TIME, SAMPLED_TIME  # noqa: E402

DESCRIPTION = """\
Reproduce the thesis's experiments: swarms of fixed-wing drones that learn (multi-agent DQN and
DRQN) to keep a wildfire or a flood in view.

commands:
  train       train one experiment with a preset and a seed; writes model.zip, training_log.csv
              (episode, swarm steps, mean drone return, episode metric), TensorBoard logs and
              config.json into results/training/EXP/PRESET_seedS/
  validate    fly a trained model, or the random / hand-written baseline, greedily on the 100
              validation seeds (10000..10099), all episodes in lockstep; writes episodes.csv
              (seed, metric, r1..r4) and config.json into results/validation/TASK/POLICY/
  compare     the tables (Table 7.1 independent vs team reward, DRQN vs DQN, the flood) over
              training seeds, from the validation CSVs only: CSV + Markdown into
              results/tables/PRESET/
  figures     Figs 5.1-5.3 (wildfire, flood, observation sampling) and 7.1-7.4 (training curves,
              example episodes) as PNG into thesis_figures/
  reproduce   fly a stated sample of the committed validations again and check them bit for bit
              against their CSVs, then every table and figure; --all re-validates every episode,
              --retrain trains from scratch first. Time: {sampled};
              --all: {full}
  beyond      the studies beyond the thesis (camera range, swarm size, QMIX, BenchMARL) over seeds:
              tables into results/tables/beyond/, figures thesis_figures/beyond_*.png
  benchmarl   train BenchMARL's MAPPO, IPPO, QMIX or VDN on the wildfire at a preset's budget
              (results/training/benchmarl_ALGO/) and validate them as the DQN's runs (needs the
              benchmarl extra)
  report      results/REPORT.md and the README's results block, composed from the tables

experiments: {experiments}
presets: thesis (the thesis's hyperparameters and network; a GPU job), quick (compact network;
the committed quick runs took 13-16 min of CPU time each, 47-53 min on 2 shared CPU cores)

folders: results/ and thesis_figures/ of the repository by default, from any working directory
(--results, --out, --figures for others); reading a folder or file that does not exist is an error
""".format(experiments=", ".join(EXPERIMENTS), sampled=SAMPLED_TIME, full=FULL_TIME)


def _count_argument(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {value}")
    return value


def _positive_count(text: str) -> int:
    value = _count_argument(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {value}")
    return value


def _add_validation_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seeds",
        type=seeds_argument,
        help="validation seeds, e.g. 10000-10099 or 10000,10005 (default: the 100 validation seeds)",
    )
    p.add_argument("--n-seeds", type=_positive_count, help="use only the first N seeds (smoke tests)")
    p.add_argument("--episode-steps", type=int, help="shorten the episodes (smoke tests only; default: the task's)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p: argparse.ArgumentParser, preset: bool = True, default_preset: str = "quick") -> None:
        p.add_argument(
            "--results",
            default=paths.RESULTS.as_posix(),
            help="results folder (default: the repository's results/, whatever the working directory)",
        )
        if preset:
            p.add_argument(
                "--preset", choices=PRESETS, default=default_preset, help=f"which preset (default: {default_preset})"
            )
        p.add_argument("--no-progress", action="store_true", help="no progress bars")

    p = sub.add_parser(
        "train",
        help="train one experiment (model, training log, TensorBoard, config.json)",
        description="Train EXPERIMENT with a preset; every setting can be changed with its option below.",
    )
    p.add_argument("experiment", choices=list(EXPERIMENTS), metavar="EXPERIMENT", help=", ".join(EXPERIMENTS))
    p.add_argument("--seed", type=_count_argument, default=0, help="training seed (model and environments; default 0)")
    p.add_argument(
        "--out",
        help="run folder (default: results/training/EXPERIMENT/PRESET_seedSEED, or under results/scratch/ "
        "when a setting differs from the preset's)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=_count_argument,
        default=100_000,
        metavar="N",
        help="save a checkpoint every N swarm steps (default 100000; 0: only on SIGINT / SIGTERM)",
    )
    p.add_argument("--resume", action="store_true", help="continue the interrupted run from its checkpoint")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="train again over a finished run (kept until the new one finishes) or discard an interrupted one",
    )
    p.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard logs")
    p.add_argument("--print-config", action="store_true", help="print the resolved settings and exit")
    common(p)
    add_config_options(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "validate",
        help="fly a model or a baseline on the validation seeds (episodes.csv)",
        description="Validate POLICY greedily on the fixed validation seeds, all episodes in lockstep.",
    )
    p.add_argument(
        "policy",
        metavar="POLICY",
        choices=[*EXPERIMENTS, *paths.BASELINES],
        help=f"an experiment (its trained model), or {' / '.join(paths.BASELINES)}",
    )
    p.add_argument("--task", choices=["wildfire", "flood"], help="task of a baseline (default wildfire)")
    p.add_argument("--model", help="model file (default: the experiment's run folder, see --train-seed)")
    p.add_argument(
        "--train-seed", type=_count_argument, default=0, help="training seed of the default model (default 0)"
    )
    p.add_argument(
        "--snapshot",
        choices=paths.SNAPSHOTS,
        help="which model of the run: best (selected on the held-out evaluation seeds; the default where the "
        "run kept one) or last (the network at the end of training, what the thesis validated)",
    )
    p.add_argument("--n-drones", type=_positive_count, default=2, help="swarm size for a baseline (default 2)")
    p.add_argument("--random-seed", type=_count_argument, default=0, help="seed of the random policy (default 0)")
    p.add_argument("--chunk-rows", type=_positive_count, default=50, help="drone rows per network call (default 50)")
    p.add_argument(
        "--coverage",
        action="store_true",
        help="also record each episode's mean coverage (the share of active cells within "
        f"{COVERAGE_RANGE_M:g} m of a drone, in its field of view), as the sweeps do for wildfire runs",
    )
    p.add_argument(
        "--device",
        default="cpu",
        help="torch device the model is loaded on (default cpu); the greedy actions are always computed on the CPU in float64",
    )
    p.add_argument(
        "--out",
        help="output folder (default: results/validation/TASK/POLICY; other seeds or episode lengths go "
        "under results/scratch/)",
    )
    _add_validation_options(p)
    common(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser(
        "compare",
        help="tables with Welch's t-test from the validation CSVs",
        description="Compute the tables from results/validation/ (nothing is retrained or re-flown).",
    )
    p.add_argument("--tables", nargs="+", help="only these tables (table_7_1, table_drqn_vs_dqn, table_flood)")
    p.add_argument("--out", help="output folder (default: results/tables/PRESET)")
    common(p, default_preset="cpu")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser(
        "figures",
        help="draw the thesis's figures as PNG",
        description="Draw Figs 5.1-5.3 and 7.1-7.4 into thesis_figures/.",
    )
    p.add_argument(
        "--out", default=paths.FIGURES.as_posix(), help="output folder (default: the repository's thesis_figures/)"
    )
    p.add_argument(
        "--only", nargs="+", metavar="FIG", help="only these figures (5.1 5.2 5.3 7.1 7.2 7.3 7.4 validation)"
    )
    p.add_argument("--episode-steps", type=int, help="shorten the episodes flown (smoke tests only)")
    common(p, default_preset="cpu")
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser(
        "beyond",
        help="the studies beyond the thesis (camera range, swarm size, QMIX, BenchMARL): tables and figures",
        description="Tables (results/tables/beyond/) and figures (thesis_figures/beyond_*.png) of the studies "
        "beyond the thesis, over training seeds, from the validation CSVs only; missing runs are reported. "
        "--validate-baselines first flies the random policy and the hand-written controller at every "
        "condition that lacks them.",
    )
    p.add_argument(
        "--study",
        dest="studies",
        nargs="+",
        action="extend",
        choices=["observability", "swarm_size", "qmix", "benchmarl"],
        metavar="STUDY",
        help="only these studies: observability, swarm_size, qmix, benchmarl (repeatable; default: all)",
    )
    p.add_argument(
        "--validate-baselines",
        action="store_true",
        help="validate the baselines missing at the studies' conditions first (on the 100 validation seeds)",
    )
    p.add_argument(
        "--snapshot",
        choices=paths.SNAPSHOTS,
        default="best",
        help="snapshot of the findings and figures (default best)",
    )
    p.add_argument("--tables-out", help="tables folder (default: results/tables/beyond)")
    p.add_argument("--figures-out", help="figures folder (default: the repository's thesis_figures/)")
    common(p, default_preset="cpu")
    p.set_defaults(func=cmd_beyond)

    p = sub.add_parser(
        "sweep",
        help="train and validate the grid of experiments x training seeds (resumable; local or Ray)",
        description="Train every (experiment, seed) run that is not finished (interrupted ones resume from "
        "their checkpoints), then validate each run's snapshots on the validation seeds (the thesis's "
        "experiments: best and last; the others: best; --snapshots chooses). "
        "Run the same command again after an interruption.",
    )
    p.add_argument(
        "experiments", nargs="+", choices=list(EXPERIMENTS), metavar="EXPERIMENT", help=", ".join(EXPERIMENTS)
    )
    p.add_argument(
        "--seeds", type=seeds_argument, default="0-4", help="training seeds, e.g. 0-4 or 0,2,5 (default 0-4)"
    )
    p.add_argument(
        "--jobs", type=_positive_count, default=1, help="runs at the same time, one CPU core each (default 1)"
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local", help="child processes or Ray tasks")
    p.add_argument("--address", help="Ray cluster to join (e.g. auto or ray://HEAD:10001; default: a local Ray)")
    p.add_argument("--gpus-per-run", type=float, default=0.0, help="GPUs each Ray task declares (default 0)")
    p.add_argument(
        "--checkpoint-every",
        type=_count_argument,
        default=50_000,
        metavar="N",
        help="checkpoint every N swarm steps (default 50000; 0: only on SIGINT / SIGTERM)",
    )
    p.add_argument(
        "--n-seeds", type=_positive_count, help="validate on the first N validation seeds only (smoke tests)"
    )
    p.add_argument(
        "--snapshots",
        help="snapshots to validate, e.g. best,last (default: best,last for the thesis's experiments, best for "
        "the others; a run without a best snapshot validates its last)",
    )
    p.add_argument("--report-every", type=float, default=60.0, help="seconds between progress lines (default 60)")
    common(p, default_preset="cpu")
    add_config_options(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "benchmarl",
        help="train and validate BenchMARL's algorithms on the wildfire (resumable; the benchmarl extra)",
        description="Train every (algorithm, seed) run of BenchMARL's algorithms that is not finished, at the "
        "preset's budget in swarm steps with the DQN's evaluations and replay settings "
        "(experiments.benchmarl_runs), then validate its snapshots on the validation seeds through this "
        "package's validation (float64). Run the same command again after an interruption: an unfinished "
        "run trains again from its start.",
    )
    p.add_argument(
        "algorithms", nargs="+", choices=["mappo", "ippo", "qmix", "vdn"], metavar="ALGORITHM",
        help="mappo, ippo, qmix, vdn",
    )  # fmt: skip
    p.add_argument("--seeds", type=seeds_argument, default="0-2", help="training seeds (default 0-2)")
    p.add_argument("--snapshots", default="best,last", help="snapshots to validate (default best,last)")
    p.add_argument("--frames", type=_positive_count, help="another budget in swarm steps (smoke runs, under scratch/)")
    p.add_argument("--eval-every", type=_positive_count, help="another evaluation interval (smoke runs)")
    p.add_argument("--n-seeds", type=_positive_count, help="validate on the first N validation seeds only (smoke runs)")
    p.add_argument("--episode-steps", type=int, help="shorten the episodes (smoke runs only; default: the task's)")
    common(p, default_preset="cpu")
    p.set_defaults(func=cmd_benchmarl)

    p = sub.add_parser(
        "restamp",
        help="write again the digests of result files changed on purpose",
        description="Every finished training run and validation at or below each FOLDER gets the SHA-256 of the "
        "files its config.json vouches for (model files and logs; episodes.csv, with its episode count and mean). "
        "The commands that read results refuse a file that differs from its digest: restamp is for a maintainer "
        "who changed one knowingly.",
    )
    p.add_argument("folders", nargs="+", metavar="FOLDER", help="a run or validation folder, or a folder above some")
    p.set_defaults(func=cmd_restamp)

    p = sub.add_parser(
        "report",
        help="the results pages (results/REPORT.md) and the README's results block, from the tables",
        description="Compose results/REPORT.md (every table: over training seeds, beyond the thesis, then the "
        "quick preset's single runs) and the README's generated results block from the Markdown tables that "
        "compare and beyond wrote. Computes nothing and types no number; a file whose text is unchanged is "
        "not rewritten.",
    )
    p.add_argument("--readme", help="the README whose block to write (default: the repository's README.md)")
    p.add_argument("--no-readme", action="store_true", help="write results/REPORT.md only")
    common(p, preset=False)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "reproduce",
        help="check the committed validations (a stated sample, bit for bit), then every table and figure",
        description="Regenerate every table and figure from results/: the main tables (results/tables/), the "
        "tables over training seeds (results/tables/PRESET/), the studies beyond the thesis "
        "(results/tables/beyond/), the figures and the episode GIFs (thesis_figures/). First it flies "
        "a stated sample of the committed validations again and compares the rows bit for bit with "
        "their episodes.csv: 2 episodes (--sample) of every single-run model's folder, of every "
        "baseline's, and of one training seed's folder of each experiment trained on several seeds "
        f"(folders and episodes picked by a SHA-256 of the folder name). Time: {SAMPLED_TIME}. "
        "Nothing committed changes when the rows are equal; if an episode differs it still writes "
        "the tables and figures, then names the folders and seeds and exits with status 1.",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--retrain", action="store_true", help="train every experiment (seed 0) first, then validate it in full"
    )
    mode.add_argument(
        "--all",
        action="store_true",
        help=f"re-validate every episode of every committed validation folder, writing the CSVs ({FULL_TIME})",
    )
    p.add_argument(
        "--sample",
        type=_positive_count,
        default=2,
        metavar="K",
        help="episodes per folder of the sampled check (default 2; up to 25 cost a model about the same)",
    )
    p.add_argument(
        "--every-folder",
        action="store_true",
        help="check the sampled episodes of every committed validation folder, not one training seed per "
        "experiment (about 1 min of one core per wildfire model)",
    )
    p.add_argument(
        "--figures", default=paths.FIGURES.as_posix(), help="figures folder (default: the repository's thesis_figures/)"
    )
    p.add_argument("--no-gifs", action="store_true", help="leave the episode GIFs out (about 1 min of one core)")
    p.add_argument("--jobs", type=_positive_count, default=2, help="worker processes (default 2)")
    p.add_argument("--model-device", default="cpu", help="torch device for loading the models (default cpu)")
    p.add_argument(
        "--seeds",
        type=seeds_argument,
        help="validation seeds of what is validated in full for the first time (--retrain; default 10000-10099); "
        "the checks fly each folder's own seeds",
    )
    p.add_argument("--n-seeds", type=_positive_count, help="use only the first N seeds (smoke tests)")
    common(p)
    add_config_options(
        p, "retraining settings (with --retrain only: changed for every experiment, e.g. --total-swarm-steps)"
    )
    p.set_defaults(func=cmd_reproduce)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except paths.MissingResultsError as err:
        print(f"python -m experiments {args.command}: error: {err}", file=sys.stderr)
        return 2
    except storage.ResultError as err:  # one line that says the way out (experiments.storage)
        print(f"python -m experiments {args.command}: error: {err}", file=sys.stderr)
        return 1
