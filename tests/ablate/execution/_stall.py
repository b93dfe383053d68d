"""TEST-ONLY: a Ray worker_process_setup_hook that makes the attempt running on the node with
the custom resource ``isolated`` stop at the end of epoch ``$ABLATE_TESTS_STALL_EPOCH`` (after
that epoch's checkpoint, before its evaluation) until the test kills the node. Attempts elsewhere are untouched."""

from __future__ import annotations

import os
import time
from typing import Any

_VAR = "ABLATE_TESTS_STALL_EPOCH"


def _stall(run: Any, epoch: int) -> None:
    import ray

    if str(epoch) != os.environ.get(_VAR):
        return
    if ray.get_runtime_context().get_assigned_resources().get("isolated"):
        time.sleep(3600)  # the test kills this node meanwhile


def install() -> None:
    from ablate.execution import worker

    if _stall not in worker.EPOCH_HOOKS:
        worker.EPOCH_HOOKS.append(_stall)
