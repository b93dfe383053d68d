"""Evaluators kept from one run to the next in a worker process.

Building a MetaWorld env costs ~1.6 s here (``gymnasium.make`` of MT1 plus the camera), and a
run builds one per evaluation slot and task: 60 for a six-task study with ten envs per task,
more than a minute and a half of every run. An env replays any episode seed exactly from its
reset (tests/core_policy/test_envs_metaworld_reset.py), so a worker process that already holds
the evaluators of a task hands them to its next run instead of building new ones, as it already
does from one evaluation epoch to the next inside a run.

The pool holds at most the evaluators of the last finished run (what it did not reuse is
closed), so a worker's memory stays that of one run. After a failed run they are closed, not
kept: an env that raised is not trusted with another run.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

Key = tuple[str, str, str]  # benchmark name, its options (JSON), task


def evaluator_key(benchmark: str, options: dict[str, Any], task: str) -> Key:
    return benchmark, json.dumps(options, sort_keys=True, default=str), task


def close_evaluator(evaluator: Any) -> None:
    close = getattr(evaluator, "close", None)
    if callable(close):
        close()


class EvaluatorPool:
    def __init__(self) -> None:
        self._held: dict[Key, Any] = {}

    def take(self, key: Key, build: Callable[[], Any]) -> Any:
        """The pooled evaluator of ``key`` (then no longer pooled), else ``build()``."""
        return self._held.pop(key) if key in self._held else build()

    def release(self, evaluators: dict[Key, Any], *, keep: bool) -> None:
        """A run is done with ``evaluators``: hold them for the next run (``keep``, after a
        success) or close them (after a failure); what was held before is closed either way."""
        self.clear()
        if keep:
            self._held = {k: v for k, v in evaluators.items() if v is not None}
        else:
            for evaluator in evaluators.values():
                close_evaluator(evaluator)

    def clear(self) -> None:
        for evaluator in self._held.values():
            close_evaluator(evaluator)
        self._held = {}

    def held(self) -> dict[Key, Any]:
        return dict(self._held)


POOL = EvaluatorPool()  # this process's; Ray reuses worker processes across runs
