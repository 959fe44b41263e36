"""Does a lower final epsilon remove the late collapse of the wildfire's greedy evaluations? Measured.

The cpu preset's team-reward runs end below the hand-written controller: their
greedy evaluations swing by 1000-2000 late in training and every team run's last
network validates below it. This script compares, on the same training seeds
and for both rewards, the preset's runs (epsilon 1 -> 0.1 at 35 % of the run)
with runs that differ only in the final epsilon (0.02), kept in
``results/tuning/wildfire_final_eps_0.02/`` (trained with
``python -m experiments sweep wildfire_dqn_team wildfire_dqn_independent --seeds 0-2 --preset cpu
--snapshots best,last --exploration-final-eps 0.02``). Per run: the validation of its last
and its selected network on the 100 validation seeds, its best greedy evaluation, and the
mean of its last three (the end of training, where the collapse is). Per reward and schedule,
the IQM over seeds; per reward, the seed-level test of the last networks (0.02 vs 0.1).

Run from the repository root (it reads CSVs only, a few seconds)::

    python benchmarks/wildfire_collapse.py          # writes its section of results/tuning.md
    python benchmarks/wildfire_collapse.py --print  # prints only
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import ROOT, study_main  # noqa: E402

sys.path.insert(0, str(ROOT))
from experiments.evidence import compare  # noqa: E402
from experiments.evidence import fmt_p as _p  # noqa: E402
from experiments.runs import BaselineRun, TrainedRun  # noqa: E402
from experiments.stats import bootstrap_ci, iqm  # noqa: E402
from experiments.validate import read_episodes  # noqa: E402

PRESET = "cpu"
SEEDS = (0, 1, 2)
EXPERIMENTS = {"wildfire_dqn_independent": "independent", "wildfire_dqn_team": "team"}
VARIANT = "wildfire_final_eps_0.02"
SCHEDULES = {"0.1 (preset)": None, "0.02": VARIANT}
LATE = 3  # evaluations at the end of training


def _root(results: Path, variant: str | None) -> Path:
    return results if variant is None else results / "tuning" / variant


def runs(results: Path) -> pd.DataFrame:
    """One row per reward, schedule and training seed found (a seed not yet trained is left out)."""
    rows = []
    for experiment, reward in EXPERIMENTS.items():
        for schedule, variant in SCHEDULES.items():
            root = _root(results, variant)
            for seed in SEEDS:
                run = TrainedRun(experiment, PRESET, seed, "last")
                evaluations = run.training_dir(root) / "evaluations.csv"
                csvs = {s: run.with_snapshot(s).episodes_csv(root) for s in ("best", "last")}
                if not evaluations.is_file() or not all(c.is_file() for c in csvs.values()):
                    continue
                ev = pd.read_csv(evaluations)
                values = {s: float(read_episodes(c)["metric"].mean()) for s, c in csvs.items()}
                rows.append({
                    "reward": reward, "final_eps": schedule, "seed": seed, "last": values["last"],
                    "best": values["best"], "best_evaluation": float(ev.mean_metric.max()),
                    "late_evaluations": float(ev.mean_metric.iloc[-LATE:].mean()),
                    "evaluations": " ".join(f"{v:.0f}" for v in ev.mean_metric),
                })  # fmt: skip
    return pd.DataFrame(rows)


def _iqm_ci(values: np.ndarray) -> str:
    if len(values) < 2:
        return f"{values[0]:.0f}" if len(values) else "-"
    low, high = bootstrap_ci(values)
    return f"{iqm(values):.0f} [{low:.0f}, {high:.0f}]"


def study(results: Path) -> list[str]:
    df = runs(results)
    controller = float(read_episodes(BaselineRun("heuristic").episodes_csv("wildfire", results))["metric"].mean())
    lines = [
        "### A lower final epsilon against the late collapse (generated)",
        "",
        f"Written by `benchmarks/wildfire_collapse.py`: the {PRESET} preset's wildfire runs of training seeds "
        f"{', '.join(map(str, SEEDS))} beside runs of the same seeds that differ only in the final epsilon "
        f"(0.02 instead of 0.1, reached at the same 35 % of the run; `results/tuning/{VARIANT}/`). `last` and "
        "`best`: the validation of the last and of the selected network on the 100 validation seeds; "
        f"`late evaluations`: the mean of the last {LATE} greedy evaluations (10 held-out seeds each), where the "
        f"collapse shows. The hand-written controller validates at {controller:.0f}.",
        "",
        "| reward | final epsilon | seeds | last, IQM [95 % CI] | last below the controller | best, IQM | "
        "late evaluations, IQM |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    if df.empty:
        return [*lines, "", "No runs yet."]
    for (reward, schedule), g in df.groupby(["reward", "final_eps"], sort=False):
        below = int((g["last"] < controller).sum())
        lines.append(
            f"| {reward} | {schedule} | {len(g)} | {_iqm_ci(g['last'].to_numpy())} | {below} of {len(g)} | "
            f"{iqm(g['best'].to_numpy()):.0f} | {iqm(g['late_evaluations'].to_numpy()):.0f} |"
        )
    lines += ["", "Per run (evaluations every 48k swarm steps):", ""]
    lines += ["| reward | final epsilon | seed | evaluations | last | best |", "|---|---|---:|---|---:|---:|"]
    for _, r in df.iterrows():
        lines.append(f"| {r.reward} | {r.final_eps} | {r.seed} | {r.evaluations} | {r['last']:.0f} | {r.best:.0f} |")
    lines += ["", "Last networks, final epsilon 0.02 vs 0.1, over the seeds both have:", ""]
    verdicts = {}
    for reward in EXPERIMENTS.values():
        g = df[df.reward == reward]
        new = g[g.final_eps == "0.02"].set_index("seed")["last"]
        old = g[g.final_eps == "0.1 (preset)"].set_index("seed")["last"]
        seeds = sorted(set(new.index) & set(old.index))
        c = compare(new.loc[seeds].to_numpy(), old.loc[seeds].to_numpy())
        verdicts[reward] = c["verdict"]
        lines.append(
            f"- {reward} reward, {len(seeds)} seeds: P(0.02 > 0.1) = {c['p_improvement']:.2f} "
            f"[{c['p_improvement_low']:.2f}, {c['p_improvement_high']:.2f}], per-seed Welch p = {_p(c['seed_p'])}: "
            f"{c['verdict']}."
        )
    if any(v == "not yet measured" for v in verdicts.values()):
        outcome = "not yet measured on both, so the preset keeps 0.1."
    elif all(v == "better" for v in verdicts.values()):
        outcome = "it does."
    else:
        outcome = "it does not, so the preset keeps 0.1."
    lines += ["", "The preset changes only if the lower final epsilon helps both rewards: " + outcome]
    return lines


def main(argv: list[str] | None = None) -> int:
    return study_main("wildfire_collapse", __doc__, study, argv)


if __name__ == "__main__":
    raise SystemExit(main())
