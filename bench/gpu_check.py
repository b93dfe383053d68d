"""One prepared device check: everything the GPU path claims, measured in one command.

    python bench/gpu_check.py [--device cuda] [--out PATH] [--budget-s 450] [--peer ../shared/peer]
    python bench/gpu_check.py --device cpu --tiny      # every section, tiny, on CPU (a test)

Writes one JSON file: ``--out``, else ``$OUT/gpu_check.json``, else bench/results/. Sections,
each timed and each recorded even when it fails (its error instead of its figures), the file
rewritten after every section so a timeout still leaves what was measured:

- ``policy``: dp3 and ours at the ``robotwin_mixed`` preset: the training step
  (``make_train_step``, batch 256) in fp32 and bf16 (``train.precision``), the peak device
  memory of a step, and ``predict_action`` at batch 1 with 10 DDIM steps; MTG's overhead over
  dp3 (the paper reports +1.23% inference on its card).
- ``peer``: DP3's own code (``../shared/peer/side_by_side.py``, its adapters, unchanged) next
  to this project's dp3 and ours at the same config (1024 points, down dims 512-1024-2048,
  batch 256) on the same device, in alternating rounds: the ratios. Needs the reference's
  imports (einops, termcolor, omegaconf; see ../shared/peer/README.md) on PYTHONPATH.
- ``data``: bench/data_throughput.py's data path (plain, thread, workers) against the step.
- ``resume``: a tiny spec trained 2 epochs with a checkpoint after epoch 1, the process
  SIGKILLed right after that checkpoint, resumed, and its final loss and weights compared with
  an uninterrupted run on the same device.
- ``quickstart``: ``ablate run specs/quickstart.yaml`` on the CPU and with
  ``resources.gpus: 1``, from fresh work directories: wall times. The CPU run starts first, in
  the background (the other sections run beside it, on CPU cores the GPU sections barely use),
  the GPU run once the timed sections are done (its two runs take the one GPU in turn).
  ``--tiny``: a tiny two-run MetaWorld study, CPU only. Both get what is left of
  ``--budget-s``: a run still going then is stopped and recorded as timed out.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import torch
import yaml

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE / "bench"))

import data_throughput as DT  # noqa: E402
from _device import free, peak_mib, random_batch, sync, timed  # noqa: E402

from core_policy.config import TrainConfig  # noqa: E402
from core_policy.kernels import FastKernelModule  # noqa: E402
from core_policy.policy import MTGPolicy  # noqa: E402
from core_policy.synthetic import make_synthetic_dataset  # noqa: E402
from core_policy.train import make_train_step, train  # noqa: E402

# ../shared/peer beside the checkout (this project's layout), else shared/peer inside a copy of it.
PEER = next((p for p in (HERE.parent / "shared" / "peer", HERE / "shared" / "peer")
             if p.is_dir()), HERE.parent / "shared" / "peer")  # fmt: skip
PEER_HINT = (
    "the DP3 reference needs einops, termcolor and omegaconf: PEER=$(mktemp -d) && pip install "
    '--target "$PEER" einops termcolor omegaconf, then run with PYTHONPATH="$PEER"'
)
QUICKSTART = HERE / "specs" / "quickstart.yaml"
RESUME_TRAIN = TrainConfig(epochs=2, batch_size=16, warmup_steps=2, seed=0)
# The quickstart's tiny stand-in (--tiny): one run, one epoch, one short evaluation episode.
TINY_SPEC: dict[str, Any] = {
    "name": "gpu-check-tiny",
    "benchmark": {"name": "metaworld", "options": {
        "n_points": 64, "point_cloud": {"width": 48, "height": 48}, "max_demo_steps": 150}},
    "tasks": ["drawer-open-v3"],
    "seeds": [0],
    "policy": {k: v for k, v in DT.TINY_POLICY.items() if k in ("unet", "encoder", "trend")},
    "train": {"epochs": 1, "batch_size": 32, "warmup_steps": 2},
    "data": {"demos": 1},
    "eval": {"every_epochs": 1, "episodes": 1, "max_steps": 20, "n_envs": 1,
             "record": {"episodes": 0}},  # no rollout videos: a smoke run
    "variants": [
        {"name": "dp3", "axis": "guidance", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours", "axis": "guidance"},
    ],
}  # fmt: skip


def time_variant(variant: str, a: SimpleNamespace, batch_size: int) -> dict[str, Any]:
    """One variant at the paper preset: training step fp32 / bf16 (with its peak memory) and
    ``predict_action`` at batch 1 (10 DDIM steps)."""
    cfg = DT.policy_config(variant, a.tiny)
    assert cfg.diffusion.inference_steps == 10
    torch.manual_seed(0)
    with torch.device(a.device):  # built where it runs: no 1 GB host copy
        policy = MTGPolicy(cfg)
    row: dict[str, Any] = {"params": sum(p.numel() for p in policy.parameters())}
    batch = random_batch(cfg, batch_size, a.device)
    # The GEMM convolutions and the critical-point backward are CPU-only (core_policy.kernels).
    fast = [m for m in policy.modules() if isinstance(m, FastKernelModule)]
    row["fast_cpu_kernels_taken"] = any(m.use_fast(batch["obs"]["point_cloud"]) for m in fast)
    for precision in ("fp32", "bf16"):
        step = make_train_step(policy, TrainConfig(precision=precision), device=a.device)
        policy.train()
        run = functools.partial(step, batch)
        row[f"train_step_ms_{precision}"] = timed(run, a.device, a.repeats, a.warmup)
        row[f"memory_mib_{precision}"] = peak_mib(run, a.device)
        del step, run  # its optimizer state and EMA copy, before the next precision's
        free(a.device)
    policy.eval()
    obs = random_batch(cfg, 1, a.device)["obs"]
    predict = functools.partial(policy.predict_action, obs)
    row["predict_ms"] = timed(predict, a.device, 2 * a.repeats, a.warmup)
    row["predict_memory_mib"] = peak_mib(predict, a.device)
    return row


def section_policy(a: SimpleNamespace) -> dict[str, Any]:
    """dp3 and ours at the paper preset, and MTG's overhead over dp3."""
    batch_size = 8 if a.tiny else 256
    out: dict[str, Any] = {"preset": "robotwin_mixed", "tiny": a.tiny, "batch": batch_size}
    for variant in ("dp3", "ours"):
        out[variant] = time_variant(variant, a, batch_size)
        free(a.device)
    dp3, ours = out["dp3"], out["ours"]
    out["mtg_overhead_pct"] = {
        key: round(100 * (ours[key] / dp3[key] - 1), 2)
        for key in ("predict_ms", "train_step_ms_fp32", "train_step_ms_bf16")
    }
    return out


@contextlib.contextmanager
def _peer_import_path(peer: Path) -> Iterator[Any]:
    sys.path.insert(0, str(peer))
    try:
        import side_by_side

        yield side_by_side
    finally:
        sys.path.remove(str(peer))


def section_peer(a: SimpleNamespace) -> dict[str, Any]:
    """The DP3 reference and this project's dp3 / ours at one config, in alternating rounds."""
    cfg = SimpleNamespace(
        points=32 if a.tiny else 1024, down="16,32" if a.tiny else "512,1024,2048",
        batch=4 if a.tiny else 256, threads=torch.get_num_threads(),
    )  # fmt: skip
    if not (a.peer / "side_by_side.py").is_file():  # a checkout without ../shared beside it
        return {"skipped": f"{a.peer / 'side_by_side.py'} not found (--peer DIR names it)"}
    impls: dict[str, tuple[Any, Callable[[], None], Callable[[], None]]] = {}
    with _peer_import_path(a.peer) as sbs, torch.device(a.device):
        torch.manual_seed(0)
        try:
            impls["dp3-reference"] = sbs.reference(cfg)
        except ImportError as err:  # the reference's own imports: not this project's
            return {"skipped": f"{err}: {PEER_HINT}"}
        for variant in ("dp3", "ours"):
            impls[f"project:{variant}"] = sbs.project(cfg, variant)
    times: dict[str, dict[str, list[float]]] = {k: {"step": [], "predict": []} for k in impls}
    for r in range(a.repeats + a.warmup):
        for name, (_, step, predict) in impls.items():
            for kind, fn in (("step", step), ("predict", predict)):
                sync(a.device)
                t0 = time.perf_counter()
                fn()
                sync(a.device)
                if r >= a.warmup:
                    times[name][kind].append(1e3 * (time.perf_counter() - t0))
    med = {n: {k: statistics.median(v) for k, v in t.items()} for n, t in times.items()}
    ref = med["dp3-reference"]
    rows = {
        name: {"params": sum(p.numel() for p in impls[name][0].parameters()),
               "train_step_ms": round(m["step"], 3), "predict_ms": round(m["predict"], 3),
               "train_speedup_vs_ref": round(ref["step"] / m["step"], 3),
               "predict_speedup_vs_ref": round(ref["predict"] / m["predict"], 3)}
        for name, m in med.items()
    }  # fmt: skip
    return {"config": vars(cfg), "rows": rows}


def section_data(a: SimpleNamespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        result = DT.measure(a.device, a.tiny, 2 if a.tiny else 10, 4 if a.tiny else 30, Path(tmp))
    step, loops = result["step_samples_per_s"], result["loop_samples_per_s"]
    result["step_waits_for_data"] = {m: loops[m] < 0.95 * step for m in loops}
    return result


def _resume_data(directory: Path) -> Path:
    return make_synthetic_dataset(directory / "resume.zarr", n_episodes=3, length=30, n_points=32)


def resume_child(directory: Path, device: str) -> None:
    """Train with a checkpoint after epoch 1, then die by SIGKILL right after writing it."""

    def die(epoch: int, _path: Path) -> None:
        if epoch == 1:
            os.kill(os.getpid(), signal.SIGKILL)

    cfg = DT.policy_config("ours", tiny=True)
    train(cfg, RESUME_TRAIN, _resume_data(directory), checkpoint_dir=directory / "ckpt",
          device=device, on_checkpoint=die)  # fmt: skip


def section_resume(a: SimpleNamespace) -> dict[str, Any]:
    cfg = DT.policy_config("ours", tiny=True)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        full = train(cfg, RESUME_TRAIN, _resume_data(d), device=a.device)
        child = subprocess.run(
            [sys.executable, __file__, "--resume-child", str(d), "--device", a.device,
             "--threads", str(torch.get_num_threads())],  # the same rounding as this process
            capture_output=True, text=True, check=False, timeout=300,
        )  # fmt: skip
        if child.returncode != -signal.SIGKILL:
            raise RuntimeError(f"the child was to die by SIGKILL, got {child.returncode}: "
                               f"{child.stderr[-2000:]}")  # fmt: skip
        resumed = train(cfg, RESUME_TRAIN, _resume_data(d), checkpoint_dir=d / "ckpt",
                        device=a.device)  # fmt: skip
    pairs = list(zip(full.policy.parameters(), resumed.policy.parameters(), strict=True))
    with torch.no_grad():
        diff = max(float((p - q).abs().max()) for p, q in pairs)
    return {
        "device": a.device, "epochs": RESUME_TRAIN.epochs,
        "resumed_from_epoch": resumed.resumed_from_epoch, "child_exit": child.returncode,
        "final_loss_uninterrupted": full.metrics["loss"],
        "final_loss_resumed": resumed.metrics["loss"],
        "loss_equal": full.metrics["loss"] == resumed.metrics["loss"],
        "max_abs_weight_diff": diff, "exact": diff == 0.0
        and full.metrics["loss"] == resumed.metrics["loss"],
    }  # fmt: skip


class Quickstart:
    """``ablate run`` subprocesses from fresh work directories, timed; started, then awaited."""

    def __init__(self, a: SimpleNamespace, root: Path) -> None:
        self.a, self.root = a, root
        self.procs: dict[str, tuple[subprocess.Popen[str], threading.Thread]] = {}
        self.walls: dict[str, float] = {}
        if a.tiny:
            self.spec = root / "tiny.yaml"
            self.spec.write_text(yaml.safe_dump(TINY_SPEC))
        else:
            self.spec = QUICKSTART

    def start(self, name: str, gpus: int) -> None:
        env = {**os.environ, "PYTHONPATH": str(HERE), "RAY_USAGE_STATS_ENABLED": "0"}
        cmd = [sys.executable, "-m", "ablate.cli", "run", str(self.spec), "--workdir",
               str(self.root / name), "--no-progress", "--set", f"resources.gpus={gpus}"]  # fmt: skip
        log = (self.root / f"{name}.log").open("w")
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=HERE, env=env, stdout=log, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)  # fmt: skip

        def clock() -> None:  # its wall time ends when it exits, not when it is awaited
            proc.wait()
            self.walls[name] = round(time.perf_counter() - t0, 1)

        watcher = threading.Thread(target=clock, daemon=True)
        watcher.start()
        self.procs[name] = (proc, watcher)

    def wait(self, deadline: float) -> dict[str, Any]:
        out: dict[str, Any] = {"spec": "TINY_SPEC" if self.a.tiny else "specs/quickstart.yaml"}
        for name, (proc, watcher) in self.procs.items():
            watcher.join(timeout=max(1.0, deadline - time.time()))
            row: dict[str, Any] = {"wall_s": self.walls.get(name), "rc": proc.poll()}
            if row["rc"] is None:  # out of budget: stopped, recorded as such
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                row["timeout"] = True
            if row["rc"] != 0:
                row["log_tail"] = (self.root / f"{name}.log").read_text()[-1500:]
            out[name] = row
        out["ok"] = all(out[name]["rc"] == 0 for name in self.procs)
        cpu, gpu = out.get("cpu", {}), out.get("gpus_1", {})
        if cpu.get("wall_s") and gpu.get("wall_s"):
            out["gpu_over_cpu_wall"] = round(gpu["wall_s"] / cpu["wall_s"], 3)
        return out


class Report:
    """The JSON file, rewritten after each section."""

    def __init__(self, path: Path, a: SimpleNamespace) -> None:
        self.path, self.t0 = path, time.perf_counter()
        on_cuda = torch.device(a.device).type == "cuda"
        self.data: dict[str, Any] = {
            "command": " ".join(["python", *sys.argv]), "device": a.device,
            "gpu": torch.cuda.get_device_name() if on_cuda else None,
            "torch": torch.__version__, "cuda": torch.version.cuda, "tiny": a.tiny,
            "host": platform.node(), "cpus": os.cpu_count(), "budget_s": a.budget_s,
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "sections": {}, "failed": [], "skipped": [],
        }  # fmt: skip

    def run(self, name: str, fn: Callable[[], dict[str, Any]]) -> None:
        t0 = time.perf_counter()
        print(f"[gpu_check] {name} ...", flush=True)
        try:
            result = fn()
        except Exception as err:  # recorded, and the next section still runs
            result = {"error": f"{type(err).__name__}: {err}",
                      "traceback": traceback.format_exc()[-3000:]}  # fmt: skip
            self.data["failed"].append(name)
        if "skipped" in result:
            self.data["skipped"].append(name)
        if result.get("ok") is False:  # a section that measured, and found a failure
            self.data["failed"].append(name)
        result["seconds"] = round(time.perf_counter() - t0, 1)
        self.data["sections"][name] = result
        self.write()
        print(f"[gpu_check] {name}: {json.dumps(result)[:600]}", flush=True)

    def write(self) -> None:
        self.data["wall_s"] = round(time.perf_counter() - self.t0, 1)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(self.data, indent=2))


def default_out() -> Path:
    out = os.environ.get("OUT")
    return Path(out) / "gpu_check.json" if out else HERE / "bench" / "results" / "gpu_check.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--tiny", action="store_true", help="tiny configs (the CPU test)")
    ap.add_argument("--out", type=Path, default=None, help="JSON path (default $OUT/...)")
    ap.add_argument("--budget-s", type=float, default=450.0, help="finish within (seconds)")
    ap.add_argument("--peer", type=Path, default=PEER, help="folder of side_by_side.py")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls (default 10; tiny 2)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (CPU runs)")
    ap.add_argument("--resume-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.resume_child is not None:
        resume_child(args.resume_child, args.device)
        return
    deadline = time.time() + args.budget_s
    a = SimpleNamespace(
        device=args.device, tiny=args.tiny, peer=args.peer.resolve(), budget_s=args.budget_s,
        repeats=args.repeats or (2 if args.tiny else 10), warmup=1 if args.tiny else 3,
    )  # fmt: skip
    report = Report(args.out or default_out(), a)
    on_cuda = torch.device(a.device).type == "cuda"
    with tempfile.TemporaryDirectory(prefix="gpu-check-") as tmp:
        quick = Quickstart(a, Path(tmp))
        quick.start("cpu", gpus=0)  # in the background, beside the device sections
        report.run("policy", lambda: section_policy(a))
        report.run("peer", lambda: section_peer(a))
        report.run("data", lambda: section_data(a))
        if on_cuda:  # after the timed sections: its runs share the GPU
            quick.start("gpus_1", gpus=1)
        else:
            report.data["skipped"].append(f"quickstart gpus_1 (--device {a.device})")
        report.run("resume", lambda: section_resume(a))
        report.run("quickstart", lambda: quick.wait(deadline - 5))
    report.write()
    print(f"wrote {report.path} ({report.data['wall_s']} s; failed: {report.data['failed']})")
    sys.exit(1 if report.data["failed"] else 0)


if __name__ == "__main__":
    main()
