"""Does torch.compile pay for sampling? Eager vs compiled UNet inside predict_action.

The policy is ``cpu_small`` (dp3 unless --variant); the compiled side wraps the UNet in
``torch.compile(dynamic=False)`` (SameConv1d traces as a plain convolution under the compiler)
and samples through it exactly as predict_action does. Prints the one-off compile time per
batch size, the per-call medians of both (interleaved) and the number of predict_action calls
after which the compile has paid for itself. Compare with how many calls an evaluation makes
(the quickstart's run: about 75 at batch 5).

    python bench/compile_predict.py [--variant dp3] [--threads 2] [--batches 1 5] [--repeats 15]
Writes bench/results/compile_predict.json.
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
from bench.policy_speed import _batch
from core_policy.policy import MTGPolicy
from core_policy.variants import ARCHITECTURE_VARIANTS, GUIDANCE_VARIANTS, preset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", default="dp3")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 5])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = preset("cpu_small", {**GUIDANCE_VARIANTS, **ARCHITECTURE_VARIANTS}[args.variant])
    eager = MTGPolicy(cfg).eval()
    compiled = MTGPolicy(cfg).eval()
    compiled.load_state_dict(eager.state_dict())
    unet = compiled.unet
    assert unet is not None, "a UNet variant"
    compiled.unet = torch.compile(unet, dynamic=False)
    rows = []
    for b in args.batches:
        obs = {k: v[:b] for k, v in _batch(cfg, max(args.batches))["obs"].items()}
        noise = torch.randn(b, cfg.horizon.horizon, cfg.action_dim)
        t0 = time.perf_counter()
        out_c = compiled.predict_action(obs, noise=noise)
        compile_s = time.perf_counter() - t0
        diff = float((out_c - eager.predict_action(obs, noise=noise)).abs().max())
        times: dict[str, list[float]] = {"eager": [], "compiled": []}
        for _ in range(args.repeats + 2):
            for name, pol in (("eager", eager), ("compiled", compiled)):
                t0 = time.perf_counter()
                pol.predict_action(obs, noise=noise)
                times[name].append(time.perf_counter() - t0)
        med = {k: 1e3 * statistics.median(v[2:]) for k, v in times.items()}
        saved = med["eager"] - med["compiled"]
        rows.append({"batch": b, "compile_s": compile_s, "eager_ms": med["eager"],
                     "compiled_ms": med["compiled"], "speedup": med["eager"] / med["compiled"],
                     "break_even_calls": compile_s * 1e3 / saved if saved > 0 else None,
                     "max_abs_diff": diff})  # fmt: skip
    print(f"{args.variant} cpu_small, {args.threads} threads, 10 DDIM steps, "
          f"median of {args.repeats}")  # fmt: skip
    print(f"{'batch':>5}{'compile s':>11}{'eager ms':>10}{'compiled':>10}{'speedup':>9}"
          f"{'break-even calls':>18}{'max |diff|':>12}")  # fmt: skip
    for r in rows:
        be = f"{r['break_even_calls']:.0f}" if r["break_even_calls"] else "never"
        print(f"{r['batch']:>5}{r['compile_s']:>11.1f}{r['eager_ms']:>10.1f}"
              f"{r['compiled_ms']:>10.1f}{r['speedup']:>9.2f}{be:>18}{r['max_abs_diff']:>12.2e}")  # fmt: skip
    path = Path(__file__).parent / "results" / "compile_predict.json"
    path.write_text(json.dumps({"variant": args.variant, "threads": args.threads, "rows": rows},
                               indent=2))  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
