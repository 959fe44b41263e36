"""The committed validations: which folders and episodes to check, flying them again, comparing bit for bit.

A check flies a stated sample of a committed validation folder's episodes
again, from the policy its record names, and compares every column of every
row with the committed ``episodes.csv``; :func:`revalidate` flies all of them
and rewrites the CSV only when it is the same. The sample is chosen by a
SHA-256 of the folder name, so that it is the same every time and moves with
the folder (:func:`sample_seeds`, :func:`sample_folders`).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments import paths, storage
from experiments.config import TASKS
from experiments.jobs import Reporting, duration
from experiments.runs import BenchmarlRun, TrainedRun, parse_run

#: Sampled validation episodes per folder by default.
SAMPLE = 2
#: Fields of a validation record that :func:`~experiments.validate.run_validation` writes itself.
_RECORD_KEYS = {
    "command",
    "digests",
    "policy",
    "policy_details",
    "task",
    "n_drones",
    "env_params",
    "seeds",
    "episodes",
    "metric_mean",
    "wall_time_s",
    "coverage",
    "coverage_range_m",
    "package_version",
    "git_commit",
    "git_dirty",
    "versions",
    "machine",
    "written",
}


# -- the committed validations ------------------------------------------------------------------
def validation_folders(results: str | Path = paths.RESULTS, tasks: Sequence[str] = TASKS) -> list[Path]:
    """Every validation folder of ``tasks`` under ``results/validation/`` (``episodes.csv`` and ``config.json``)."""
    found = []
    for task in tasks:
        root = Path(results) / "validation" / task
        if root.is_dir():
            found += sorted(
                f for f in root.iterdir() if (f / "config.json").is_file() and (f / paths.EPISODES_CSV).is_file()
            )
    return found


def _digest(text: str) -> bytes:
    return hashlib.sha256(text.encode()).digest()


def sample_seeds(folder_name: str, seeds: Iterable[int], k: int = SAMPLE) -> list[int]:
    """The ``k`` seeds of ``seeds`` whose ``FOLDER_NAME/SEED`` has the smallest SHA-256, in increasing order.

    The same for the same folder name whatever the machine; other folders get other seeds.
    """
    if k < 1:
        raise ValueError(f"sample at least one episode, got k={k}")
    seeds = [int(s) for s in seeds]
    return sorted(sorted(seeds, key=lambda s: _digest(f"{folder_name}/{s}"))[:k])


def sample_folders(folders: Sequence[Path]) -> list[Path]:
    """The folders of the default check (module docstring): all but the runs of multi-seed presets, and one of those.

    Of the folders ``EXP__PRESET__seedS_SNAPSHOT`` of each task, experiment and
    preset it keeps the one whose name has the smallest SHA-256.
    """
    kept, groups = [], {}
    for folder in folders:
        run = parse_run(folder.name)
        if not isinstance(run, (TrainedRun, BenchmarlRun)):
            kept.append(folder)
        else:
            groups.setdefault((folder.parent.name, run.experiment, run.preset), []).append(folder)
    kept += [min(group, key=lambda f: _digest(f.name)) for group in groups.values()]
    return sorted(kept)


def label_of(folder: str | Path) -> str:
    """``TASK/POLICY`` of a validation folder."""
    folder = Path(folder)
    return f"{folder.parent.name}/{folder.name}"


def _model_file(recorded: str, results: Path | None) -> Path:
    """A model path as a record keeps it: absolute, or relative to the repository (or to ``results``' parent)."""
    path = Path(recorded)
    if path.is_absolute():
        return paths.require(path, "model file")
    candidates = ([results.parent / path] if results is not None else []) + [paths.REPOSITORY / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return paths.require(candidates[-1], "model file")


def policy_from_record(record: dict[str, Any], results: str | Path | None = None) -> Any:
    """The policy a validation's ``config.json`` describes: the model file it names, or the baseline."""
    from experiments.lockstep import HeuristicLockstep, ModelPolicy, RandomPolicy, load_model

    details = record.get("policy_details") or {}
    kind = details.get("kind")
    if kind == "model":
        model = _model_file(details["model"], Path(results) if results is not None else None)
        return ModelPolicy(
            load_model(model),
            record["policy"],
            chunk_rows=int(details.get("chunk_rows", 50)),
            source=paths.for_record(model),
        )
    if kind == "benchmarl":  # a BenchMARL run's snapshot (the benchmarl extra)
        from experiments.benchmarl_runs import benchmarl_policy
        from experiments.runs import BenchmarlRun

        model = _model_file(details["model"], Path(results) if results is not None else None)
        run = parse_run(record["policy"])
        if not isinstance(run, BenchmarlRun):
            raise ValueError(f"{record.get('policy')!r} is no BenchMARL run's name")
        return benchmarl_policy(run, folder=model.parent)
    if kind == "random":
        return RandomPolicy(int(details.get("seed", 0)))
    if kind == "heuristic":
        kwargs = {k: details[k] for k in ("orbit_radius_m", "gain", "search_bank_fraction") if k in details}
        camera = (record.get("env_params") or {}).get("camera_max_range_m")
        if camera is not None:  # a controller built for a reduced camera (experiments.beyond.baseline_policy)
            from surveillance_env.aircraft import AircraftParams

            kwargs["aircraft"] = AircraftParams(camera_max_range_m=float(camera))
        return HeuristicLockstep(**kwargs)
    raise ValueError(f"{record.get('policy')!r}: no policy of kind {kind!r} can be flown again")


def read_committed(folder: str | Path) -> tuple[dict[str, Any], Any]:
    """A validation folder's record and episodes."""
    from experiments.validate import read_episodes

    folder = Path(folder)
    return storage.read_record(folder, required=True), read_episodes(folder / paths.EPISODES_CSV)


def fly_again(
    record: dict[str, Any],
    seeds: Sequence[int],
    results: str | Path | None = None,
    report: bool = False,
    label: str = "",
    policy: Any = None,
    steps: int | None = None,
) -> Any:
    """The rows of ``seeds`` as the policy, task and environment of ``record`` fly them now (one torch thread).

    ``policy`` (default :func:`policy_from_record`) is the policy to fly; ``report``: progress lines
    (``steps``: the episodes' length, for them).
    """
    import torch as th

    from experiments.validate import validate_policy

    th.set_num_threads(1)  # as validation runs (part of its fixed conditions)
    if policy is None:
        policy = policy_from_record(record, results)
    if report:
        policy = Reporting(policy, label or record.get("policy", "?"), len(seeds), steps=steps)
    return validate_policy(
        policy,
        record["task"],
        seeds,
        record.get("n_drones", 2),
        record.get("env_params") or {},
        progress=False,
        coverage=record.get("coverage", False),
        coverage_range_m=record.get("coverage_range_m"),
    )


def _same(a: Any, b: Any) -> bool:
    try:
        fa, fb = float(a), float(b)
    except (TypeError, ValueError):
        return a == b
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


def compare_rows(again: Any, stored: Any) -> tuple[list[int], list[str]]:
    """The seeds of ``again`` whose rows differ from ``stored``'s in any bit, and what differs first in each."""
    a, s = again.set_index("seed"), stored.set_index("seed")
    if list(a.columns) != list(s.columns):
        why = f"columns {list(a.columns)} now, {list(s.columns)} committed"
        return [int(x) for x in a.index], [why]
    differing, details = [], []
    for seed in a.index:
        if seed not in s.index:
            differing.append(int(seed))
            details.append(f"seed {seed}: not in the committed CSV")
            continue
        cols = [c for c in a.columns if not _same(a.at[seed, c], s.at[seed, c])]
        if cols:
            differing.append(int(seed))
            c = cols[0]
            details.append(
                f"seed {seed}: {c} {a.at[seed, c]!r} now, {s.at[seed, c]!r} committed ({len(cols)} column(s))"
            )
    return differing, details


@dataclass(frozen=True)
class Check:
    """The outcome of flying some episodes of a committed validation again (:func:`check_committed`)."""

    folder: str
    seeds: tuple[int, ...]
    differing: tuple[int, ...]
    details: tuple[str, ...] = ()
    wall_s: float = 0.0
    flown_with: str = ""  # the folder whose flight checked this one (revalidate_together), if not its own

    @property
    def ok(self) -> bool:
        return not self.differing

    @property
    def label(self) -> str:
        return label_of(self.folder)

    def line(self) -> str:
        n = len(self.seeds)
        if self.ok:
            return f"{self.label}: {n} sampled episode(s) equal the committed rows ({duration(self.wall_s)})"
        return (
            f"{self.label}: {len(self.differing)} of {n} sampled episode(s) DIFFER from the committed rows "
            f"({'; '.join(self.details)}) ({duration(self.wall_s)})"
        )


def check_committed(
    folder: str | Path,
    seeds: Sequence[int] | None = None,
    sample: int = SAMPLE,
    results: str | Path | None = None,
    report: bool = False,
) -> Check:
    """Fly episodes of a committed validation folder again and compare their rows bit for bit with its CSV.

    Parameters
    ----------
    folder : path
        ``results/validation/TASK/POLICY`` (``episodes.csv`` and ``config.json``).
    seeds : sequence of int, optional
        Which episodes (default: :func:`sample_seeds` of the folder's name, ``sample`` of them).
    sample : int
    results : path, optional
        The results folder, where a model path of the record is looked up first.
    report : bool
        Progress lines for long flights (:data:`REPORT_EVERY_S`).
    """
    folder = Path(folder)
    t0 = time.perf_counter()
    record, stored = read_committed(folder)
    if seeds is None:
        seeds = sample_seeds(folder.name, stored["seed"], sample)
    seeds = [int(s) for s in seeds]
    again = fly_again(record, seeds, results, report, label_of(folder), steps=_steps_of(stored))
    differing, details = compare_rows(again, stored)
    return Check(folder.as_posix(), tuple(seeds), tuple(differing), tuple(details), time.perf_counter() - t0)


def revalidate(folder: str | Path, results: str | Path | None = None, report: bool = True) -> Check:
    """Validate a committed folder again on all its seeds, write it (:func:`~experiments.validate.write_validation`).

    Its ``config.json`` is kept where the rows come out the same; returns which rows changed.
    """
    return revalidate_together([folder], results, report)[0]


def revalidate_together(
    folders: Sequence[str | Path], results: str | Path | None = None, report: bool = True
) -> list[Check]:
    """:func:`revalidate` for folders that fly the same episodes (one group of :func:`same_flights`), flown once.

    The first folder's policy flies its seeds; every folder's rows are compared with that flight
    and written with its own policy's description. Returns one :class:`Check` per folder.
    """
    from experiments.validate import write_validation

    folders = [Path(f) for f in folders]
    t0 = time.perf_counter()
    record, stored = read_committed(folders[0])
    seeds = [int(s) for s in stored["seed"]]
    policy = policy_from_record(record, results)
    again = fly_again(record, seeds, results, report, label_of(folders[0]), policy, _steps_of(stored))
    flown, checks = time.perf_counter() - t0, []
    for k, folder in enumerate(folders):
        t1 = time.perf_counter()
        if k:
            record, stored = read_committed(folder)
            if [int(s) for s in stored["seed"]] != seeds:
                raise ValueError(f"{folder} holds other seeds than {folders[0]}: it flies other episodes")
            policy = policy_from_record(record, results)
        differing, details = compare_rows(again, stored)
        extra = {k: v for k, v in record.items() if k not in _RECORD_KEYS}
        if record.get("coverage"):
            extra.update(coverage=True, coverage_range_m=record.get("coverage_range_m"))
        env_params = record.get("env_params") or {}
        write_validation(again, folder, policy, record["task"], record.get("n_drones", 2), env_params, flown, extra)
        wall = flown + time.perf_counter() - t1 if k == 0 else time.perf_counter() - t1
        with_ = label_of(folders[0]) if k else ""
        checks.append(Check(folder.as_posix(), tuple(seeds), tuple(differing), tuple(details), wall, with_))
    return checks


def same_flights(folders: Sequence[str | Path], results: str | Path | None = None) -> list[list[Path]]:
    """``folders`` in groups that fly the same episodes, in their order: one flight checks a whole group.

    Two snapshots of one training run (``_best`` and ``_last``) fly the same episodes where their
    records ask for the same task, swarm, environment, seeds and coverage and their networks hold the
    same weights (the best snapshot was the last), since a policy's actions are a function of its
    weights. Only folders whose committed episodes are byte for byte the same are loaded to compare
    their weights; every other folder is a group of its own.
    """
    order = {folder: k for k, folder in enumerate(map(Path, folders))}
    groups: dict[Any, list[Path]] = {}
    for folder in order:
        groups.setdefault(_flight_key(folder) or folder, []).append(folder)
    out: list[list[Path]] = []
    for members in groups.values():
        if len(members) == 1:
            out.append(members)
            continue
        by_weights: dict[str, list[Path]] = {}
        for folder in members:
            by_weights.setdefault(
                policy_fingerprint(policy_from_record(storage.read_record(folder), results)), []
            ).append(folder)
        out.extend(by_weights.values())
    return sorted(out, key=lambda group: order[group[0]])


def _flight_key(folder: Path) -> tuple | None:
    """What a snapshot's episodes are asked for (None: not a snapshot, or an unreadable record)."""
    run = parse_run(folder.name)
    snapshot = getattr(run, "snapshot", None)
    if snapshot is None or not folder.name.endswith(f"_{snapshot}"):
        return None
    try:
        record = storage.read_record(folder)
    except storage.ResultError:
        return None
    digest = (record.get("digests") or {}).get(paths.EPISODES_CSV) if record else None
    if digest is None:
        return None
    return (
        folder.parent.as_posix(),
        folder.name[: -len(snapshot) - 1],
        record.get("task"),
        record.get("n_drones", 2),
        json.dumps(record.get("env_params") or {}, sort_keys=True),
        bool(record.get("coverage")),
        record.get("coverage_range_m"),
        record.get("seeds"),
        record.get("episodes"),
        digest,
    )


def policy_fingerprint(policy: Any) -> str:
    """A SHA-256 of what a model's lockstep policy acts on: its kind, its batching and its float64 network's
    weights (names, types, shapes and bytes). Two policies of one fingerprint give the same actions."""
    import torch as th

    h = hashlib.sha256()
    for attr in ("chunk_rows", "chunk_swarms", "n_drones", "recurrent"):
        h.update(f"{attr}={getattr(policy, attr, None)!r};".encode())
    h.update(f"{type(policy).__qualname__};{type(policy.net).__qualname__};{policy.certificate is None};".encode())
    for name, value in policy.net.state_dict().items():
        if isinstance(value, th.Tensor):
            h.update(f"{name}:{value.dtype}:{tuple(value.shape)};".encode())
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
        else:  # a module's other state (a TensorDict module keeps shapes)
            h.update(f"{name}={value!r};".encode())
    return h.hexdigest()


def _steps_of(stored: Any) -> int | None:
    return int(stored["steps"].iloc[0]) if "steps" in stored and len(stored) else None


def _check_cost(folder: Path, k: int | None) -> float:
    """Seconds one job on ``folder`` takes, from its recorded wall time (a recurrent model's batches cost as 50 rows)."""
    try:
        record = storage.read_record(folder)
        wall, episodes, n = float(record["wall_time_s"]), int(record["episodes"]), int(record.get("n_drones", 2))
    except (storage.ResultError, KeyError, ValueError, TypeError):
        return 60.0
    if k is None or k >= episodes:
        return wall
    details = record.get("policy_details") or {}
    if details.get("kind") == "model" and details.get("algorithm") == "drqn":  # padded float64 batches
        chunk = int(details.get("chunk_rows", 50))
        return wall * math.ceil(k * n / chunk) / math.ceil(episodes * n / chunk)
    return wall * k / episodes


#: The commands whose folders hold tables (their records vouch for the table files).
TABLE_COMMANDS = ("compare", "beyond")


def restamp(path: str | Path) -> list[tuple[Path, bool]]:
    """Write again the digests of every finished training run and validation at or below ``path``.

    For a maintainer who changed a result file on purpose (or for records
    written before they held digests): each record gets the SHA-256 of the
    files it vouches for (:func:`experiments.train.vouched_files`, a
    validation's ``episodes.csv``, whose ``episodes`` and ``metric_mean`` are
    read again too, a tables folder's CSV and Markdown files). Returns ``(folder, changed)`` per folder; a record that
    already holds the same digests is not rewritten. Each folder is stamped
    under its lock (:class:`experiments.storage.RunLock`).
    """
    from experiments.provenance import write_config
    from experiments.train import vouched_files
    from experiments.validate import read_episodes

    path = Path(path)
    paths.require(path, "folder")
    records = (
        [path / storage.CONFIG_NAME]
        if (path / storage.CONFIG_NAME).is_file()
        else sorted(path.rglob(storage.CONFIG_NAME))
    )
    done = []
    for config in records:
        folder = config.parent
        if folder.name.endswith(paths.PARTIAL_SUFFIX):
            continue
        record = storage.read_record(folder, required=True)
        if record.get("command") == "validate" and (folder / paths.EPISODES_CSV).is_file():
            df = read_episodes(folder / paths.EPISODES_CSV, verify=False)
            new = {**record, "episodes": len(df), "metric_mean": float(df["metric"].mean())}
            new = storage.stamp(new, folder, [paths.EPISODES_CSV])
        elif record.get("command") == "train" and record.get("status") == "finished":
            new = storage.stamp(record, folder, vouched_files(folder))
        elif record.get("command") in TABLE_COMMANDS:
            new = storage.stamp(record, folder, [f.name for f in folder.iterdir() if f.suffix in (".csv", ".md")])
        else:
            continue  # figures and unfinished runs vouch for no file
        changed = new != record
        if changed:
            with storage.RunLock(folder, "restamp"):
                write_config(folder, new)
        done.append((folder, changed))
    return done


__all__ = [
    "restamp",
    "SAMPLE",
    "Check",
    "check_committed",
    "compare_rows",
    "fly_again",
    "label_of",
    "policy_fingerprint",
    "policy_from_record",
    "read_committed",
    "revalidate",
    "revalidate_together",
    "same_flights",
    "sample_folders",
    "sample_seeds",
    "validation_folders",
]
