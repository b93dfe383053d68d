"""Which runs a report stands on: exactly the run keys its spec plans, nothing else.

A study's name outlives its configuration: edit the spec (more epochs, a seed dropped), run it
again, interrupt it, and the store holds runs of both. The run key says which run belongs to
which, so a report plans its spec and keeps exactly those (variant, run key) slots: runs of the
same study with other keys are left out and counted, planned runs the store lacks are listed.
Without that, an old configuration's FINISHED seed would stand beside the new one unmarked.

The spec is the one given to `ablate report SPEC`, else the plan a records bundle was exported
under (its run keys at the code version that trained them), else the one the study's latest
`ablate run` recorded on its parent run (``spec.yaml``); a study with none (an old store) is
reported whole, and the caption says so. `--all-configs` asks for the whole study on purpose:
one run per variant, configuration, task and seed; a variant with runs of several
configurations gets one column per configuration (the planned one keeps the variant's name, the
others are named by their configuration key), never a mean over two. Planning needs no training
and no torch (parameter counts come from the on-disk cache of ablate.plan).

Here, in tracking, because both `ablate report` and `ablate export` stand on exactly these runs.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from ablate import vocab
from ablate.spec.errors import SpecError
from ablate.tracking.reader import StudyReader, config_difference, config_key
from ablate.tracking.results import StudyInfo, latest_attempts

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec
    from ablate.tracking.studies import SpecHints

log = logging.getLogger(__name__)

RECORDED = "the spec recorded at the study's latest `ablate run`"


PlannedRun = vocab.PlannedRun


@dataclass
class Scope:
    """The plan a report is restricted to (none: the whole study), and what that left out."""

    study: str
    source: Literal["spec", "recorded", "records", "all"]
    description: str  # what the plan is, for the caption
    planned: list[PlannedRun] | None = None  # None: no plan, every run of the study
    tasks: list[str] = field(default_factory=list)  # the planned tasks, in spec order
    digest: str | None = None  # of the spec the plan comes from
    all_configs: bool = False
    left_out: list[vocab.RunRecord] = field(default_factory=list)  # one per (variant, run key)
    absent: list[PlannedRun] = field(default_factory=list)  # planned, no run in the store
    unfinished: list[tuple[PlannedRun, str]] = field(default_factory=list)  # with its status
    outside: list[str] = field(default_factory=list)  # --all-configs: shown keys not planned
    spec: StudySpec | None = None  # the spec the plan comes from (changes.md reads its variants)
    # --all-configs: label of a configuration's column -> how it differs from the variant's own
    configurations: dict[str, str] = field(default_factory=dict)

    @property
    def restricts(self) -> bool:
        return self.planned is not None and not self.all_configs

    def apply(self, records: Sequence[vocab.RunRecord]) -> list[vocab.RunRecord]:
        """Every attempt of the study -> the runs to report (one per identity), oldest first.

        Imported (published) runs are never part of a plan and always kept. A planned run
        takes its axis from the plan: the axis is a presentation choice, not run identity.
        """
        if not self.restricts:
            kept = self._every_configuration(records)
            if self.planned is not None:
                slots = {p.slot for p in self.planned}
                self.outside = sorted(
                    {
                        r.run_key
                        for r in kept
                        if not r.imported and (r.variant, r.run_key) not in slots
                    }
                )
            return kept
        assert self.planned is not None
        by_slot = {p.slot: p for p in self.planned}
        chosen, left = [], []
        for rec in records:
            planned = None if rec.imported else by_slot.get((rec.variant, rec.run_key))
            if rec.imported:
                chosen.append(rec)
            elif planned is None:
                left.append(rec)
            else:
                chosen.append(dataclasses.replace(rec, axis=planned.axis))
        kept = latest_attempts(chosen)
        latest = {(r.variant, r.run_key): r for r in left}  # the latest attempt of each
        self.left_out = list(latest.values())
        status = {(r.variant, r.run_key): r.status for r in kept if not r.imported}
        self.absent = [p for p in self.planned if p.slot not in status]
        self.unfinished = [
            (p, status.get(p.slot, "absent"))
            for p in self.planned
            if status.get(p.slot) != "FINISHED"
        ]
        return kept

    def _every_configuration(self, records: Sequence[vocab.RunRecord]) -> list[vocab.RunRecord]:
        """--all-configs (or no plan): the latest attempt per variant, configuration, task and
        seed. A variant with runs of several configurations gets one column per configuration:
        the planned one (else the newest) keeps the variant's name, each other is named
        ``variant @<configuration key>`` and said in the caption, so that no mean ever pools
        two configurations."""
        by_config: dict[tuple[str, str | None], list[vocab.RunRecord]] = {}
        for rec in records:
            key = None if rec.imported else config_key(rec)
            by_config.setdefault((rec.variant, key), []).append(rec)
        configs: dict[str, list[str | None]] = {}
        for variant, key in by_config:
            configs.setdefault(variant, []).append(key)
        planned_keys = {p.run_key for p in self.planned or ()}
        renamed: dict[tuple[str, str | None], str] = {}
        for variant, keys in configs.items():
            if len(keys) < 2:
                continue
            newest = {k: max(r.start_time or 0 for r in by_config[(variant, k)]) for k in keys}
            planned = [
                k for k in keys if any(r.run_key in planned_keys for r in by_config[(variant, k)])
            ]
            primary = planned[0] if planned else max(keys, key=lambda k: newest[k])
            ref = by_config[(variant, primary)][-1].config
            for k in keys:
                if k == primary:
                    continue
                label = f"{variant} @{(k or 'unrecorded')[:8]}"
                renamed[(variant, k)] = label
                change = config_difference(ref, by_config[(variant, k)][-1].config)
                self.configurations[label] = (
                    "; ".join(change[:4])
                    + (f"; and {len(change) - 4} more" if len(change) > 4 else "")
                    or "the same configuration under another run key"
                )
        out = []
        for rec in records:
            label = renamed.get((rec.variant, None if rec.imported else config_key(rec)))
            out.append(dataclasses.replace(rec, variant=label) if label else rec)
        return latest_attempts(out)

    @staticmethod
    def original(record: vocab.RunRecord) -> vocab.RunRecord:
        """A reported record with its own variant name (a --all-configs column renames it;
        the run's variant tag keeps the name it was trained under)."""
        variant = record.tags.get(vocab.TAG_VARIANT)
        if variant is None or variant == record.variant or record.imported:
            return record
        return dataclasses.replace(record, variant=variant)

    def progress(self) -> str | None:
        """'Interim: k of n planned runs finished (...)' while the plan is unfinished."""
        if self.planned is None or not self.unfinished:
            return None
        counts = Counter("not started" if s == "absent" else s for _, s in self.unfinished)
        done = len(self.planned) - len(self.unfinished)
        rest = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        return (
            f"INTERIM: {done} of {len(self.planned)} planned runs finished ({rest}); "
            f"every number here can change as the rest finish"
        )

    def caption(self) -> str:
        """One sentence for every caption: which configuration, and what was left out."""
        if self.all_configs:
            parts = [
                "Configuration: every configuration of this study (--all-configs): for each "
                "variant, configuration, task and seed the latest finished run, whatever its "
                "run key"
            ]
            parts += [
                f"column {label} is another configuration of {label.split(' @')[0]} ({change})"
                for label, change in self.configurations.items()
            ]
            if self.planned is not None:
                n = len(self.outside)
                parts.append(
                    f"{n} of the run keys shown {'is' if n == 1 else 'are'} not in the plan of "
                    f"{self.description}"
                )
        else:
            parts = [f"Configuration: {self.description}"]
        progress = self.progress()
        if progress:
            parts.append(progress)
        if self.left_out:
            n = len(self.left_out)
            parts.append(
                f"{n} run{'' if n == 1 else 's'} of another configuration of this study left "
                f"out; `ablate report {self.study} --all-configs` shows "
                f"{'it' if n == 1 else 'them'}"
            )
        return "; ".join(parts) + "."


def _planned(spec: StudySpec) -> tuple[list[PlannedRun], list[str]]:
    from ablate.plan.runs import plan  # benchmark adapters and the parameter cache: lazily

    runs = plan(spec)
    planned = [PlannedRun(r.variant, r.axis, r.task, r.seed, r.run_key) for r in runs]
    return planned, list(dict.fromkeys(t for r in runs for t in r.tasks))


def _recorded(reader: StudyReader, info: StudyInfo) -> tuple[StudySpec | None, str]:
    """The spec of the study's latest `ablate run`, or None and why there is none."""
    from ablate.spec.loading import load_recorded_spec

    text = reader.recorded_spec_text(info)
    if text is None:
        return None, "no spec recorded on its parent run"
    try:
        return load_recorded_spec(text), ""
    except SpecError as e:
        log.warning("warning: study %r: its recorded spec does not load: %s", info.name, e)
        return None, "the spec recorded at its latest `ablate run` does not load here"


def _is_tuning_of(recorded: StudySpec, spec: StudySpec) -> bool:
    """Whether the recorded spec is ``spec``'s tuning study (`ablate tune` ran last): the same
    spec with the trials as variants, evaluated on the tuning seeds."""
    from ablate.spec.tuning import tuning_spec

    try:
        derived = tuning_spec(spec, list(recorded.variants))
    except (ValueError, SpecError):
        return False
    return vocab.spec_digest(derived) == vocab.spec_digest(recorded)


def resolve_scope(
    reader: StudyReader, study: str, info: StudyInfo, hints: SpecHints | None, all_configs: bool
) -> Scope:
    """The plan of the given spec, else the records' own, else the recorded spec's, else none
    (see the module docstring)."""
    spec = hints.spec if hints is not None else None
    if spec is not None:
        planned, tasks = _planned(spec)
        what = f"the planned runs of {hints.path}" if hints and hints.path else "its spec's plan"
        if spec.search is not None:  # a tuned spec: its trials are planned by `ablate tune`
            recorded, _ = _recorded(reader, info)
            if recorded is not None and _is_tuning_of(recorded, spec):
                trials, trial_tasks = _planned(recorded)
                planned += trials
                tasks = list(dict.fromkeys([*tasks, *trial_tasks]))
                what += " and the tuning trials recorded at its latest `ablate tune`"
        digest = hints.digest if hints else None
        return Scope(study, "spec", what, planned, tasks, digest, all_configs, spec=spec)
    recorded, why = _recorded(reader, info)
    kept = reader.recorded_plan(info)
    if kept is not None:  # records: the plan they were exported under, at its code version
        digest = vocab.spec_digest(recorded) if recorded is not None else None
        return Scope(
            study,
            "records",
            kept.description,
            list(kept.planned),
            list(kept.tasks),
            digest,
            all_configs,
            spec=recorded,
        )
    if recorded is not None:
        try:
            planned, tasks = _planned(recorded)
        except SpecError as e:
            log.warning("warning: study %r: its recorded spec does not plan: %s", study, e)
            why = "the spec recorded at its latest `ablate run` does not plan here"
        else:
            digest = vocab.spec_digest(recorded)
            return Scope(
                study, "recorded", RECORDED, planned, tasks, digest, all_configs, spec=recorded
            )
    return Scope(study, "all", f"all runs of the study ({why})", all_configs=all_configs)
