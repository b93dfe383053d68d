"""A run's event journal, and the checkpoint generations it vouches for.

The journal (``events.jsonl``, next to the checkpoint) holds every event a run sent the driver,
so a resumed attempt can replay them, plus two kinds of bookkeeping records the driver never
sees:

- ``checkpoint``: the sha256 of each checkpoint generation, written before the file becomes the
  latest (``core_policy.checkpoint.Checkpointer``), and on object storage the versioned key it
  was uploaded under. A generation whose checksum the journal does not hold is damaged.
- ``holder``: written by each attempt that takes the run over on object storage, so that the
  journal's content (hence its ETag) changes at every takeover; a stale holder's conditional
  write of the journal then fails (:mod:`ablate.execution.run_state`).
- ``attempt`` / ``attempt_s``: each attempt's start, and once a later attempt begins, the
  seconds the earlier one ran (to its last journaled event: a killed attempt reports nothing
  itself), so a resumed run's time is every attempt's, not the last one's.

:func:`settle_generations` runs before training: it leaves ``latest.ckpt`` a sound generation
(the latest, else the previous one) or nothing at all, and says what it had to give up.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

# core_policy.checkpoint's CHECKPOINT_NAME and PREVIOUS_NAME (a test checks they agree): that
# module imports torch, which this one must not (the driver imports it too).
CHECKPOINT = "latest.ckpt"
PREVIOUS = "previous.ckpt"
Event = dict[str, Any]
# journal records that are not events for the driver
BOOKKEEPING = ("checkpoint", "holder", "attempt", "attempt_s")


class Journal:
    """Append-only JSON-lines copy of the events of the current run directory."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def append(self, event: Event) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(event) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def records(self) -> list[Event]:
        """Every record, in order; a torn last line (a kill mid-append) is skipped."""
        out = []
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
        return out

    def checkpoints(self) -> list[Event]:
        """The ``checkpoint`` records, oldest first."""
        return [r for r in self.records() if r.get("type") == "checkpoint"]

    def begin_attempt(self, now: float) -> list[float]:
        """Open a new attempt; the seconds of every earlier one, in order. An earlier attempt
        without its ``attempt_s`` record (it was stopped) gets one here: from its start to its
        last timed event (``t``), the time the journal can vouch for."""
        records = self.records()
        starts = [i for i, r in enumerate(records) if r.get("type") == "attempt"]
        closed = {int(r["n"]): float(r["seconds"]) for r in records if r.get("type") == "attempt_s"}
        seconds = []
        for k, i in enumerate(starts, start=1):
            if k not in closed:
                end = starts[k] if k < len(starts) else len(records)
                times = [float(r["t"]) for r in records[i:end] if "t" in r]
                closed[k] = max([*times, float(records[i]["started"])]) - float(
                    records[i]["started"]
                )
                self.append({"type": "attempt_s", "n": k, "seconds": round(closed[k], 3)})
            seconds.append(closed[k])
        self.append({"type": "attempt", "n": len(starts) + 1, "started": now})
        return seconds

    def keep_until(self, epoch: int) -> list[Event]:
        """Keep the records of epochs <= ``epoch`` (those a checkpoint covers), durably; the
        events among them (bookkeeping left out) for the driver."""
        kept = [r for r in self.records() if r.get("step", 0) <= epoch]
        tmp = self.path.with_suffix(".tmp")
        from core_policy.checkpoint import file_sha256, replace_durably

        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        file_sha256(tmp, sync=True)
        replace_durably(tmp, self.path)
        return [r for r in kept if r.get("type") not in BOOKKEEPING]


def _sha256(path: Path) -> str | None:
    from core_policy.checkpoint import file_sha256

    return file_sha256(path) if path.is_file() else None


def settle_generations(directory: Path, journal: Journal) -> str | None:
    """Make ``directory/latest.ckpt`` a generation whose checksum the journal records, falling
    back to the previous generation, else to none (training restarts from scratch). Returns a
    one-line note of what was wrong, or None when the latest was sound (or nothing was saved).

    A journal without checksums predates them: its latest checkpoint is trusted as before.
    """
    from core_policy.checkpoint import replace_durably

    recorded = {r.get("sha256"): int(r.get("step", 0)) for r in journal.checkpoints()}
    if not recorded:
        return None
    latest, previous = directory / CHECKPOINT, directory / PREVIOUS
    latest_sha = _sha256(latest)
    if latest_sha in recorded:
        return None
    newest = max(recorded.values())
    problem = (
        f"the latest checkpoint (epoch {newest}) is missing"
        if latest_sha is None
        else f"the latest checkpoint fails its sha256 check (journal: epoch {newest})"
    )
    previous_sha = _sha256(previous)
    if previous_sha in recorded:
        replace_durably(previous, latest)
        return f"{problem}; resumed from the previous generation (epoch {recorded[previous_sha]})"
    for path in (latest, previous):
        path.unlink(missing_ok=True)
    return f"{problem} and no previous generation is sound; restarted from scratch"
