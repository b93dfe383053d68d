"""What a report links beside its tables: rollout videos (rollouts.md) and, when asked, the
extra evaluations made by `ablate eval` (extra_evals.md), each rate with its Jeffreys interval.

Neither changes a number of the report: the videos are watched, and the extra evaluations are
other episodes of the same checkpoints, listed apart, never pooled into the study's estimates.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ablate.report.stats import jeffreys_interval
from ablate.tracking.extra_evals import ExtraEval
from ablate.tracking.rollouts import VIDEO_SUFFIXES

if TYPE_CHECKING:
    from ablate.report.model import StudyReport
    from ablate.tracking.reader import StudyReader

ROLLOUTS_MD = "rollouts.md"
EXTRA_EVALS_MD = "extra_evals.md"


def rate_with_interval(k: int, n: int) -> str:
    """``k/n  x.x% [lo, hi]`` with the 95% Jeffreys interval, in percent."""
    ci = jeffreys_interval(k, n)
    return f"{k}/{n}  {100 * ci.point:.1f}% [{100 * ci.low:.1f}, {100 * ci.high:.1f}]"


def extra_eval_lines(extra: ExtraEval) -> list[str]:
    """What `ablate eval` prints: one line per task, then the pooled rate over the tasks."""
    lines = [
        f"{extra.name} (run key {extra.run_key[:12]}, checkpoint epoch {extra.epoch}), "
        f"episodes from seed {extra.eval_seed}; stored as MLflow run {extra.run_id}"
    ]
    width = max(len(t) for t in extra.outcomes)
    for task, (k, n) in extra.outcomes.items():
        lines.append(f"  {task:<{width}}  {rate_with_interval(k, n)}")
    if len(extra.outcomes) > 1:
        k = sum(k for k, _ in extra.outcomes.values())
        n = sum(n for _, n in extra.outcomes.values())
        lines.append(f"  {'all tasks':<{width}}  {rate_with_interval(k, n)}")
    lines += [f"  video: {m}" for m in extra.media if m.endswith(VIDEO_SUFFIXES)]
    lines.append("  95% Jeffreys intervals over these episodes")
    return lines


def write_extras(
    reader: StudyReader, study: str, report: StudyReport, out_dir: Path, include_extra_evals: bool
) -> list[Path]:
    """rollouts.md when some reported run recorded rollouts; extra_evals.md when asked.

    Videos live with the runs (MLflow artifacts), not in the report folder: rollouts.md names
    each by run and artifact path, never by a path on this machine, so the committed file
    means the same on every machine (`ablate ui STUDY` opens the runs that hold them).
    """
    paths: list[Path] = []
    evaluated = set(report.tidy["run_id"]) if "run_id" in report.tidy else set()
    found: list[tuple[str, str, int, str, str]] = []
    for rec in report.records:
        run_id = rec.mlflow_run_id or rec.run_key
        if rec.imported or run_id not in evaluated:
            continue
        for path in reader.rollouts(rec):
            # rollouts/<task>/<episode>: the recorded task (a mixed run records every task)
            parts = Path(path).parts
            task = parts[1] if len(parts) > 2 else rec.task
            found.append((task, rec.variant, rec.seed, path, rec.run_key))
    lines: list[str] = []
    for task, variant, seed, path, run_key in sorted(found):
        kind = "video" if path.endswith(VIDEO_SUFFIXES) else "point clouds"
        episode = Path(path).stem.removesuffix("_cloud")
        lines.append(
            f"| {task} | {variant} | {seed} | {episode} | {kind} | `{path}` | {run_key[:12]} |"
        )
    if lines:
        head = [
            f"# Rollouts of {study}",
            "",
            "Recorded evaluation episodes (`eval.record`), kept as MLflow artifacts of each run "
            "(run records list them but do not carry them): on the machine that holds the "
            f"study's store, `ablate ui {study}` opens its runs; a run's key (first 12 "
            "characters here) finds it (`ablate eval KEY` evaluates it again).",
            "",
            "| task | variant | seed | episode | what | artifact | run key |",
            "|---|---|---|---|---|---|---|",
        ]
        paths.append(out_dir / ROLLOUTS_MD)
        paths[-1].write_text("\n".join(head + lines) + "\n", encoding="utf-8")
    if include_extra_evals:
        paths += _extra_evals_md(reader, study, out_dir)
    return paths


def _extra_evals_md(reader: StudyReader, study: str, out_dir: Path) -> list[Path]:
    extras = reader.extra_evals(study)
    if not extras:
        return []
    lines = [
        f"# Extra evaluations of {study}",
        "",
        "Checkpoints evaluated again with `ablate eval` on the episodes named here; listed "
        "apart, never pooled into the report's estimates. 95% Jeffreys intervals.",
        "",
        "| run | checkpoint epoch | eval seed | task | success | MLflow run |",
        "|---|---|---|---|---|---|",
    ]
    for e in extras:
        for task, (k, n) in e.outcomes.items():
            lines.append(
                f"| {e.name} | {e.epoch} | {e.eval_seed} | {task} | {rate_with_interval(k, n)} "
                f"| {e.run_id} |"
            )
    path = out_dir / EXTRA_EVALS_MD
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [path]
