"""Write one section of results/benchmarks.md between its own markers, keeping the others."""

from __future__ import annotations

import platform
import subprocess
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "results" / "benchmarks.md"
HEADER = "# Benchmarks\n\nEach section is written by the script named in it; rerun that script to refresh it.\n"


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout
        return out.stdout.strip() + ("+uncommitted" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_name(info: str | None = None) -> str:
    """The CPU's model name, family and model, and its widest vector instructions, from ``/proc/cpuinfo``.

    E.g. ``AMD EPYC (family 26, model 2; AVX-512, BF16)``: the family and model tell apart CPUs
    that share a model name (two AMD EPYC generations time these kernels differently). ``info``
    is the text of ``/proc/cpuinfo`` (read when None).
    """
    if info is None:
        try:
            info = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.processor() or platform.machine()
    fields: dict[str, str] = {}
    for line in info.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if fields:
                break  # the first processor's block is enough
            continue
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name", "")
    flags = set(fields.get("flags", "").split())
    vector = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    if "avx512_bf16" in flags:
        vector += ", BF16"
    family = f"family {fields['cpu family']}, model {fields.get('model', '?')}; " if "cpu family" in fields else ""
    return f"{name or platform.machine()} ({family}{vector})"


def machine() -> str:
    import os

    return f"{cpu_name()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


class OtherProcesses:
    """The CPU that other processes used while a benchmark ran, from ``/proc/stat`` (Linux).

    The load average lags by minutes and counts stopped or waiting work; this
    counts the cores' busy time over the run minus this process's own::

        with OtherProcesses() as other:
            ...
        other.text()  # e.g. "other processes used 0.03 of 2 cores"
    """

    def __enter__(self) -> OtherProcesses:
        self.start = self._busy(), self._own()
        return self

    def __exit__(self, *exc: object) -> None:
        self.end = self._busy(), self._own()

    @staticmethod
    def _busy() -> tuple[float, float] | None:
        import os

        try:
            fields = [float(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
        except (OSError, ValueError):
            return None
        tick = os.sysconf("SC_CLK_TCK")
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)
        return (sum(fields[:8]) - idle) / tick, sum(fields[:8]) / tick

    @staticmethod
    def _own() -> float:
        import os

        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def cores(self) -> float | None:
        """Cores' worth of CPU the other processes used on average (None where it cannot be read)."""
        (b0, own0), (b1, own1) = self.start, self.end
        if b0 is None or b1 is None:
            return None
        import os

        wall = (b1[1] - b0[1]) / (os.cpu_count() or 1)
        return max(0.0, (b1[0] - b0[0]) - (own1 - own0)) / wall if wall > 0 else None

    def text(self) -> str:
        import os

        cores = self.cores()
        if cores is None:
            return "the CPU used by other processes could not be read"
        return f"other processes used {cores:.2f} of {os.cpu_count()} cores on average during the run"


def write_section(name: str, body: str, report: Path = REPORT) -> Path:
    """Write ``body`` as section ``name`` of ``report`` (default results/benchmarks.md), keeping the others."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    text = report.read_text() if report.exists() else HEADER
    block = f"{start}\n{body.rstrip()}\n{end}"
    if start in text and end in text:
        before = text[: text.index(start)]
        after = text[text.index(end) + len(end) :]
        text = before + block + after
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(text)
    return report


def publish(name: str, lines: list[str], write: bool, report: Path = REPORT) -> None:
    """Print a benchmark's Markdown and, unless told not to, write it as section ``name`` of ``report``."""
    body = "\n".join(lines)
    print(body)
    if write:
        print(f"wrote {write_section(name, body, report)}")


def study_main(name: str, doc: str, study: Callable[[Path], list[str]], argv: list[str] | None = None) -> int:
    """The command line of a study script: writes ``study(results)`` as section ``name`` of results/tuning.md."""
    import argparse

    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--print", action="store_true", help="print the section without writing it")
    parser.add_argument("--results", type=Path, default=ROOT / "results")
    args = parser.parse_args(argv)
    publish(name, study(args.results), not args.print, ROOT / "results" / "tuning.md")
    return 0
