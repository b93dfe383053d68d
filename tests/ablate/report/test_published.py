"""The reports committed under reports/: each carries its run records and is recomputed from
them; and the README's sentence about a report's state is its provenance's.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from ablate.report.build import ReportOptions, make_report_from

ROOT = Path(__file__).resolve().parents[3]
REPORTS = ROOT / "reports"
PUBLISHED = sorted(d for d in REPORTS.iterdir() if (d / "provenance.json").is_file())
WITH_RECORDS = [d for d in PUBLISHED if (d / "records").is_dir()]
TABLES = ("per_task.md", "per_task.csv", "summary.md", "summary.csv", "changes.md")


def _provenance(folder: Path) -> dict:
    return json.loads((folder / "provenance.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("folder", WITH_RECORDS, ids=lambda d: d.name)
def test_a_published_report_is_recomputed_from_its_records(folder: Path, tmp_path) -> None:
    """Every table of the committed report, from its records alone (no tracking store), with
    the options and replicate seed it was made with (its provenance's report_options)."""
    chosen = _provenance(folder)["report_options"]
    options = ReportOptions(formats=("md", "csv"), **chosen)
    make_report_from(folder / "records", None, tmp_path, options)
    for name in TABLES:
        if (folder / name).is_file():
            assert (tmp_path / name).read_text() == (folder / name).read_text(), name


@pytest.mark.fast
def test_every_published_report_carries_its_records() -> None:
    """No report in reports/ rests on runs that no longer exist (a report whose records are
    lost is stamped by ablate.report.unrecorded and re-run, never published as it is)."""
    assert PUBLISHED and WITH_RECORDS == PUBLISHED, [
        d.name for d in PUBLISHED if d not in WITH_RECORDS
    ]


@pytest.mark.fast
def test_a_status_sentence_in_the_readme_is_its_reports_provenance() -> None:
    """A paragraph of README.md or docs/results.md that names a published report states its
    state exactly as the report's provenance does (never "training" from memory)."""
    for doc in (ROOT / "README.md", ROOT / "docs" / "results.md"):
        paragraphs = re.split(r"\n\s*\n|\n(?=- )", doc.read_text(encoding="utf-8"))
        for folder in PUBLISHED:
            status = _provenance(folder)["status"]
            naming = [p for p in paragraphs if f"**`reports/{folder.name}/`**" in p]
            for paragraph in naming:
                assert status in " ".join(paragraph.split()), (doc.name, folder.name, status)


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.fast
def test_what_a_study_concludes_is_quoted_from_its_report() -> None:
    """docs/results.md quotes every published report's conclusions.md verbatim, the README
    the ablation study's; a quote elsewhere (an older paragraph of another study) is refused."""
    quoted = {doc: _flat(doc.read_text(encoding="utf-8")) for doc in (ROOT / "README.md",
              ROOT / "docs" / "results.md")}  # fmt: skip
    concluded = {d.name: _flat((d / "conclusions.md").read_text()) for d in PUBLISHED
                 if (d / "conclusions.md").is_file()}  # fmt: skip
    assert "ablations" in concluded
    for name, text in concluded.items():
        assert text in quoted[ROOT / "docs" / "results.md"], name
    assert concluded["ablations"] in quoted[ROOT / "README.md"]
    for doc, text in quoted.items():
        for quote in re.findall(r"\*\*What this study concludes\.\*\* Study (\S+) \(", text):
            start = text.index(f"**What this study concludes.** Study {quote} (")
            assert text[start:].startswith(concluded[quote]), (doc.name, quote)
