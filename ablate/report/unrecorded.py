"""Published reports whose runs no longer exist: say so in their captions and provenance.

Reports written before run records existed (ablate.tracking.bundle) stand on runs whose
tracking store went with its machine; nothing can recompute them. Until such a study is run
again, its report is stamped, by this tool and never by hand:

- provenance.json gets ``records: {"available": false, "reason": ...}``, and the ``status``
  sentence (how much of its plan it stands on) that a README quotes, computed from the
  provenance's own plan and missing runs;
- every caption (per_task and summary, md and tex) gets one sentence: no records, so it cannot
  be recomputed; the code its runs were trained by when that varied (provenance ``runs.code``);
  that its bold marks the highest mean whether or not it was resolved (the rule before
  ablate.report.best); and corrections of what its caption misstated (family sizes, the seed
  variance's pooling), recomputed from its own summary.csv.

    python -m ablate.report.unrecorded reports/main --reason "..."

Stamping twice changes nothing. A report with records is refused: it is recomputed instead.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter
from pathlib import Path
from typing import Any

from ablate.report.provenance import FILE_NAME

MARK = "No run records:"
CAPTIONS = {
    "per_task.md": r"^\*\*Table\.\*\* .*$",
    "summary.md": r"^\*\*Summary\.\*\* .*$",
    "per_task.tex": r"^\\caption\{.*\}$",
    "summary.tex": r"^\\caption\{.*\}$",
}


def status_of(provenance: dict[str, Any]) -> str:
    """The report's state in one sentence, from its provenance (as ablate.report.provenance's
    status_sentence says it for a report it writes)."""
    if provenance.get("status"):
        return str(provenance["status"])
    planned = (provenance.get("spec") or {}).get("planned_runs")
    missing = provenance.get("missing_runs") or []
    if planned is None:
        return f"{provenance['runs']['count']} runs, no plan to measure them against"
    if not missing:
        return f"complete: all {planned} planned runs finished"
    counts = Counter("not started" if m["status"] == "absent" else m["status"] for m in missing)
    rest = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    return f"INTERIM: {planned - len(missing)} of {planned} planned runs finished ({rest})"


def code_sentence(provenance: dict[str, Any]) -> str:
    digests = ((provenance.get("runs") or {}).get("code") or {}).get("numerics_digest") or {}
    if len(digests) < 2:
        return ""
    parts = "; ".join(f"{d}: {n} runs" for d, n in sorted(digests.items()))
    return (
        f" Its runs were trained by code of {len(digests)} numerics digests ({parts}), which its "
        f"provenance does not record per variant: a Δ here may span a code change as well as "
        f"the variant."
    )


def corrections(report_dir: Path) -> str:
    """What its captions misstate, recomputed from its own summary.csv: the Holm families'
    sizes (the rows of one axis compared with one reference) and the seed-variance pooling."""
    import csv

    path = report_dir / "summary.csv"
    if not path.is_file():
        return ""
    rows = list(csv.DictReader(path.open(encoding="utf-8")))
    sizes = []
    for axis in dict.fromkeys(r["axis"] for r in rows):
        for column in ("delta_vs_baseline", "delta_vs_method"):
            n = sum(1 for r in rows if r["axis"] == axis and r.get(column))
            if n:
                sizes.append(n)
    out = []
    summary = (report_dir / "summary.md").read_text(encoding="utf-8")
    if sizes and "per family" in summary:
        low, high = min(sizes), max(sizes)
        count = f"{low}" if low == high else f"{low} to {high}"
        out.append(f"its families hold {count} comparison{'' if high == 1 else 's'} each")
    if "df per cell" in summary:
        measured = {r["label"] for r in rows if r["published"] != "true"}
        tasks = max((int(r["total_tasks"]) for r in rows), default=0)
        out.append(
            f"its seed-variance degrees of freedom are pooled over {len(measured) * tasks} cells "
            f"(variant × task), not per cell"
        )
    return f" Corrections: {'; '.join(out)}." if out else ""


def stamp(report_dir: Path, reason: str) -> list[Path]:
    """Stamp one report folder (see the module docstring); the files changed."""
    provenance_path = report_dir / FILE_NAME
    if (report_dir / "records").is_dir():
        raise SystemExit(f"{report_dir}: has records; recompute it with `ablate report --from`")
    provenance = json.loads(provenance_path.read_text(encoding="utf-8"))
    status = status_of(provenance)
    sentence = (
        f"{MARK} {reason} It cannot be recomputed until the study is run again; its state: "
        f"{status}.{code_sentence(provenance)} Bold marks each row's highest mean whether or not "
        f"it is resolved (this report predates the rule that bolds only resolved values)."
        f"{corrections(report_dir)}"
    )
    changed = []
    for name, pattern in CAPTIONS.items():
        path = report_dir / name
        if not path.is_file():
            continue
        text = path.read_text(encoding="utf-8")
        if MARK in text:
            continue
        tex = name.endswith(".tex")
        add = sentence.replace("%", "\\%").replace("Δ", "$\\Delta$") if tex else sentence

        def extend(match: re.Match[str], add: str = add, tex: bool = tex) -> str:
            line = match.group(0)
            return f"{line[:-1]} {add}}}" if tex else f"{line} {add}"

        text, n = re.subn(pattern, extend, text, count=1, flags=re.MULTILINE)
        if n:
            path.write_text(text, encoding="utf-8")
            changed.append(path)
    rollouts = _stamp_rollouts(report_dir)
    if rollouts is not None:
        changed.append(rollouts)
    if (provenance.get("records") or {}).get("available") is not False:
        provenance["records"] = {"available": False, "reason": reason}
        provenance["status"] = status
        provenance_path.write_text(json.dumps(provenance, indent=2) + "\n", encoding="utf-8")
        changed.append(provenance_path)
    return changed


ROLLOUT_LINK = re.compile(r"\[(rollouts/[^\]]+)\]\((/[^)]*)\)")


def _stamp_rollouts(report_dir: Path) -> Path | None:
    """rollouts.md linked files on the lost machine: name the artifacts without those paths,
    and say which variants have none listed."""
    import csv

    path = report_dir / "rollouts.md"
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8")
    if MARK in text:
        return None
    text = ROLLOUT_LINK.sub(lambda m: f"`{m.group(1)}`", text)
    listed = {
        line.split("|")[2].strip()
        for line in text.splitlines()
        if line.startswith("| ") and line.count("|") > 3
    }
    summary = report_dir / "summary.csv"
    variants = (
        dict.fromkeys(r["variant"] for r in csv.DictReader(summary.open(encoding="utf-8")))
        if summary.is_file()
        else {}
    )
    absent = [v for v in variants if v not in listed]
    note = (
        f"{MARK} the videos were MLflow artifacts in the work directory that was lost with its "
        f"machine, so they are named here but cannot be opened."
        + (
            f" Not listed: {', '.join(absent)} (runs copied from another study, whose videos "
            f"the copy did not carry at the time)."
            if absent
            else ""
        )
    )
    head, sep, rest = text.partition("\n\n")
    path.write_text(f"{head}{sep}{note}\n\n{rest}", encoding="utf-8")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reports", type=Path, nargs="+", help="report folders (reports/<study>)")
    parser.add_argument("--reason", required=True, help="why the runs are gone (one sentence)")
    args = parser.parse_args(argv)
    for folder in args.reports:
        for path in stamp(folder, args.reason.strip()):
            print(path)


if __name__ == "__main__":
    main()
