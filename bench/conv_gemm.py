"""Training convolutions: the torch kernels vs core_policy.conv1d's differentiable GEMMs,
forward + backward.

The shapes are the cpu_small UNet's (down_dims 64-128-256, horizon 8 -> lengths 8, 4, 2,
kernel 5, batch 32, its 1x1 skips, its stride-2 downsampling and transposed upsampling); each
is timed both ways, interleaved, with this process's CPU time (steady when the machine is
shared). `SameConv1d.training_gemm` picks the GEMM where this table says it wins; Downsample1d
and Upsample1d always train through theirs.

    python bench/conv_gemm.py [--threads 1] [--repeats 30] [--batch 32]
Writes bench/results/conv_gemm.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from core_policy.conv1d import Downsample1d, SameConv1d, Upsample1d

# (C_in, C_out, T, kernel): the cpu_small UNet's convolutions (action_dim 4), deduplicated
SHAPES = [
    (4, 64, 8, 5), (64, 64, 8, 5), (4, 64, 8, 1), (64, 128, 4, 5), (128, 128, 4, 5),
    (64, 128, 4, 1), (128, 256, 2, 5), (256, 256, 2, 5), (128, 256, 2, 1), (512, 128, 4, 5),
    (512, 128, 4, 1), (256, 64, 8, 5), (256, 64, 8, 1), (64, 4, 8, 1),
]  # fmt: skip


def _time(fn, x: torch.Tensor, inner: int) -> float:
    t0 = time.process_time()
    for _ in range(inner):
        y = fn(x)
        y.backward(torch.ones_like(y))
    return (time.process_time() - t0) / inner


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--batch", type=int, default=32)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    print(f"batch {args.batch}, {args.threads} thread(s), forward + backward, median CPU time")
    print(
        f"{'C_in':>5}{'C_out':>6}{'T':>3}{'k':>3}{'conv us':>10}{'gemm us':>10}{'ratio':>7}  used"
    )
    for c_in, c_out, t, k in SHAPES:
        torch.manual_seed(0)
        conv = SameConv1d(c_in, c_out, k)
        x = torch.randn(args.batch, c_in, t, requires_grad=True)
        ways = {
            "conv": lambda v, m=conv: torch.nn.Conv1d.forward(m, v),
            "gemm": lambda v, m=conv, n=t: m._gemm(v, m._weight_matrix(n).t()),
        }
        for fn in ways.values():
            _time(fn, x, 5)  # warm-up
        times: dict[str, list[float]] = {name: [] for name in ways}
        for _ in range(args.repeats):
            for name, fn in ways.items():
                times[name].append(_time(fn, x, 10))
        conv_us, gemm_us = (1e6 * statistics.median(times[n]) for n in ("conv", "gemm"))
        used = "gemm" if conv.training_gemm(c_in, t) else "conv"
        rows.append({"c_in": c_in, "c_out": c_out, "t": t, "kernel": k, "conv_us": conv_us,
                     "gemm_us": gemm_us, "used": used})  # fmt: skip
        print(f"{c_in:>5}{c_out:>6}{t:>3}{k:>3}{conv_us:>10.0f}{gemm_us:>10.0f}"
              f"{conv_us / gemm_us:>7.2f}  {used}")  # fmt: skip
    for name, module, c, t in (("down", Downsample1d, 64, 8), ("down", Downsample1d, 128, 4),
                               ("up", Upsample1d, 128, 2), ("up", Upsample1d, 64, 4)):  # fmt: skip
        torch.manual_seed(0)
        layer = module(c)
        x = torch.randn(args.batch, c, t, requires_grad=True)
        torch_forward = (
            torch.nn.Conv1d.forward
            if module is Downsample1d
            else (torch.nn.ConvTranspose1d.forward)
        )
        ways = {"conv": lambda v, m=layer, f=torch_forward: f(m, v), "gemm": layer}
        for fn in ways.values():
            _time(fn, x, 5)
        times = {n: [] for n in ways}
        for _ in range(args.repeats):
            for n, fn in ways.items():
                times[n].append(_time(fn, x, 10))
        conv_us, gemm_us = (1e6 * statistics.median(times[n]) for n in ("conv", "gemm"))
        rows.append({"c_in": c, "c_out": c, "t": t, "kernel": name, "conv_us": conv_us,
                     "gemm_us": gemm_us, "used": "gemm"})  # fmt: skip
        print(f"{c:>5}{c:>6}{t:>3}{name:>5}{conv_us:>8.0f}{gemm_us:>10.0f}"
              f"{conv_us / gemm_us:>7.2f}  gemm")  # fmt: skip
    total = {w: sum(r[f"{w}_us"] for r in rows) for w in ("conv", "gemm")}
    chosen = sum(r[f"{r['used']}_us"] for r in rows)
    print(f"sum: conv {total['conv']:.0f} us, gemm {total['gemm']:.0f} us, as used {chosen:.0f} us"
          f" ({total['conv'] / chosen:.2f}x over conv everywhere)")  # fmt: skip
    out = Path(__file__).parent / "results" / "conv_gemm.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"threads": args.threads, "batch": args.batch, "rows": rows}, indent=2)
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
