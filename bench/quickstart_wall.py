"""Wall time of `ablate run specs/quickstart.yaml` from a fresh work directory, then of the cached
re-run (which must train nothing), as a user would see them.

    python bench/quickstart_wall.py [--spec specs/quickstart.yaml] [--before REF]
        [--out bench/results/quickstart.json]

--before REF also measures git commit REF (checked out in a temporary worktree, its own spec
file of the same name) in the same invocation, first, and prints after/before ratios.

Runs the real CLI in subprocesses (imports, Ray start, demo generation included). Takes about
5 minutes on 2 idle cores; numbers depend on the machine and its load. The per-phase breakdown
comes from the runs' own `time/*` metrics (demos, eval, train) in the study's MLflow store; what
the runs do not account for is the driver (imports, Ray start, scheduling, tracking).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _checkout import worktree


def _run(spec: Path, workdir: Path, root: Path) -> tuple[float, str]:
    env = {**os.environ, "PYTHONPATH": str(root), "RAY_USAGE_STATS_ENABLED": "0"}
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ablate.cli", "run", str(spec), "--workdir", str(workdir),
         "--no-progress"],
        capture_output=True, text=True, check=False, cwd=root, env=env,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"ablate run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return wall, proc.stdout


def _phases(workdir: Path) -> dict[str, float]:
    """Seconds per phase summed over the study's runs, from their time/* metrics."""
    from mlflow.tracking import MlflowClient

    from ablate import vocab
    from ablate.workdir import Workdir

    client = MlflowClient(Workdir.resolve(workdir).tracking_uri)
    exp_ids = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(exp_ids, f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'")
    total = {"demos": 0.0, "train": 0.0, "eval": 0.0, "run_s": 0.0}
    for run in runs:
        m = run.data.metrics
        for name in ("demos", "train", "eval"):
            total[name] += m.get(f"{vocab.METRIC_PHASE_PREFIX}{name}_s", 0.0)
        total["run_s"] += m.get(vocab.METRIC_RUN_SECONDS, 0.0)
    return total


def measure(spec: Path, root: Path) -> dict:
    """One fresh-work-directory run and one cached re-run of `spec` with the code at `root`."""
    workdir = Path(tempfile.mkdtemp(prefix="ablate-quickstart-")) / "wd"
    first, log1 = _run(spec, workdir, root)
    second, log2 = _run(spec, workdir, root)
    inner = re.search(r"done in ([\d.]+)s", log2)
    study = re.search(r"done in ([\d.]+)s", log1)
    phases = _phases(workdir)
    study_s = float(study.group(1)) if study else None
    return {
        "first_run_s": first,
        "cached_rerun_s": second,
        "cached_rerun_study_s": float(inner.group(1)) if inner else None,
        "first_run_study_s": study_s,
        "phases_s": phases,
        "parallelism": phases["run_s"] / study_s if study_s else None,
        "first_run_log": log1.splitlines(),
        "cached_rerun_log": log2.splitlines(),
    }


def _rows(m: dict) -> list[tuple[str, float | None]]:
    p = m["phases_s"]
    return [
        ("first run (fresh work directory)", m["first_run_s"]),
        ("cached re-run (whole command)", m["cached_rerun_s"]),
        ("cached re-run (study, without imports)", m["cached_rerun_study_s"]),
        ("first run: study (without imports)", m["first_run_study_s"]),
        ("  runs: demos (summed over runs)", p["demos"]),
        ("  runs: train (summed over runs)", p["train"]),
        ("  runs: eval (summed over runs)", p["eval"]),
        ("  parallelism (run time / study time)", m["parallelism"]),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, default=Path("specs/quickstart.yaml"))
    parser.add_argument("--before", default=None, help="git commit to measure first, same run")
    parser.add_argument("--out", type=Path, default=Path("bench/results/quickstart.json"))
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    results: dict = {"machine": platform.node(), "cpus": os.cpu_count(), "spec": str(args.spec)}
    if args.before:
        with worktree(here, args.before) as tree:
            results["before"] = {"commit": args.before, **measure(args.spec, tree)}
    results["after"] = measure(args.spec, here)
    after = _rows(results["after"])
    before = _rows(results["before"]) if args.before else [(n, None) for n, _ in after]
    print(f"{'measurement':<42}{'before':>10}{'after':>10}{'after/before':>14}")
    for (name, b), (_, a) in zip(before, after, strict=True):
        ratio = f"{a / b:.2f}" if a is not None and b else ""
        digits = 2 if "parallelism" in name else 1
        cells = ["" if v is None else f"{v:.{digits}f}" for v in (b, a)]
        print(f"{name:<42}{cells[0]:>10}{cells[1]:>10}{ratio:>14}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
