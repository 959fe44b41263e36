"""The generated report: REPORT.md and the README's block come from the tables, and only from them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from experiments import report
from experiments.cli import main
from experiments.committed import restamp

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

    # a number that changes in a table (on purpose: restamped) changes the block, and the order of the
    # report's sections holds
    table = results / "tables" / "cpu" / "table_7_1.md"
    line = next(x for x in table.read_text().splitlines() if x.startswith("| DQN, independent reward | best |"))
    changed = line.replace("| 5 |", "| 6 |", 1)
    table.write_text(table.read_text().replace(line, changed))
    restamp(table.parent)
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


def test_report_refuses_a_table_changed_behind_its_record_and_writes_nothing(tmp_path, capsys):
    results = _copy_tables(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{report.BEGIN}\nstale\n{report.END}\n")
    assert main(["report", "--results", str(results), "--readme", str(readme)]) == 0
    before = {p: p.read_bytes() for p in (readme, results / "REPORT.md")}
    capsys.readouterr()

    table = results / "tables" / "beyond" / "qmix.md"
    text = table.read_text()
    row = next(x for x in text.splitlines() if x.startswith("| ") and "[" in x)
    table.write_text(text.replace(row, row.replace("[", "[1", 1)))
    assert main(["report", "--results", str(results), "--readme", str(readme)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "qmix.md has changed" in err and "restamp" in err
    assert {p: p.read_bytes() for p in before} == before

    # a table the folder's record does not vouch for is refused too, as is a folder without a record
    (results / "tables" / "beyond" / "config.json").unlink()
    assert main(["report", "--results", str(results), "--no-readme"]) == 1
    assert "config.json" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in before} == before


def test_compare_keeps_vouching_for_the_tables_it_did_not_write(tmp_path):
    from experiments import storage
    from experiments.provenance import write_config

    folder = tmp_path / "tables"
    folder.mkdir()
    (folder / "a.md").write_text("a\n")
    (folder / "b.md").write_text("b\n")
    write_config(folder, {"command": "compare"}, vouches=["a.md", "b.md"])
    (folder / "b.md").write_text("b changed\n")
    write_config(folder, {"command": "compare"}, outputs_before={}, vouches=["b.md"])  # b written again
    storage.verify_file(folder / "b.md")
    (folder / "a.md").write_text("a tampered\n")
    write_config(folder, {"command": "compare"}, vouches=["b.md"])
    with pytest.raises(storage.ChangedResultError, match="a.md has changed"):
        storage.verify_file(folder / "a.md")
