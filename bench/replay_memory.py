"""Peak memory of a training process's data path at a fraction of RoboTwin2.0 mixed scale.

Full scale (issue 13): 50 tasks x 50 demos x 1024 points; --frames per episode (default 200).
The default --scale 0.1 keeps 5 demos per task: 250 episodes, 50,000 frames, 614 MB of float32
point clouds. Each measurement runs in a fresh process that does what `core_policy.train.train()`
does before its first step, then draws batches: ReplayBuffer.load, the normalizer fit
(fit_policy's three arrays), the WindowSampler, --batches batches of 64.

Memory is read from /proc/self/status by a thread every 2 ms: RssAnon (the process's own heap,
what k runs on a node each pay) and RssFile (mapped file pages: the page cache a memory-mapped
buffer is read through, shared by every run on the node and reclaimable). VmHWM is the kernel's
peak of their sum.

    python bench/replay_memory.py [--scale 0.1] [--before REF] [--json bench/results/replay_memory.json]

--before REF measures git commit REF too (a temporary worktree), in the same invocation, on the
same file, and prints after/before ratios.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _checkout import worktree

HERE = Path(__file__).resolve().parents[1]
FULL = {"tasks": 50, "demos": 50, "points": 1024}


def build_dataset(path: Path, scale: float, frames: int, dim: int) -> Path:
    """A synthetic mixed dataset (random clouds: incompressible, the honest worst case)."""
    sys.path.insert(0, str(HERE))
    from core_policy.data import write_replay_buffer

    demos = max(1, round(FULL["demos"] * scale))
    rng = np.random.default_rng(0)
    episodes, task_of = [], []
    for task in range(FULL["tasks"]):
        for _ in range(demos):
            episodes.append(
                {
                    "point_cloud": rng.random((frames, FULL["points"], 3), dtype=np.float32),
                    "state": rng.random((frames, dim), dtype=np.float32),
                    "action": rng.random((frames, dim), dtype=np.float32),
                    "ee_pose": rng.random((frames, 2, 4), dtype=np.float32),
                }
            )
            task_of.append(task)
    tasks = [f"task-{i}" for i in range(FULL["tasks"])]
    return write_replay_buffer(path, episodes, task_of, {"tasks": tasks})


def child(root: Path, path: Path, batches: int) -> dict[str, float]:
    """One measurement, in this (fresh) process, with the core_policy of checkout `root`."""
    peaks = {"RssAnon": 0, "RssFile": 0}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            for line in Path("/proc/self/status").read_text().splitlines():
                key, _, value = line.partition(":")
                if key in peaks:
                    peaks[key] = max(peaks[key], int(value.split()[0]))
            time.sleep(0.002)

    sys.path.insert(0, str(root))
    import torch

    from core_policy.data import ReplayBuffer, WindowSampler
    from core_policy.normalizer import LimitsNormalizer

    torch.set_num_threads(1)
    base = dict(peaks)
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in base:
            base[key] = int(value.split()[0])
    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    t0 = time.perf_counter()
    buf = ReplayBuffer.load(path)
    t_load = time.perf_counter()
    dims = {"action": buf.action.shape[-1], "state": buf.state.shape[-1], "point_cloud": 3}
    LimitsNormalizer(dims).fit(
        {"action": buf.action, "state": buf.state, "point_cloud": buf.point_cloud}
    )
    t_fit = time.perf_counter()
    sampler = WindowSampler(buf, 3, 8, 6, [5, 10, 15, 20], anchor_stride=4)
    rng = np.random.default_rng(0)
    t_batch0 = time.perf_counter()
    for _, _batch in zip(range(batches), sampler.iterate(64, rng), strict=False):
        pass
    t_end = time.perf_counter()
    stop.set()
    watcher.join()
    hwm = next(
        int(line.split()[1])
        for line in Path("/proc/self/status").read_text().splitlines()
        if line.startswith("VmHWM")
    )
    mib = 1024.0
    return {
        "peak_anon_mib": (peaks["RssAnon"] - base["RssAnon"]) / mib,
        "peak_file_mib": (peaks["RssFile"] - base["RssFile"]) / mib,
        "vm_hwm_mib": hwm / mib,
        "load_s": t_load - t0,
        "fit_s": t_fit - t_load,
        "batch_ms": 1000 * (t_end - t_batch0) / batches,
    }


def measure(root: Path, path: Path, batches: int) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, __file__, "--child", str(root), "--path", str(path),
         "--batches", str(batches)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=0.1, help="fraction of the 50 demos per task")
    ap.add_argument("--frames", type=int, default=200, help="frames per episode")
    ap.add_argument("--dim", type=int, default=14, help="state and action size (dual arm: 14)")
    ap.add_argument("--batches", type=int, default=200)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "replay-memory")
    ap.add_argument("--before", default=None, help="git commit to measure too, same run")
    ap.add_argument("--json", type=Path, default=HERE / "bench" / "results" / "replay_memory.json")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--path", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.path, args.batches)))
        return

    path = args.dir / f"robotwin-like-{args.scale:g}-{args.frames}.zarr"
    t0 = time.perf_counter()
    build_dataset(path, args.scale, args.frames, args.dim)
    print(f"dataset {path} ready in {time.perf_counter() - t0:.1f} s")
    results: dict[str, dict[str, float]] = {}
    if args.before:
        with worktree(HERE, args.before) as tree:
            results["before"] = {"commit": args.before, **measure(tree, path, args.batches)}
    maps = path.parent / f"{path.name}.mmap"
    for stale in maps.glob("*.npy"):
        stale.unlink()
    results["after"] = measure(HERE, path, args.batches)  # decompresses into the map once
    results["after, map cached"] = measure(HERE, path, args.batches)  # every later run

    frames = FULL["tasks"] * max(1, round(FULL["demos"] * args.scale)) * args.frames
    factor = FULL["tasks"] * FULL["demos"] * args.frames / frames
    keys = ["peak_anon_mib", "peak_file_mib", "vm_hwm_mib", "load_s", "fit_s", "batch_ms"]
    cols = list(results)
    print(f"{frames:,} frames x {FULL['points']} points (x{factor:g} to full scale)")
    print(f"{'measurement':<16}" + "".join(f"{c:>20}" for c in cols))
    for k in keys:
        print(f"{k:<16}" + "".join(f"{results[c][k]:>20.2f}" for c in cols))
    if args.before:
        for c in cols[1:]:
            ratios = ", ".join(
                f"{k} {results[c][k] / results['before'][k]:.3f}"
                for k in keys
                if results["before"][k]
            )
            print(f"{c} / before: {ratios}")
    extrapolated = {c: {k: results[c][k] * factor / 1024 for k in keys[:3]} for c in cols}
    for c in cols:
        e = extrapolated[c]
        print(f"full scale, {c}: ~{e['peak_anon_mib']:.1f} GiB anonymous per run, "
              f"~{e['peak_file_mib']:.1f} GiB shared page cache per node")  # fmt: skip
    report = {
        "config": {**FULL, "scale": args.scale, "frames_per_episode": args.frames,
                   "frames": frames, "dim": args.dim, "batches": args.batches},
        "results": results,
        "extrapolated_gib": extrapolated,
    }  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
