"""What `ablate report` can refuse before it reads anything: a bad checkpoint rule, a work
directory without a tracking store. Light on purpose (no MLflow, pandas or plotting), so that
the command says so at once; ablate.report.build checks the same through these functions."""

from __future__ import annotations

from collections.abc import Sequence

from ablate.rules import CheckpointRule, CheckpointRuleError, ReportError
from ablate.workdir import Workdir

FORMATS = ("md", "csv", "tex")


def check_rule(checkpoint: str | None) -> None:
    """``--checkpoint``'s rule parses, or a ReportError that names the option."""
    if checkpoint is not None:
        try:
            CheckpointRule.parse(checkpoint)
        except CheckpointRuleError as e:
            raise ReportError(f"--checkpoint: {e}") from None


def check_store(workdir: Workdir) -> None:
    """A report over a work directory needs its tracking store."""
    if not workdir.store_exists:
        raise ReportError(f"no tracking store in {workdir.root}: run `ablate run SPEC` first")


def parse_formats(text: str | Sequence[str]) -> tuple[str, ...]:
    """``--format md,csv`` -> ("md", "csv"); an unknown one is a ReportError naming them."""
    items = [f.strip().lower() for f in (text.split(",") if isinstance(text, str) else text)]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise ReportError(f"unknown format(s) {bad}; choose from {','.join(FORMATS)}")
    return tuple(dict.fromkeys(items))
