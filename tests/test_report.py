"""The generated report: REPORT.md and the README's block come from the tables, and only from them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from experiments import report
from experiments.cli import main

REPO = Path(__file__).resolve().parents[1]


def test_the_committed_readme_block_is_what_report_writes():
    text = (REPO / "README.md").read_text()
    block = text.split(report.BEGIN, 1)[1].split(report.END, 1)[0].strip()
    assert block == report.readme_block(REPO / "results").strip(), (
        "the README's results block differs from the tables: run python -m experiments report"
    )
    assert (REPO / "results" / report.REPORT_NAME).read_text() == report.build_report(REPO / "results")


def _copy_tables(tmp_path: Path) -> Path:
    results = tmp_path / "results"
    shutil.copytree(REPO / "results" / "tables", results / "tables")
    return results


def test_report_quotes_the_tables_and_rewrites_nothing_when_they_are_unchanged(tmp_path, capsys):
    results = _copy_tables(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{report.BEGIN}\nstale\n{report.END}\n\ntail\n")
    assert main(["report", "--results", str(results), "--readme", str(readme)]) == 0
    assert "wrote" in capsys.readouterr().out
    text = readme.read_text()
    assert text.startswith("# title\n\n") and text.endswith(f"{report.END}\n\ntail\n") and "stale" not in text
    stamps = {p: p.stat().st_mtime_ns for p in (readme, results / "REPORT.md")}
    assert main(["report", "--results", str(results), "--readme", str(readme)]) == 0
    assert "report unchanged" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps

    # a number that changes in a table changes the block, and the order of the report's sections holds
    table = results / "tables" / "cpu" / "table_7_1.md"
    line = next(x for x in table.read_text().splitlines() if x.startswith("| DQN, independent reward | best |"))
    changed = line.replace("| 5 |", "| 6 |", 1)
    table.write_text(table.read_text().replace(line, changed))
    block = report.readme_block(results).split("**DRQN vs DQN")[0]  # Table 7.1's part
    assert "| DQN, independent reward | best | 6 | -1785 [-1868, -1756] |" in block
    assert "| DQN, independent reward | best | 5 |" not in block
    full = report.build_report(results)
    order = [full.index(h) for h in ("## Over training seeds", "## Beyond the thesis", "## Single runs (quick preset)")]
    assert order == sorted(order)


def test_report_errors_name_what_is_missing(tmp_path, capsys):
    results = tmp_path / "results"
    results.mkdir()
    assert main(["report", "--results", str(results), "--no-readme"]) == 2
    assert "no tables under" in capsys.readouterr().err
    results = _copy_tables(tmp_path / "other")
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    assert main(["report", "--results", str(results), "--readme", str(readme)]) == 2
    assert "must hold one" in capsys.readouterr().err
    with pytest.raises(report.ReportError, match="no summary table"):
        report._summary_rows("# title\n\nno table\n", Path("x.md"))
