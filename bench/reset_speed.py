"""Episode-start cost on MetaWorld, before/after in one process: an older checkout's
MetaWorldEnv.reset(seed) (a fresh gymnasium env per seed) against this one's (one env, re-seeded).

    git worktree add /tmp/speed-before 653456f
    python bench/reset_speed.py --before /tmp/speed-before [--seeds 6] [--tasks a,b,c]

Per task, seeds alternate between the two sides; "first" is the after side's first reset (it
builds the env once), "start ms" the median of later episode starts, first frame (point cloud)
included on both sides. Writes bench/results/reset_speed.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from _checkout import load_core_policy

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", type=Path, required=True)
    ap.add_argument("--tasks", default="pick-place-v3,drawer-open-v3,assembly-v3")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--n-points", type=int, default=128)
    a = ap.parse_args()
    names = ("envs.metaworld", "envs.camera")
    sides = {
        "before": load_core_policy(a.before.resolve(), names),
        "after": load_core_policy(ROOT, names),
    }
    rows = []
    for task in a.tasks.split(","):
        envs = {}
        for side, mods in sides.items():
            cam = mods["envs.camera"].PointCloudConfig(n_points=a.n_points)
            envs[side] = mods["envs.metaworld"].MetaWorldEnv(task, cam)
        t0 = time.perf_counter()
        envs["after"].reset(0)  # builds the one env of this slot
        first = time.perf_counter() - t0
        times: dict[str, list[float]] = {s: [] for s in sides}
        for seed in range(1, a.seeds + 1):
            for side, env in envs.items():
                t0 = time.perf_counter()
                env.reset(seed)
                times[side].append(time.perf_counter() - t0)
                for _ in range(5):  # an episode happens in between
                    env.step([0.0, 0.0, 0.0, 0.0])
        for env in envs.values():
            env.close()
        before, after = (1e3 * statistics.median(times[s]) for s in ("before", "after"))
        rows.append(
            {
                "task": task,
                "before_ms": round(before, 1),
                "after_ms": round(after, 1),
                "after_first_ms": round(1e3 * first, 1),
                "speedup": round(before / after, 1),
            }
        )
    print(f"episode start (reset + first frame, {a.n_points} points), median of {a.seeds} seeds")
    print(f"{'task':<18}{'before ms':>11}{'after ms':>10}{'speedup':>9}{'after first ms':>16}")
    for r in rows:
        print(
            f"{r['task']:<18}{r['before_ms']:>11}{r['after_ms']:>10}{r['speedup']:>9}{r['after_first_ms']:>16}"
        )
    out = ROOT / "bench" / "results" / "reset_speed.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"seeds": a.seeds, "before": str(a.before), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
