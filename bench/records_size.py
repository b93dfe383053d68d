"""Size of a study's run records, and the time to recompute its report from them.

    python bench/records_size.py [--spec specs/ablations.yaml] [--seed 0]

The runs are written through ablate's own Tracker from the spec's real plan (real run keys,
config.yaml, tags), shaped as the study's trained runs are: one metric point per epoch of
every training metric a run logs (loss, loss_diff, loss_future, lr), the per-task success and
episode counts at each evaluated epoch, the phase times, and one episode row per evaluation
episode (task x eval seed x episode) on the spec's real evaluation seeds. Outcomes are drawn
at random (success 50%): Parquet's compression sees as much entropy as a real study's. Then
`ablate export` writes the records, and `ablate report --from` recomputes the report from
them; both timed. Prints a table and writes bench/results/records_size.json.
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "records_size.json"
TRAIN_METRICS = ("loss", "loss_diff", "loss_future", "lr")


def write_study(spec_path: Path, root: Path, seed: int) -> tuple[int, int]:
    """The study's planned runs in a store under ``root``; (runs, episode rows)."""
    from ablate import vocab
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from ablate.tracking.tracker import Tracker
    from ablate.workdir import Workdir

    rng = random.Random(seed)
    spec = load_spec(spec_path)
    runs = plan(spec)
    tracker = Tracker(Workdir.resolve(root))
    exp_id, parent_id = tracker.begin_study(spec)
    rows_written = 0
    for run in runs:
        run_id = tracker.start_run(exp_id, parent_id, run, None, attempt=1)
        tracker.set_tags(run_id, {vocab.TAG_ENV_PREFIX + "numerics_digest": "bench"})
        epochs = run.train.epochs
        for epoch in range(1, epochs + 1):
            loss = 1.0 / epoch + rng.random() * 0.01
            tracker.log_metrics(
                run_id, {"loss": loss, "loss_diff": loss * 0.9, "loss_future": loss * 0.1,
                         "lr": run.train.lr * (1 - epoch / epochs)}, epoch,
            )  # fmt: skip
        for epoch in run.eval.eval_epochs(epochs):
            rows = [
                {"epoch": epoch, "task": task, "eval_seed": s, "seed": s + i,
                 "success": rng.random() < 0.5, "steps": rng.randint(20, run.eval.max_steps),
                 "first_success_step": rng.randint(10, 100)}
                for task in run.tasks for s in run.eval.seeds for i in range(run.eval.episodes)
            ]  # fmt: skip
            rows_written += len(rows)
            success = {t: sum(r["success"] for r in rows if r["task"] == t) / run.eval.episodes
                       for t in run.tasks}  # fmt: skip
            episodes = dict.fromkeys(run.tasks, run.eval.episodes * len(run.eval.seeds))
            tracker.log_eval(run_id, epoch, success, episodes, rows)
        tracker.log_metrics(run_id, {"time/train_s": 1200.0, "time/eval_s": 300.0,
                                     "time/demos_s": 5.0, vocab.METRIC_RUN_SECONDS: 1505.0}, 0)  # fmt: skip
        tracker.log_metrics(run_id, {vocab.METRIC_ATTEMPT_SECONDS: 1505.0}, 1)
        tracker.finish_run(run_id, None, 0, host="bench")
    tracker.end_study(parent_id, "FINISHED", 3600.0)
    return len(runs), rows_written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", type=Path, default=ROOT / "specs" / "ablations.yaml")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from ablate.report.build import ReportOptions, make_report_from
    from ablate.tracking.export import export_study
    from ablate.tracking.mlflow_reader import MlflowReader
    from ablate.workdir import Workdir

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "wd"
        t0 = time.perf_counter()
        runs, rows = write_study(args.spec, root, args.seed)
        written_s = time.perf_counter() - t0
        records = Path(tmp) / "records"
        t0 = time.perf_counter()
        done = export_study(
            MlflowReader(Workdir.resolve(root).tracking_uri), str(args.spec), records
        )
        export_s = time.perf_counter() - t0
        files = {p.name: p.stat().st_size for p in sorted(records.iterdir()) if p.is_file()}
        t0 = time.perf_counter()
        make_report_from(records, None, Path(tmp) / "report", ReportOptions(reps=2000))
        report_s = time.perf_counter() - t0
        store_bytes = (root / "mlflow.db").stat().st_size + sum(
            f.stat().st_size for f in (root / "artifacts").rglob("*") if f.is_file()
        )
    total = sum(files.values())
    result = {
        "spec": str(args.spec.relative_to(ROOT) if args.spec.is_relative_to(ROOT) else args.spec),
        "runs": runs,
        "episode_rows": rows,
        "files_bytes": files,
        "records_bytes": total,
        "bytes_per_run": round(total / runs),
        "mlflow_store_bytes": store_bytes,
        "export_s": round(export_s, 2),
        "report_from_records_s": round(report_s, 2),
        "store_written_s": round(written_s, 1),
        "exported_runs": done.written.runs,
    }
    print(f"{'file':22s} {'bytes':>10s}")
    for name, size in files.items():
        print(f"{name:22s} {size:10d}")
    print(
        f"{'records, total':22s} {total:10d}  ({total / 1024:.0f} KiB, {total / runs / 1024:.1f} KiB per run)"
    )
    print(f"{'MLflow store + artifacts':22s} {store_bytes:10d}  (checkpoints not counted)")
    print(
        f"{runs} runs, {rows} episode rows; export {export_s:.2f} s, report --from {report_s:.2f} s"
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
