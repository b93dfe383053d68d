"""SimpleDP3 against DP3's own code: parameter count and output at the same config.

DP3's SimpleDP3 (``simple_conditional_unet1d.py`` of YanjieZe/3D-Diffusion-Policy, in
../shared/peer/dp3) is a UNet with one residual block per level and one mid block; here it is the
one ConditionalUnet1D with ``blocks_per_level: 1, mid_blocks: 1`` (variant ``simple_dp3``). This
builds both at one config, copies the reference's weights into ours by a name map (the same
parameters under other names; the map is the whole correspondence), and compares the outputs
on one random batch at several diffusion steps. Needs the reference's imports on PYTHONPATH
(../shared/peer/README.md: einops, termcolor, omegaconf).

Usage: PYTHONPATH=$PEER python bench/simple_dp3_peer.py [--down 32,64,128] [--kernel 5]
       [--peer ../shared/peer]  -> a table, and bench/results/simple_dp3_peer.json
"""

from __future__ import annotations

import argparse
import importlib.machinery
import json
import re
import sys
import types
from pathlib import Path

import torch

from core_policy.config import UNetConfig
from core_policy.unet import ConditionalUnet1D

HERE = Path(__file__).resolve().parent
RULES = [  # reference name -> ours, applied in order (regular expressions)
    (r"^diffusion_step_encoder\.", "step_embed."),
    (r"^(down|up)_modules\.(\d+)\.1\.conv\.", None),  # resampling convs: below
    (r"^down_modules\.(\d+)\.0\.", r"down.\1.0."),
    (r"^up_modules\.(\d+)\.0\.", r"up.\1.0."),
    (r"^mid_modules\.(\d+)\.", r"mid.\1."),
    (r"\.blocks\.0\.block\.", ".block1."),
    (r"\.blocks\.1\.block\.", ".block2."),
    (r"\.cond_encoder\.", ".film."),
    (r"\.residual_conv\.", ".skip."),
    (r"^final_conv\.0\.block\.", "final.0."),
    (r"^final_conv\.1\.", "final.1."),
]


def our_name(name: str) -> str:
    m = re.match(r"^(down|up)_modules\.(\d+)\.1\.conv\.(weight|bias)$", name)
    if m:
        return f"{m.group(1)}sample.{m.group(2)}.{m.group(3)}"
    for pattern, repl in RULES:
        if repl is not None:
            name = re.sub(pattern, repl, name)
    return name


def reference_unet(peer: Path, **kw):  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(peer / "dp3"))
    for m in ("pytorch3d", "pytorch3d.ops", "torchvision"):  # imported by the reference, unused
        sys.modules.setdefault(m, types.ModuleType(m))
        sys.modules[m].__spec__ = importlib.machinery.ModuleSpec(m, None)
    from diffusion_policy_3d.model.diffusion.simple_conditional_unet1d import (
        ConditionalUnet1D as Reference,
    )

    return Reference(**kw)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--down", default="32,64,128")
    ap.add_argument("--kernel", type=int, default=5)
    ap.add_argument("--step-embed", type=int, default=128)
    ap.add_argument("--cond", type=int, default=3 * (64 + 64), help="global condition width")
    ap.add_argument("--peer", type=Path, default=HERE.parent.parent / "shared" / "peer")
    args = ap.parse_args()
    down = tuple(int(x) for x in args.down.split(","))
    torch.manual_seed(0)
    ref = reference_unet(
        args.peer, input_dim=4, global_cond_dim=args.cond, diffusion_step_embed_dim=args.step_embed,
        down_dims=list(down), kernel_size=args.kernel, n_groups=8, condition_type="film",
    )  # fmt: skip
    cfg = UNetConfig(
        down_dims=down, kernel_size=args.kernel, n_groups=8, step_embed_dim=args.step_embed,
        blocks_per_level=1, mid_blocks=1,
    )  # fmt: skip
    ours = ConditionalUnet1D(4, args.cond, cfg)
    theirs = {our_name(n): p for n, p in ref.state_dict().items()}
    mine = ours.state_dict()
    assert set(theirs) == set(mine), sorted(set(theirs) ^ set(mine))[:6]
    ours.load_state_dict({k: theirs[k] for k in mine})
    ref.eval(), ours.eval()
    x = torch.randn(16, 8, 4)  # (B, H, A)
    cond = torch.randn(16, args.cond)
    diffs = {}
    with torch.no_grad():
        for t in (0, 37, 99):
            steps = torch.full((16,), t)
            a = ref(x, steps, global_cond=cond)
            b = ours(x, steps, cond)
            diffs[t] = float((a - b).abs().max())
    row = {
        "down_dims": list(down),
        "kernel": args.kernel,
        "params_reference": sum(p.numel() for p in ref.parameters()),
        "params_ours": sum(p.numel() for p in ours.parameters()),
        "max_abs_diff_by_step": diffs,
    }
    print(f"SimpleDP3 UNet, down {down}, kernel {args.kernel}, global cond {args.cond}")
    print(f"{'':<12}{'params':>12}")
    print(f"{'reference':<12}{row['params_reference']:>12,}")
    print(f"{'ours':<12}{row['params_ours']:>12,}")
    print("max |reference - ours| of the output, same weights:", diffs)
    out = HERE / "results" / "simple_dp3_peer.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(row, indent=2))


if __name__ == "__main__":
    main()
