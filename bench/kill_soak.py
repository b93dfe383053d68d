"""SIGKILL soak of the driver (issue 23): kill `ablate run` at random points until the study
is done, then check that no run was lost, duplicated or left RUNNING, and that every run's loss
history equals that of the same study trained without a kill.

    python bench/kill_soak.py [--kills 10] [--seeds 2] [--epochs 16] [--seed 0]

A tiny MetaWorld study (dp3 and ours x seeds: 4 runs by default) is first trained once
uninterrupted (the reference), then again in a fresh work directory ($ABLATE_WORKDIR in a
temporary directory), each `ablate run` SIGKILLed (the driver, then its process group: Ray's
workers and agents) at a random point, restarted, until ``--kills`` kills have landed; the
last invocation runs to the end. A share of the kills (``--startup-share``) falls anywhere
from the start (Ray and MLflow start-up included), the rest while a run trains: a random while
(up to ``--train-delay`` s) after some run's first new checkpoint. Prints a table and writes bench/results/kill_soak.json. The
study's demo cache is shared by both work directories (built once). Wall time depends on the
machine and its load; the checks do not.

    python bench/kill_soak.py --node [--kills 3] [--seeds 1]

``--node`` soaks a worker NODE instead: a Ray cluster on loopback (a head with no CPUs, so runs
land on a second node with ``--node-cpus``; tests/ablate/_cluster.py), one `ablate run
--address <head> --retries 3` left running, and the worker node's process group SIGKILLed
``--kills`` times, each a random while (up to ``--train-delay`` s) after some run's first new
checkpoint on the node, then started again (after up to ``--restart-delay`` s), until the study
finishes. Writes bench/results/kill_soak_node.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.tiny import tiny_policy  # noqa: E402 - after the path

POLICY = tiny_policy({"trend": {"offsets": [2, 4]}})  # the tests' tiny study policy


def study(seeds: int, epochs: int) -> dict[str, Any]:
    """The tests' tiny study (tests/ablate/conftest.py TINY_STUDY) with more epochs."""
    return {
        "name": "soak",
        "benchmark": {"name": "metaworld", "options": {
            "n_points": 64, "point_cloud": {"width": 48, "height": 48}, "max_demo_steps": 150}},
        "tasks": ["drawer-open-v3"],
        "seeds": list(range(seeds)),
        "policy": POLICY,
        "train": {"epochs": epochs, "batch_size": 32, "warmup_steps": 2},
        "data": {"demos": 2},
        "eval": {"every_epochs": 2, "episodes": 1, "max_steps": 40, "n_envs": 1},
        "variants": [
            {"name": "dp3", "axis": "guidance", "diff": {"policy": {"trend": {"enabled": False}}}},
            {"name": "ours", "axis": "guidance"},
        ],
    }  # fmt: skip


def _driver(spec: Path, workdir: Path, log: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ABLATE_WORKDIR": str(workdir)}
    env.pop("ABLATE_STORAGE", None)
    env.pop("RAY_ADDRESS", None)
    with log.open("a") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "ablate.cli", "run", str(spec), "--max-parallel", "2",
             "--no-progress", *extra],
            cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip


def _kill(driver: subprocess.Popen) -> None:
    """SIGKILL the driver; then, as after a crash, whatever of its session is left (Ray)."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    time.sleep(2)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(driver.pid, signal.SIGKILL)
    for pid in _session(driver.pid):  # anything of its session that left the process group
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _session(sid: int) -> list[int]:
    """Live processes of session ``sid`` (the driver's: start_new_session made it a leader)."""
    out = subprocess.run(["ps", "-eo", "pid=,sid="], capture_output=True, text=True).stdout
    return [int(p) for p, s in (line.split() for line in out.splitlines()) if int(s) == sid]


def _checkpointed_since(workdir: Path, t: float) -> bool:
    """Whether some run wrote a checkpoint after wall time ``t`` (it is training now)."""
    for path in (workdir / "runs").glob("*/latest.ckpt"):
        with contextlib.suppress(OSError):
            if path.stat().st_mtime > t:
                return True
    return False


def _create_store(workdir: Path) -> None:
    """Create the MLflow store before the first kill. A driver SIGKILLed while MLflow creates a
    fresh sqlite store's tables (seconds to tens of seconds on a loaded machine) leaves a store
    no later `ablate run` can open ("table ... already exists"): found by this soak, left to
    the tracking side; the soak measures the kills of a study at work."""
    from mlflow.tracking import MlflowClient

    MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}").search_experiments()


def _runs(workdir: Path) -> list[dict[str, Any]]:
    """Every run of the study in the store (the study's parent run as slot "study"): slot,
    status, tags, loss history."""
    from mlflow.tracking import MlflowClient

    from ablate import vocab

    client = MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}")
    exp = client.get_experiment_by_name("soak")
    out = []
    for run in client.search_runs([exp.experiment_id], max_results=1000):
        tags = run.data.tags
        if tags.get(vocab.TAG_KIND) != vocab.KIND_RUN:
            out.append({"slot": "study", "status": run.info.status})
            continue
        history = client.get_metric_history(run.info.run_id, "loss")
        out.append({
            "slot": f"{tags[vocab.TAG_VARIANT]}/seed{tags[vocab.TAG_SEED]}",
            "status": run.info.status,
            "attempts": int(tags.get(vocab.TAG_ATTEMPTS, 1)),
            "resumed_from": int(tags.get(vocab.TAG_RESUMED_FROM, 0)),
            "loss": {m.step: m.value for m in history},
            "steps": sorted(m.step for m in history),
        })  # fmt: skip
    return sorted(out, key=lambda r: r["slot"])


def _run_to_end(spec: Path, workdir: Path, log: Path, timeout: float = 900) -> float:
    t0 = time.monotonic()
    driver = _driver(spec, workdir, log)
    try:
        code = driver.wait(timeout=timeout)
    finally:
        _kill(driver)
    if code != 0:
        raise SystemExit(f"`ablate run` exited {code}; see {log}")
    return time.monotonic() - t0


def _soak_driver(args: argparse.Namespace, rng: random.Random, spec: Path, soaked: Path,
                 log: Path) -> tuple[list[dict[str, Any]], str]:  # fmt: skip
    """SIGKILL `ablate run` ``--kills`` times, then let a last invocation finish the study."""
    _create_store(soaked)
    kills: list[dict[str, Any]] = []
    while len(kills) < args.kills:
        started, wall_start = time.monotonic(), time.time()
        driver = _driver(spec, soaked, log)
        if rng.random() < args.startup_share:  # anywhere, start-up included
            phase, due = "any", started + rng.uniform(1.0, args.max_delay)
        else:  # while a run trains: after its first new checkpoint, a random while later
            phase, due = "training", None
        while driver.poll() is None and (due is None or time.monotonic() < due):
            if due is None and _checkpointed_since(soaked, wall_start):
                due = time.monotonic() + rng.uniform(0.0, args.train_delay)
            time.sleep(0.1)
        finished = driver.poll() is not None  # the study ended before this kill was due
        _kill(driver)
        if finished:
            break
        kills.append({"phase": phase, "after_s": round(time.monotonic() - started, 1)})
    final_s = _run_to_end(spec, soaked, log)
    phases = {p: sum(k["phase"] == p for k in kills) for p in ("any", "training")}
    return kills, (
        f"{len(kills)} kills ({phases['training']} while a run trained, {phases['any']} at any "
        f"time), at {[k['after_s'] for k in kills]} s after each start (last run {final_s:.0f} s)"
    )


def _training(workdir: Path, since: float, slots: dict[str, str]) -> dict[str, int]:
    """The runs that checkpointed after wall time ``since`` and the last epoch each journaled."""
    out = {}
    for path in (workdir / "runs").glob("*/latest.ckpt"):
        with contextlib.suppress(OSError):
            if path.stat().st_mtime <= since:
                continue
            steps = [0]
            for line in (path.parent / "events.jsonl").read_text().splitlines():
                with contextlib.suppress(ValueError, AttributeError):
                    record = json.loads(line)
                    if record.get("type") == "train":
                        steps.append(int(record["step"]))
            out[slots.get(path.parent.name, path.parent.name)] = max(steps)
    return dict(sorted(out.items()))


def _soak_node(args: argparse.Namespace, rng: random.Random, spec: Path, soaked: Path,
               log: Path) -> tuple[list[dict[str, Any]], str]:  # fmt: skip
    """One `ablate run --address` on a loopback cluster; SIGKILL its worker node ``--kills``
    times while runs train on it, starting the node again each time, until the study ends."""
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from tests.ablate import _cluster as C

    slots = {r.run_key: f"{r.variant}/seed{r.seed}" for r in plan(load_spec(spec))}
    port, head_tmp, node_tmp = C.free_port(), C.short_tmp("rkh"), C.short_tmp("rkw")
    address, nodes_log = f"127.0.0.1:{port}", log.with_name("nodes.log")
    t_cluster = time.monotonic()
    head = C.start_head(port, cpus=0, tmp=head_tmp, log=nodes_log)  # runs land on the node
    node, driver = None, None
    kills: list[dict[str, Any]] = []
    try:
        C.wait_nodes(address, 1)
        node = C.start_node("--address", address, cpus=args.node_cpus, tmp=node_tmp, log=nodes_log)
        C.wait_nodes(address, 2)
        up_s, t0 = time.monotonic() - t_cluster, time.monotonic()
        driver = _driver(spec, soaked, log, "--address", address, "--retries", "3")
        node_started = time.time()
        while len(kills) < args.kills and driver.poll() is None:
            due = None  # a random while after some run's first checkpoint on this node
            while driver.poll() is None and (due is None or time.monotonic() < due):
                if due is None and _checkpointed_since(soaked, node_started):
                    due = time.monotonic() + rng.uniform(0.0, args.train_delay)
                time.sleep(0.1)
            if driver.poll() is not None:
                break
            training = _training(soaked, node_started, slots)
            C.stop_node(node, node_tmp, signal.SIGKILL)
            kills.append({"at_s": round(time.monotonic() - t0, 1),
                          "after_node_start_s": round(time.time() - node_started, 1),
                          "training": training})  # fmt: skip
            time.sleep(rng.uniform(0.0, args.restart_delay))
            node = C.start_node("--address", address, cpus=args.node_cpus, tmp=node_tmp,
                                log=nodes_log)  # fmt: skip
            node_started = time.time()
        code = driver.wait(timeout=1800)
        study_s = time.monotonic() - t0
    finally:
        if driver is not None:
            _kill(driver)
        for proc, tmp in ((node, node_tmp), (head, head_tmp)):
            if proc is not None:
                C.stop_node(proc, tmp)
            shutil.rmtree(tmp, ignore_errors=True)
    if code != 0:
        raise SystemExit(
            f"`ablate run --address` exited {code}; see bench/results/kill_soak_node.log"
        )
    return kills, (
        f"{len(kills)} node kills at {[k['at_s'] for k in kills]} s into the study, hitting "
        f"{[k['training'] for k in kills]} (run: last epoch journaled); cluster up in "
        f"{up_s:.0f} s, study {study_s:.0f} s"
    )


def _check(expected: list[dict[str, Any]], got: list[dict[str, Any]], epochs: int
           ) -> tuple[list[dict[str, Any]], list[str], list[str], list[str], bool]:  # fmt: skip
    """Rows per soaked run against the reference; lost and duplicated slots; study run status."""
    parents = [r["status"] for r in got if r["slot"] == "study"]
    expected = [r for r in expected if r["slot"] != "study"]
    got = [r for r in got if r["slot"] != "study"]
    by_slot = {r["slot"]: r for r in expected}
    rows, ok = [], True
    slots = [r["slot"] for r in got]
    for run in got:
        ref = by_slot.get(run["slot"], {})
        row = {
            "slot": run["slot"], "status": run["status"], "attempts": run["attempts"],
            "resumed_from": run["resumed_from"], "steps_once": run["steps"] == list(range(1, epochs + 1)),
            "final_loss": run["loss"].get(epochs), "reference": ref.get("loss", {}).get(epochs),
            "same_history": run["loss"] == ref.get("loss"),
        }  # fmt: skip
        ok &= row["status"] == "FINISHED" and row["steps_once"] and row["same_history"]
        rows.append(row)
    lost = sorted(set(by_slot) - set(slots))
    duplicated = sorted({s for s in slots if slots.count(s) > 1})
    ok &= not lost and not duplicated and parents == ["FINISHED"]
    return rows, lost, duplicated, parents, ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--node", action="store_true", help="kill a worker node, not the driver")
    parser.add_argument("--kills", type=int, default=None, help="default 10 (--node: 3)")
    parser.add_argument("--seeds", type=int, default=None, help="default 2 (--node: 1)")
    parser.add_argument("--epochs", type=int, default=16)
    parser.add_argument("--max-delay", type=float, default=25.0, help="latest kill, s after start")
    parser.add_argument(
        "--startup-share",
        type=float,
        default=0.3,
        help="share of kills at any time from start (the rest while training)",
    )
    parser.add_argument("--train-delay", type=float, default=None,
                        help="latest kill, s after a run's first new checkpoint (2; --node: 6)")  # fmt: skip
    parser.add_argument("--restart-delay", type=float, default=5.0,
                        help="--node: longest pause before the killed node starts again")  # fmt: skip
    parser.add_argument("--node-cpus", type=int, default=2, help="--node: the worker node's CPUs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.kills = args.kills if args.kills is not None else (3 if args.node else 10)
    args.seeds = args.seeds if args.seeds is not None else (1 if args.node else 2)
    if args.train_delay is None:
        args.train_delay = 6.0 if args.node else 2.0
    rng = random.Random(args.seed)
    name = "kill_soak_node" if args.node else "kill_soak"
    tmp = Path(tempfile.mkdtemp(prefix="ablate-soak-"))
    spec = tmp / "soak.yaml"
    spec.write_text(yaml.safe_dump(study(args.seeds, args.epochs), sort_keys=False))
    reference, soaked, log = tmp / "reference", tmp / "soaked", tmp / "drivers.log"
    try:
        ref_s = _run_to_end(spec, reference, log)
        (soaked / "data").parent.mkdir(parents=True)
        shutil.copytree(reference / "data", soaked / "data")  # the demo cache, not run state
        t0 = time.monotonic()
        soak = _soak_node if args.node else _soak_driver
        kills, summary = soak(args, rng, spec, soaked, log)
        soak_s = time.monotonic() - t0
        expected, got = _runs(reference), _runs(soaked)
    finally:
        kept = {log: f"{name}.log", log.with_name("nodes.log"): f"{name}.nodes.log"}
        for path, kept_as in kept.items():
            with contextlib.suppress(OSError):
                shutil.copyfile(path, ROOT / "bench" / "results" / kept_as)
        shutil.rmtree(tmp, ignore_errors=True)

    rows, lost, duplicated, parents, ok = _check(expected, got, args.epochs)
    ok &= len(kills) >= args.kills
    print(f"{'run':<12} {'status':<9} {'attempts':>8} {'resumed':>8} {'final loss':>12} "
          f"{'reference':>12} {'same':>5}")  # fmt: skip
    for r in rows:
        print(f"{r['slot']:<12} {r['status']:<9} {r['attempts']:>8} {r['resumed_from']:>8} "
              f"{r['final_loss']:>12.6f} {r['reference']:>12.6f} "
              f"{r['same_history'] and r['steps_once']!s:>5}")  # fmt: skip
    print(f"{summary}; lost {lost or 'none'}, duplicated {duplicated or 'none'}, study run "
          f"{parents}; reference {ref_s:.0f} s, soak {soak_s:.0f} s: {'PASS' if ok else 'FAIL'}")  # fmt: skip
    out = ROOT / "bench" / "results" / f"{name}.json"
    out.write_text(json.dumps({
        "kills": kills, "runs": rows, "lost": lost, "duplicated": duplicated, "ok": ok,
        "study_run": parents, "summary": summary,
        "reference_s": round(ref_s, 1), "soak_s": round(soak_s, 1), "args": vars(args),
    }, indent=1) + "\n")  # fmt: skip
    print(f"wrote {out.relative_to(ROOT)}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
