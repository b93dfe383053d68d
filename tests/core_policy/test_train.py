from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from core_policy.config import TrainConfig
from core_policy.train import UnsafeCheckpointError, load_policy, train

from .conftest import tiny_config

pytestmark = [pytest.mark.subprocess]

TC = TrainConfig(epochs=3, batch_size=16, warmup_steps=2, seed=7)


def test_checkpoint_resume_gives_the_identical_next_loss(
    synthetic_zarr: Path, tmp_path: Path
) -> None:
    cfg = tiny_config()
    full: dict[int, float] = {}
    train(cfg, TC, synthetic_zarr, log=lambda m, s: full.__setitem__(s, m["loss"]))

    ckpt_dir = tmp_path / "ckpt"
    stopped: dict[int, float] = {}

    def interrupt(epoch: int, _policy: object) -> None:
        if epoch == 2:
            raise KeyboardInterrupt  # the worker dies right after epoch 2's checkpoint

    with pytest.raises(KeyboardInterrupt):
        train(
            cfg,
            TC,
            synthetic_zarr,
            checkpoint_dir=ckpt_dir,
            log=lambda m, s: stopped.__setitem__(s, m["loss"]),
            on_epoch_end=interrupt,
            checkpoint_every=1,
        )
    # epoch 2's checkpoint is written before the hook: the saved state is epoch 2's
    resumed: dict[int, float] = {}
    result = train(
        cfg,
        TC,
        synthetic_zarr,
        checkpoint_dir=ckpt_dir,
        log=lambda m, s: resumed.__setitem__(s, m["loss"]),
    )
    assert result.resumed_from_epoch == 2
    assert sorted(resumed) == [3]
    assert resumed[3] == full[3]


def test_hooks_and_checkpoint_reload(synthetic_zarr: Path, tmp_path: Path) -> None:
    cfg = tiny_config()
    seen: list[int] = []
    result = train(
        cfg,
        TC,
        synthetic_zarr,
        checkpoint_dir=tmp_path,
        on_epoch_end=lambda e, p: seen.append(e) or {"eval/x": float(e)},
    )
    assert seen == [1, 2, 3] and result.metrics["eval/x"] == 3.0
    assert set(result.metrics) >= {"loss", "loss_diff", "loss_future", "lr"}
    reloaded = load_policy(result.checkpoint)
    obs = {"point_cloud": torch.randn(1, 3, 32, 3), "state": torch.randn(1, 3, 9)}
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    torch.testing.assert_close(
        reloaded.predict_action(obs, g()), result.policy.predict_action(obs, g())
    )


class _Exploit:
    """Unpickling this runs a shell command: what a crafted checkpoint in a shared dir does."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_pickle_checkpoint_is_refused(synthetic_zarr: Path, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    bad = tmp_path / "ckpt"
    bad.mkdir()
    torch.save({"epoch": 1, "model": _Exploit(marker)}, bad / "latest.ckpt")
    with pytest.raises(UnsafeCheckpointError, match="refused"):
        load_policy(bad / "latest.ckpt")
    with pytest.raises(UnsafeCheckpointError, match="refused"):  # resuming reads it too
        train(tiny_config(), TC, synthetic_zarr, checkpoint_dir=bad)
    assert not marker.exists()


def test_non_finite_loss_raises(synthetic_zarr: Path) -> None:
    cfg = tiny_config()
    with pytest.raises(FloatingPointError, match="non-finite loss"):
        train(cfg, TC.model_copy(update={"lr": 1e30, "warmup_steps": 0}), synthetic_zarr)


def test_params_cli_json() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "core_policy.params", "--preset", "cpu_small", "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    rows = json.loads(out)
    names = {r["variant"] for r in rows}
    assert {"dp3", "ours", "no_gate", "all_blocks", "cross_attention"} <= names
    assert all({"variant", "params", "overhead_pct"} <= set(r) for r in rows)
