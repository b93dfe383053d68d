"""Stamping a report whose runs are gone (ablate.report.unrecorded), on a copy of a published
report with its records left behind: every caption and its provenance say so, once."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ablate.report.unrecorded import MARK, main, stamp, status_of

SOURCE = Path(__file__).resolve().parents[3] / "reports" / "quickstart"
REASON = "Its work directory was lost with its machine."


@pytest.fixture
def lost(tmp_path: Path) -> Path:
    """reports/quickstart without records/, one rollout linked to a path on the lost machine."""
    folder = tmp_path / "quickstart"
    shutil.copytree(SOURCE, folder, ignore=shutil.ignore_patterns("records"))
    rollouts = folder / "rollouts.md"
    text = rollouts.read_text(encoding="utf-8")
    first = text.index("`rollouts/")
    end = text.index("`", first + 1)
    name = text[first + 1 : end]
    linked = f"{text[:first]}[{name}](/work/wd/artifacts/{name}){text[end + 1 :]}"
    rollouts.write_text(linked, encoding="utf-8")
    return folder


@pytest.mark.fast
def test_stamping_marks_every_caption_and_the_provenance(lost: Path) -> None:
    changed = {p.name for p in stamp(lost, REASON)}
    assert changed == {
        "per_task.md", "summary.md", "per_task.tex", "summary.tex", "rollouts.md",
        "provenance.json",
    }  # fmt: skip
    provenance = json.loads((lost / "provenance.json").read_text(encoding="utf-8"))
    assert provenance["records"] == {"available": False, "reason": REASON}
    assert provenance["status"] == "complete: all 4 planned runs finished"
    for name in ("per_task.md", "summary.md"):
        caption = next(
            line for line in (lost / name).read_text().splitlines() if line.startswith("**")
        )
        assert f"{MARK} {REASON}" in caption and provenance["status"] in caption
    tex = (lost / "summary.tex").read_text()
    caption = next(line for line in tex.splitlines() if line.startswith("\\caption{"))
    assert MARK in caption and caption.endswith("}") and " % " not in caption
    rollouts = (lost / "rollouts.md").read_text()
    assert "](/" not in rollouts and MARK in rollouts


@pytest.mark.fast
def test_stamping_twice_changes_nothing_and_a_report_with_records_is_refused(lost: Path) -> None:
    stamp(lost, REASON)
    before = {p.name: p.read_bytes() for p in lost.iterdir() if p.is_file()}
    assert stamp(lost, "another reason.") == []
    assert before == {p.name: p.read_bytes() for p in lost.iterdir() if p.is_file()}
    (lost / "records").mkdir()
    with pytest.raises(SystemExit, match="has records"):
        stamp(lost, REASON)


@pytest.mark.fast
def test_the_state_is_counted_from_the_plan_and_its_missing_runs() -> None:
    base = {"spec": {"planned_runs": 6}, "runs": {"count": 3}}
    missing = [{"status": "absent"}, {"status": "absent"}, {"status": "FAILED"}]
    assert status_of({**base, "missing_runs": missing}) == (
        "INTERIM: 3 of 6 planned runs finished (1 FAILED, 2 not started)"
    )
    assert status_of({"spec": {}, "runs": {"count": 3}}) == (
        "3 runs, no plan to measure them against"
    )
    assert status_of({**base, "status": "as written"}) == "as written"


@pytest.mark.fast
def test_the_command_prints_what_it_changed(lost: Path, capsys) -> None:
    main([str(lost), "--reason", f"  {REASON} "])
    printed = capsys.readouterr().out.split()
    assert str(lost / "provenance.json") in printed and len(printed) == 6
