"""Bit-identity of a core_policy refactor: every variant, old checkout vs this one, torch.equal.

    python bench/refactor_identity.py [--old /tmp/wt-old] [--new .]

Finished runs and their checkpoints stay valid only if a refactor changes no number: the same
parameters drawn in the same RNG order at init, the same ``parameters()`` order (AdamW, gradient
clipping and EMA iterate it; checkpoints index optimizer state by it), the same state_dict keys,
and the same RNG draws in compute_loss and predict_action. For each checkout this script starts a
fresh interpreter with ``PYTHONPATH=<checkout>`` (cwd outside both, so neither shadows the other)
that, per variant at a tiny config: seeds ``torch.manual_seed(0)``, builds the policy, fits its
normalizer on fixed random data, runs 3 steps of ``core_policy.train.make_train_step`` (fused
AdamW, clipping, EMA) on fixed random batches and one ``predict_action`` with a fixed generator,
and saves everything. The parent compares the two saves exactly (``torch.equal``, float ``==``):
initial and trained state_dicts (keys and order too), parameter order, per-step metrics, EMA
shadows, optimizer state, sampled actions and the global RNG state at the end (no extra or
missing draw anywhere). Prints a table and writes bench/results/refactor_identity.json.

Only APIs both sides have are used (core_policy.variants.preset and the variant tables,
MTGPolicy, compute_loss through make_train_step, predict_action).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "refactor_identity.json"

TINY: dict[str, Any] = {  # tests/core_policy/conftest.py's TINY, plus a tiny ACT
    "unet": {"down_dims": [16, 32], "step_embed_dim": 16, "n_groups": 4},
    "encoder": {
        "point_hidden": [16, 32],
        "point_out_dim": 16,
        "state_hidden": 16,
        "state_out_dim": 16,
    },
    "trend": {"hidden_dim": 32, "latent_dim": 32, "psi_dim": 16, "attn_heads": 4},
    "n_points": 32,
    "act": {
        "d_model": 32,
        "n_heads": 4,
        "enc_layers": 1,
        "dec_layers": 2,
        "cvae_layers": 1,
        "ff_dim": 64,
        "latent_dim": 8,
    },
}
_MIXED = {"task_embedding": {"n_tasks": 3, "dim": 8}}
_SMALL_SIMPLE = {  # simple_dp3's structure (one block per level, one mid block) at tiny widths
    "unet": {"down_dims": [16, 32, 64], "step_embed_dim": 16},
    "encoder": {"point_out_dim": 16},
}
# name -> (variant in core_policy.variants, extra diff applied after it)
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    **{
        v: (v, {})
        for v in (
            "dp3",
            "ours",
            "no_gate",
            "diffusion_predictor",
            "no_input_norm",
            "no_future_loss",
            "explicit_points",
            "all_blocks",
            "cross_attention",
            "act",
            "act_trend",
        )
    },
    "simple_dp3": ("simple_dp3", _SMALL_SIMPLE),
    "dp3_mixed": ("dp3", _MIXED),
    "ours_mixed": ("ours", _MIXED),
    "ours_epsilon": ("ours", {"diffusion": {"prediction_type": "epsilon"}}),
    "act_mixed": ("act", _MIXED),
    "act_trend_mixed": ("act_trend", _MIXED),
    "act_ensemble": ("act", {"act": {"temporal_ensemble": True}, "horizon": {"n_action": 1}}),
}
STEPS, BATCH = 3, 8


# --- child: one checkout ----------------------------------------------------------------------
def _config(name: str) -> Any:
    from core_policy import variants as v

    variant, extra = CASES[name]
    table = {**v.GUIDANCE_VARIANTS, **v.INJECTION_VARIANTS, **v.ARCHITECTURE_VARIANTS}
    return v.preset("cpu_small", v.deep_merge(v.deep_merge(TINY, table[variant]), extra))


def _batch(cfg: Any, g: torch.Generator, b: int) -> dict[str, Any]:
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    obs = {
        "point_cloud": torch.rand(b, n, cfg.n_points, 3, generator=g) * 2 - 0.5,  # (B, N, P, 3)
        "state": torch.randn(b, n, cfg.state_dim, generator=g),  # (B, N, D_s)
    }
    if cfg.task_embedding.n_tasks:
        obs["task_id"] = torch.randint(0, cfg.task_embedding.n_tasks, (b,), generator=g)  # (B,)
    return {
        "obs": obs,
        "action": torch.randn(b, h, cfg.action_dim, generator=g) * 0.7,  # (B, H, A)
        "future": torch.randn(b, len(cfg.trend.offsets), 2, 4, generator=g),  # (B, K, 2, 4)
    }


def _run_case(name: str) -> dict[str, Any]:
    from core_policy.config import TrainConfig
    from core_policy.policy import MTGPolicy
    from core_policy.train import make_train_step

    cfg = _config(name)
    g = torch.Generator().manual_seed(1234)
    fit = _batch(cfg, g, 64)
    torch.manual_seed(0)
    policy = MTGPolicy(cfg)
    policy.normalizer.fit(
        {
            "action": fit["action"].flatten(0, 1),
            "state": fit["obs"]["state"].flatten(0, 1),
            "point_cloud": fit["obs"]["point_cloud"].reshape(-1, 3),
        }
    )
    init = {k: v.clone() for k, v in policy.state_dict().items()}
    names = [n for n, _ in policy.named_parameters()]
    tc = TrainConfig(lr=1e-3, warmup_steps=0, epochs=1, grad_clip=1.0, seed=0)
    step = make_train_step(policy, tc)
    batches = [_batch(cfg, g, BATCH) for _ in range(STEPS)]
    policy.train()
    metrics = [step(batch) for batch in batches]
    policy.eval()
    obs = _batch(cfg, g, 2)["obs"]
    episode = torch.tensor([[11, 0], [12, 0]])  # (B, 2) [seed, step]: only ensembling reads it
    kwargs = {"episode": episode} if getattr(policy, "wants_episode", False) else {}
    actions = [policy.predict_action(obs, generator=torch.Generator().manual_seed(5), **kwargs)]
    if kwargs:  # a second call, so the ensembler averages two chunks
        kwargs["episode"] = episode + torch.tensor([0, 1])
    actions.append(policy.predict_action(obs, generator=torch.Generator().manual_seed(6), **kwargs))
    return {
        "params": sum(p.numel() for p in policy.parameters()),
        "parameter_names": names,
        "init": init,
        "metrics": metrics,
        "trained": policy.state_dict(),
        "ema": [t.clone() for t in step.ema.shadow_params] if step.ema is not None else [],
        "optimizer": step.optimizer.state_dict()["state"],
        "actions": actions,
        "rng": torch.get_rng_state(),
    }


def child(out: Path, cases: list[str]) -> None:
    import core_policy

    torch.set_num_threads(1)
    results = {name: _run_case(name) for name in cases}
    torch.save({"core_policy": str(Path(core_policy.__file__).parent), "cases": results}, out)


# --- parent: compare --------------------------------------------------------------------------
def _run_side(root: Path, out: Path, cases: list[str]) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(root.resolve())}
    subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", str(out), "--cases", *cases],
        env=env,
        cwd=tempfile.gettempdir(),  # neither checkout on sys.path but through PYTHONPATH
        check=True,
    )
    data = torch.load(out, weights_only=False)
    expected = root.resolve() / "core_policy"
    if Path(data["core_policy"]).resolve() != expected:
        raise SystemExit(f"child imported {data['core_policy']}, expected {expected}")
    return data["cases"]


def _same_tensors(a: Any, b: Any) -> bool:
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return (
            isinstance(a, torch.Tensor)
            and isinstance(b, torch.Tensor)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and torch.equal(a, b)
        )
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(_same_tensors(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same_tensors(x, y) for x, y in zip(a, b, strict=True))
    return a == b


CHECKS = ("parameter_names", "init", "metrics", "trained", "ema", "optimizer", "actions", "rng")


def compare(old: dict[str, Any], new: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for name in new:
        a, b = old[name], new[name]
        row: dict[str, Any] = {"variant": name, "params": b["params"]}
        row |= {check: _same_tensors(a[check], b[check]) for check in CHECKS}
        row["identical"] = all(row[check] for check in CHECKS) and a["params"] == b["params"]
        row["loss_old"] = [m["loss"] for m in a["metrics"]]
        row["loss_new"] = [m["loss"] for m in b["metrics"]]
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", type=Path, default=Path("/tmp/wt-old"))
    parser.add_argument("--new", type=Path, default=ROOT)
    parser.add_argument(
        "--out", type=Path, default=RESULTS, help="JSON results (default: %(default)s)"
    )
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        child(args.child, args.cases)
        return
    with tempfile.TemporaryDirectory() as tmp:
        old = _run_side(args.old, Path(tmp) / "old.pt", args.cases)
        new = _run_side(args.new, Path(tmp) / "new.pt", args.cases)
    rows = compare(old, new)
    short = {"parameter_names": "order", "optimizer": "optim"}
    head = ["variant", "params", *[short.get(c, c) for c in CHECKS], "identical"]
    print(f"old {args.old.resolve()}  new {args.new.resolve()}  ({STEPS} steps, batch {BATCH})")
    print(f"{head[0]:<20}{head[1]:>9}" + "".join(f"{h:>10}" for h in head[2:]))
    for r in rows:
        marks = "".join(f"{'yes' if r[c] else 'NO':>10}" for c in (*CHECKS, "identical"))
        print(f"{r['variant']:<20}{r['params']:>9}{marks}")
    n_same = sum(r["identical"] for r in rows)
    print(f"{n_same}/{len(rows)} variants bit-identical")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"old": str(args.old.resolve()), "new": str(args.new.resolve()), "rows": rows}
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")
    if n_same != len(rows):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
