"""The committed study (docs/results) holds its per-repetition records, and `btmg-oc study
--report-only` on a copy of it rewrites the same tables (no simulation, a few seconds)."""

import shutil
from pathlib import Path

import pytest

from btmg_oc.cli import main

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
TABLES = ("table1.md", "table1.tex", "comparison.md", "differences.md", "trials.md")


@pytest.mark.skipif(not (RESULTS / "study.json").is_file(), reason="no committed study")
def test_report_only_rewrites_the_committed_tables(tmp_path, capsys):
    copy = tmp_path / "results"
    shutil.copytree(RESULTS, copy, ignore=shutil.ignore_patterns(*TABLES, "earlier-*"))
    assert list(copy.glob("*/rep*/episodes.jsonl")), "docs/results holds no per-repetition records"
    assert main(["study", "all", "--report-only", "--out", str(copy), "--quiet"]) in (0, None)
    for name in TABLES:
        assert (copy / name).read_text() == (RESULTS / name).read_text(), name
