"""TEST-ONLY: a run-state holder in its own process, for the lease tests' real signals.

``python -m tests.ablate.execution._holder commit <location>`` takes the run's state (lease and
journal fence, as a worker does) and commits a new tiny checkpoint generation every 0.2 s,
printing ``committed <n>`` after each; it exits 3 printing ``lost`` once its lease is lost,
and keeps trying through storage errors (printing ``error``). ``hold <location>`` only holds
the lease, printing ``held``. Storage and ttl come from the environment, as on a node.
"""

from __future__ import annotations

import hashlib
import sys
import time

from ablate.execution.lease import LeaseLostError, hold_run
from ablate.execution.run_state import CHECKPOINT, open_run_state


def commit(location: str) -> int:
    import core_policy.checkpoint  # noqa: F401 - torch imported before the lease, as in a worker

    with open_run_state(location) as state:
        print("held", flush=True)
        n = 0
        while True:
            n += 1
            path = state.dir / CHECKPOINT
            path.write_bytes(f"generation {n}".encode())
            state.record_checkpoint(n, hashlib.sha256(path.read_bytes()).hexdigest())
            try:
                state.on_checkpoint(n, path)
            except LeaseLostError as e:
                print(f"lost: {e}", flush=True)
                return 3
            except Exception as e:  # storage unreachable: a worker would fail its upload
                print(f"error: {type(e).__name__}", flush=True)
            else:
                print(f"committed {n}", flush=True)
            time.sleep(0.2)


def hold(location: str) -> int:
    with hold_run(location):
        print("held", flush=True)
        time.sleep(600)
    return 0


if __name__ == "__main__":
    mode, location = sys.argv[1:3]
    sys.exit(commit(location) if mode == "commit" else hold(location))
