"""What a report spends reading its runs' episode tables: ``runs:/`` calls against one resolved
artifact repository per run, and the whole ``build_report``, in one process.

    python bench/report_reads.py [--variants 5] [--tasks 4] [--seeds 3] [--episodes 40]

The study is written by ablate's own Tracker into a fresh sqlite store (made-up tasks, one
evaluation per run, as tests/ablate/_study_store.py writes them). "runs:/ calls" lists and
downloads each run's tables through ``MlflowClient.list_artifacts``/``download_artifacts`` (how
the report read them before: each call looks the run up again and searches its logged models);
"resolved" is :class:`ablate.tracking.results.RunArtifacts` from the run's ``artifact_uri``.
Both read the same rows (checked). Writes bench/results/report_reads.json. Not a test.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _old_rows(client, run_id: str, dest: str) -> list[dict]:
    from ablate import vocab

    listed = {a.path: a for a in client.list_artifacts(run_id)}
    names = [vocab.ARTIFACT_EPISODES] if vocab.ARTIFACT_EPISODES in listed else []
    if vocab.ARTIFACT_EPISODES_DIR in listed:
        names += sorted(a.path for a in client.list_artifacts(run_id, vocab.ARTIFACT_EPISODES_DIR))
    rows = []
    for name in names:
        table = json.loads(Path(client.download_artifacts(run_id, name, dest)).read_text())
        rows += [dict(zip(table["columns"], v, strict=True)) for v in table["data"]]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", type=int, default=5)
    ap.add_argument("--tasks", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/report_reads.json")
    a = ap.parse_args()

    from mlflow.tracking import MlflowClient

    from ablate.report.build import ReportOptions, build_report
    from ablate.tracking.results import load_study_runs, read_episode_rows
    from tests.ablate._study_store import StudyWriter, store_uri

    root = Path(tempfile.mkdtemp(prefix="report-reads-"))
    uri = store_uri(root)
    writer = StudyWriter(uri, root, "reads")
    variants = ["dp3", "ours", *(f"v{i}" for i in range(2, a.variants))]
    writer.parent(variants=variants)
    tasks = [f"task{i}" for i in range(a.tasks)]
    for v, variant in enumerate(variants):
        for t, task in enumerate(tasks):
            for seed in range(a.seeds):
                rate = 0.2 + 0.6 * ((v + t + seed) % 5) / 4
                writer.run(variant, "axis", task, seed, {task: {10: rate}}, episodes=a.episodes)
    records = load_study_runs(uri, "reads")
    client = MlflowClient(uri)

    timings: dict[str, float] = {}
    rows: dict[str, list] = {}
    for side in ("runs:/ calls", "resolved", "runs:/ calls again", "resolved again"):
        t0 = time.perf_counter()
        got = []
        with tempfile.TemporaryDirectory() as tmp:
            for rec in records:
                dest = f"{tmp}/{rec.mlflow_run_id}"
                if side.startswith("runs:/"):
                    got += _old_rows(client, rec.mlflow_run_id, dest)
                else:
                    got += list(
                        read_episode_rows(client, rec.mlflow_run_id, dest, rec.artifact_uri)
                    )
        timings[side] = time.perf_counter() - t0
        rows[side.removesuffix(" again")] = got
    assert rows["runs:/ calls"] == rows["resolved"], "the two paths read different rows"
    t0 = time.perf_counter()
    build_report(uri, "reads", ReportOptions(reps=400))
    report_s = time.perf_counter() - t0

    before = min(timings["runs:/ calls"], timings["runs:/ calls again"])
    after = min(timings["resolved"], timings["resolved again"])
    result = {
        "runs": len(records),
        "episode_rows": len(rows["resolved"]),
        "read_s": {"runs_uri_calls": round(before, 3), "resolved_repository": round(after, 3)},
        "speedup": round(before / after, 2),
        "build_report_s": round(report_s, 3),
        "reps": 400,
        "machine": {"python": platform.python_version(), "cpu": platform.processor()},
    }
    print(f"{'reading every run’s episode tables':40s} {'seconds':>8s}")
    print(f"{'  runs:/ calls (before)':40s} {before:8.3f}")
    print(f"{'  one resolved repository per run':40s} {after:8.3f}   x{before / after:.2f}")
    print(f"{'build_report (reps=400), this checkout':40s} {report_s:8.3f}")
    print(f"{len(records)} runs, {len(rows['resolved'])} episode rows")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
