"""Leaf types every part of ablate shares: the checkpoint rule and the report's stated prior.

They stand here, importing nothing of ablate, so that the spec (which validates a rule), the
planner (which states the prior) and the report (which applies both) share one definition
without the spec or the planner importing the report.

Checkpoint rules: which evaluated epoch(s) of a run count as its result on a task. Papers in
this field disagree here and the choice moves numbers by several points: DP3 reports the mean
of the best 5 evaluations over training, others a fixed epoch or the last one. The rule is
therefore a value that is parsed from a string (spec, parent-run tag or CLI) and named in every
table and caption, never an implicit default hidden in code.

Rules (string form):
    last            the highest evaluated epoch of a finished run
    epoch:N         exactly epoch N (a cell without an evaluation at N is missing, not nearest)
    best_k_mean:K   per run and task, the mean success of the K best evaluated epochs (DP3);
                    runs with fewer than K evaluations use all they have (reported in notes)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal


class UnknownStudyError(LookupError):
    """No run carries the requested study tag; ``found`` lists the studies that do exist."""

    def __init__(self, study: str, found: list[str]):
        self.study, self.found = study, found
        listing = ", ".join(found) if found else "none"
        super().__init__(f"unknown study {study!r}; studies in this tracking store: {listing}")


class ReportError(Exception):
    """A report that cannot be made (or a study that cannot be named); the message says why
    and what exists instead."""


# Seed-to-seed SD of a run's success when a design cannot measure it (one seed per cell).
DEFAULT_SEED_SD = 0.10

RuleKind = Literal["last", "epoch", "best_k_mean"]
DEFAULT_RULE = "last"
_RULE_RE = re.compile(r"^\s*(last|epoch|best_k_mean)\s*(?::\s*(\d+)\s*)?$")


class CheckpointRuleError(ValueError):
    """A checkpoint rule string that cannot be parsed."""


@dataclass(frozen=True)
class CheckpointRule:
    """A parsed checkpoint rule; ``str(rule)`` gives back its canonical string."""

    kind: RuleKind
    value: int | None = None

    @classmethod
    def parse(cls, text: str | CheckpointRule | None) -> CheckpointRule:
        if isinstance(text, CheckpointRule):
            return text
        text = DEFAULT_RULE if text is None or not str(text).strip() else str(text)
        m = _RULE_RE.match(text)
        if not m:
            raise CheckpointRuleError(
                f"unknown checkpoint rule {text!r}; expected 'last', 'epoch:N' or 'best_k_mean:K'"
            )
        kind, value = m.group(1), m.group(2)
        if kind == "last":
            if value is not None:
                raise CheckpointRuleError(f"'last' takes no value, got {text!r}")
            return cls("last")
        if value is None or int(value) < (1 if kind == "best_k_mean" else 0):
            raise CheckpointRuleError(f"{kind} needs a positive integer, e.g. '{kind}:5'")
        return cls(kind, int(value))  # type: ignore[arg-type]

    def __str__(self) -> str:
        return self.kind if self.value is None else f"{self.kind}:{self.value}"

    def describe(self) -> str:
        """The phrase every table caption carries, e.g. 'checkpoint: mean of best 5 evaluations'."""
        if self.kind == "last":
            return "checkpoint: last evaluation"
        if self.kind == "epoch":
            return f"checkpoint: epoch {self.value}"
        return f"checkpoint: mean of best {self.value} evaluations"

    @property
    def needs_finished_run(self) -> bool:
        """'last' and 'best of K' depend on the whole training history, so only finished runs
        qualify; a fixed epoch is final once evaluated, even in a run still training."""
        return self.kind != "epoch"
