"""What became of each planned run, and how a study names a run (light: no MLflow, no Ray)."""

from __future__ import annotations

from dataclasses import dataclass

from ablate.plan.runs import RunSpec


@dataclass
class Outcome:
    run: RunSpec
    status: str  # finished | cached | failed | killed
    mlflow_run_id: str | None = None
    detail: str = ""
    seconds: float = 0.0  # time inside run_one (trained runs only)


def slot_of(run: RunSpec) -> tuple[str, str, int, str]:
    """How a study identifies a child run: (variant, task, seed, run_key)."""
    return (run.variant, run.task, run.seed, run.run_key)
