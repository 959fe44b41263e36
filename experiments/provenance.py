"""What made a result: the ``config.json`` written next to every run's outputs.

Each command writes, beside what it produced, a JSON record of its settings,
its seed, the package version, the git commit of the source tree, whether the
tree had uncommitted changes, the versions of the main libraries and the
processor it ran on (CleanRL keeps much the same next to its runs). The
commit is read from the ``.git`` folder directly, so no ``git`` program is
needed; it is ``None`` outside a repository. ``git_dirty`` comes from ``git status --porcelain``: True when a
tracked file is modified or an untracked file is not ignored, outside the
output folders ``results/`` and ``thesis_figures/`` (a run's own outputs do not
make its code dirty); ``None`` without a repository or a ``git`` program.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from experiments.storage import CONFIG_NAME, DIGESTS_KEY, digests_of, read_record, write_text


def package_version() -> str:
    """Version of this package (the one ``setup.py`` reads)."""
    from surveillance_env import __version__

    return __version__


def _git_dir(start: Path) -> Path | None:
    for folder in (start, *start.parents):
        candidate = folder / ".git"
        if candidate.is_dir():
            return candidate
        if candidate.is_file():  # a worktree or submodule: "gitdir: <path>"
            text = candidate.read_text().strip()
            if text.startswith("gitdir:"):
                target = Path(text.split(":", 1)[1].strip())
                return target if target.is_absolute() else (folder / target).resolve()
    return None


def git_commit(start: str | Path | None = None) -> str | None:
    """The commit checked out in the repository holding ``start`` (default: this package), or None."""
    git = _git_dir(Path(start or Path(__file__).parent).resolve())
    if git is None:
        return None
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head or None  # detached HEAD
        ref = head.split(":", 1)[1].strip()
        common = git
        if (git / "commondir").is_file():  # linked worktrees keep refs in the main .git
            common = (git / (git / "commondir").read_text().strip()).resolve()
        for base in (git, common):
            loose = base / ref
            if loose.is_file():
                return loose.read_text().strip() or None
        for base in (git, common):
            packed = base / "packed-refs"
            if packed.is_file():
                for line in packed.read_text().splitlines():
                    parts = line.split()
                    if len(parts) == 2 and parts[1] == ref:
                        return parts[0]
    except OSError:
        return None
    return None  # a branch without commits yet


#: Folders of a repository whose changes do not count as uncommitted code (the commands write there).
OUTPUT_FOLDERS = ("results", "thesis_figures")


def git_dirty(start: str | Path | None = None) -> bool | None:
    """Whether the repository holding ``start`` (default: this package) has uncommitted changes (module docstring)."""
    folder = Path(start or Path(__file__).parent).resolve()
    if _git_dir(folder) is None:
        return None
    # ":(top)": pathspecs from the top of the working tree, wherever ``start`` is in it
    pathspec = [":(top)", *(f":(top,exclude){name}" for name in OUTPUT_FOLDERS)]
    try:
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", *pathspec],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(status.stdout.strip())


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for module in ("numpy", "scipy", "torch", "stable_baselines3", "gymnasium", "pettingzoo", "landlab"):
        mod = sys.modules.get(module)
        if mod is not None:
            versions[module] = getattr(mod, "__version__", "?")
    return versions


def machine_info(cpuinfo: str | Path = "/proc/cpuinfo") -> dict[str, Any]:
    """The processor a run ran on (its name, CPU count and instruction-set level), so that timings can be compared.

    Wall times are only comparable between runs on the same kind of processor: the
    name comes from ``cpuinfo`` (``/proc/cpuinfo`` on Linux; ``platform.processor()`` where it is missing).
    ``simd`` is the widest vector extension the processor reports (``avx512_bf16``,
    ``avx512f``, ``avx2`` or ``other``); float32 kernels, and bf16's speed, depend on it.
    """
    name, flags = "", set()
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and not name:
                name = value.strip()
            elif key == "flags" and not flags:
                flags = set(value.split())
            if name and flags:
                break
    except OSError:
        pass
    simd = next((f for f in ("avx512_bf16", "avx512f", "avx2") if f in flags), "other" if flags else None)
    return {
        "processor": name or platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "simd": simd,
        "system": platform.system(),
    }


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return value.as_posix()
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    return value


def run_record(command: str, **fields: Any) -> dict[str, Any]:
    """The provenance of one run: ``command``, ``fields`` and where the code came from."""
    return {
        "command": command,
        **_jsonable(fields),
        "package_version": package_version(),
        "git_commit": git_commit(),
        "git_dirty": git_dirty(),
        "versions": library_versions(),
        "machine": machine_info(),
        "written": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def digests(files: Any) -> dict[str, str | None]:
    """SHA-256 of each file's bytes (None for a missing file), to tell later whether a command changed them."""
    import hashlib

    out: dict[str, str | None] = {}
    for f in files:
        f = Path(f)
        out[f.as_posix()] = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
    return out


def write_config(
    folder: str | Path,
    record: dict[str, Any],
    outputs_before: dict[str, str | None] | None = None,
    vouches: Any = None,
) -> Path:
    """Write ``record`` as ``folder/config.json``; returns the path.

    With ``outputs_before`` (:func:`digests` of the command's output files
    taken before it wrote them), an existing ``config.json`` is kept when
    every output came out byte for byte as it was: the record then still
    names the commit and time that made those outputs, and a command that
    changed nothing leaves ``git status`` clean.

    ``vouches`` names files of ``folder`` (POSIX names relative to it) that
    this command wrote: the record holds their SHA-256 under ``digests``,
    beside the digests the folder's record already held for its other files
    (a command that writes some tables of a folder keeps vouching for the
    rest, which :func:`experiments.storage.verify_file` then still checks).
    A record kept by the rule above is rewritten when its digests differ.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CONFIG_NAME
    old = read_record(folder) if path.is_file() else {}
    if vouches is not None:
        kept = {n: d for n, d in old.get(DIGESTS_KEY, {}).items() if (folder / n).is_file()}
        record = {**record, DIGESTS_KEY: dict(sorted({**kept, **digests_of(folder, vouches)}.items()))}
    unchanged = outputs_before is not None and path.is_file() and digests(outputs_before) == outputs_before
    if unchanged and (vouches is None or old.get(DIGESTS_KEY) == record[DIGESTS_KEY]):
        return path
    return write_text(path, json.dumps(_jsonable(record), indent=2, sort_keys=False) + "\n")


def figures_record(
    folder: str | Path, preset: str, names: list[str], presets: dict[str, str] | None = None
) -> dict[str, Any]:
    """The record of a figures folder after drawing ``names`` with ``preset``.

    ``figures`` lists what this command drew; ``drawn`` keeps, for every figure
    of the folder that a figures command has drawn, the preset, commit and time
    that made it, so that redrawing some figures (``figures --only 7.4``) does
    not lose what made the others. ``presets`` names the figures drawn from
    another preset than ``preset`` (the figures over training seeds).
    """
    record = run_record("figures", preset=preset, figures=list(names))
    old = read_record(folder)
    drawn: dict[str, Any] = dict(old.get("drawn", {}))
    if not drawn and old.get("command") == "figures":  # a record from before ``drawn``
        made = {key: old.get(key) for key in ("preset", "git_commit", "git_dirty", "written")}
        drawn = {name: made for name in old.get("figures", [])}
    for name in names:
        drawn[name] = {key: record[key] for key in ("preset", "git_commit", "git_dirty", "written")}
        drawn[name]["preset"] = (presets or {}).get(name, preset)
    record["drawn"] = dict(sorted(drawn.items()))
    return record


__all__ = [
    "CONFIG_NAME",
    "figures_record",
    "OUTPUT_FOLDERS",
    "git_commit",
    "digests",
    "git_dirty",
    "machine_info",
    "package_version",
    "run_record",
    "write_config",
]
