"""Wall time of `ablate run specs/quickstart.yaml` from a fresh work directory, then of the cached
re-run (which must train nothing), as a user would see them.

    python bench/quickstart_wall.py [--spec specs/quickstart.yaml] [--out bench/results/quickstart.json]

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


def _run(spec: Path, workdir: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ablate.cli", "run", str(spec), "--workdir", str(workdir),
         "--no-progress"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"ablate run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return wall, proc.stdout


def _phases(workdir: Path) -> dict[str, float]:
    """Seconds per phase summed over the study's runs, from their time/* metrics."""
    from mlflow.tracking import MlflowClient

    from ablate.tracking import records as R
    from ablate.workdir import Workdir

    client = MlflowClient(Workdir.resolve(workdir).tracking_uri)
    exp_ids = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(exp_ids, f"tags.`{R.TAG_KIND}` = '{R.KIND_RUN}'")
    total = {"demos": 0.0, "train": 0.0, "eval": 0.0, "run_s": 0.0}
    for run in runs:
        m = run.data.metrics
        for name in ("demos", "train", "eval"):
            total[name] += m.get(f"{R.METRIC_PHASE_PREFIX}{name}_s", 0.0)
        total["run_s"] += m.get(R.METRIC_RUN_SECONDS, 0.0)
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, default=Path("specs/quickstart.yaml"))
    parser.add_argument("--out", type=Path, default=Path("bench/results/quickstart.json"))
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="ablate-quickstart-")) / "wd"
    first, log1 = _run(args.spec, workdir)
    second, log2 = _run(args.spec, workdir)
    inner = re.search(r"done in ([\d.]+)s", log2)
    study = re.search(r"done in ([\d.]+)s", log1)
    phases = _phases(workdir)
    results = {
        "machine": platform.node(),
        "cpus": os.cpu_count(),
        "spec": str(args.spec),
        "first_run_s": first,
        "cached_rerun_s": second,
        "cached_rerun_study_s": float(inner.group(1)) if inner else None,
        "first_run_study_s": float(study.group(1)) if study else None,
        "phases_s": phases,
        "first_run_log": log1.splitlines(),
        "cached_rerun_log": log2.splitlines(),
    }
    print(f"{'measurement':<40}{'seconds':>10}")
    print(f"{'first run (fresh work directory)':<40}{first:>10.1f}")
    print(f"{'cached re-run (whole command)':<40}{second:>10.1f}")
    if inner:
        print(f"{'cached re-run (study, without imports)':<40}{float(inner.group(1)):>10.1f}")
    if study:
        busy = phases["run_s"]
        print(f"{'first run: study (without imports)':<40}{float(study.group(1)):>10.1f}")
        for name in ("demos", "train", "eval"):
            print(f"{'  runs: ' + name + ' (summed over runs)':<40}{phases[name]:>10.1f}")
        print(f"{'  parallelism (run time / study time)':<40}{busy / float(study.group(1)):>10.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
