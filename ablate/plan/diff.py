"""What two variants of a study change: their resolved configs, key by key, and their sizes.

A variant is the study's base with its diff merged in (ablate.spec.loading.resolve_variants), so
the diff a spec spells out is not the whole story: a variant's diff may restate a base value, an
``extends:`` chain may set the key elsewhere, and two diffs may reach the same config. This
compares what runs: the resolved ``policy``, ``train`` and ``data`` configs, flattened to dotted
key paths (every field, also the ones a run key leaves out while at their default), and the
parameter counts `ablate plan` shows (ablate.plan.runs.count_params, cached per machine).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel
from pydantic_core import to_jsonable_python

from ablate.plan.runs import count_params
from ablate.rules import ReportError
from ablate.spec.loading import resolve_variants
from ablate.spec.models import ResolvedVariant, StudySpec

# Set per run by the orchestrator, the same for every variant of a study: never a difference.
_PER_RUN = ("train.seed", "train.num_threads")


@dataclass(frozen=True)
class KeyChange:
    """One flattened config key whose value differs between two variants."""

    key: str
    a: Any
    b: Any


@dataclass(frozen=True)
class VariantDiff:
    """Variant ``b`` against variant ``a``: the keys that differ and the parameter counts."""

    a: str
    b: str
    changes: tuple[KeyChange, ...]
    params_a: int
    params_b: int

    @property
    def params_delta(self) -> int:
        return self.params_b - self.params_a

    def rows(self) -> list[dict[str, str]]:
        """One row per differing key: {"key", a's name, b's name} (values as text)."""
        return [
            {"key": c.key, self.a: format_value(c.a), self.b: format_value(c.b)}
            for c in self.changes
        ]

    def params_line(self) -> str:
        """'parameters: dp3 2,193,316, ours 2,941,508 (+748,192, +34.1%)'."""
        delta = self.params_delta
        share = f", {100 * delta / self.params_a:+.1f}%" if self.params_a else ""
        return (
            f"parameters: {self.a} {self.params_a:,}, {self.b} {self.params_b:,} "
            f"({delta:+,}{share})"
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "a": self.a,
            "b": self.b,
            "changes": [{"key": c.key, "a": c.a, "b": c.b} for c in self.changes],
            "params": {"a": self.params_a, "b": self.params_b, "delta": self.params_delta},
        }


def flatten_config(model: BaseModel, prefix: str = "") -> dict[str, Any]:
    """Every field of a config, nested models flattened to dotted keys, values as JSON. Unlike
    ``model_dump`` it keeps the late fields a dump omits at their default (core_policy.config),
    so a key set in one variant only still has a value in the other."""
    out: dict[str, Any] = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            out.update(flatten_config(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = to_jsonable_python(value)
    return out


def flat_configs(resolved: ResolvedVariant) -> dict[str, Any]:
    """The variant's policy, train and data configs as one flat mapping of dotted keys."""
    out: dict[str, Any] = {}
    for root in ("policy", "train", "data"):
        out.update(flatten_config(getattr(resolved, root), f"{root}."))
    for key in _PER_RUN:
        out.pop(key, None)
    return out


def changes(a: ResolvedVariant, b: ResolvedVariant) -> tuple[KeyChange, ...]:
    """The keys whose values differ, in config order."""
    fa, fb = flat_configs(a), flat_configs(b)
    keys = list(dict.fromkeys([*fa, *fb]))
    return tuple(KeyChange(k, fa.get(k), fb.get(k)) for k in keys if fa.get(k) != fb.get(k))


def diff_variants(
    spec: StudySpec, a: str, b: str, resolved: dict[str, ResolvedVariant] | None = None
) -> VariantDiff:
    """Variant ``b`` against ``a`` (ReportError, naming the variants there are, for a name that
    is no variant of the spec: a user's typo, exit 2)."""
    resolved = resolved if resolved is not None else resolve_variants(spec)
    for name in (a, b):
        if name not in resolved:
            raise ReportError(_unknown(name, list(resolved)))
    ra, rb = resolved[a], resolved[b]
    return VariantDiff(a, b, changes(ra, rb), count_params(ra.policy), count_params(rb.policy))


def diffs_against(spec: StudySpec, reference: str) -> Iterator[tuple[str, VariantDiff]]:
    """(axis, diff vs ``reference``) of every other variant, in spec order (resolved once)."""
    resolved = resolve_variants(spec)
    for v in spec.variants:
        if v.name != reference:
            yield v.axis, diff_variants(spec, reference, v.name, resolved)


def _unknown(name: str, names: Sequence[str]) -> str:
    near = difflib.get_close_matches(name, names, n=3)
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    return f"no variant {name!r} in this spec (variants: {', '.join(names)}){hint}"


def format_value(value: Any) -> str:
    """A config value as a table shows it (YAML-like: lists in brackets, null, true/false)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


__all__ = [
    "KeyChange",
    "VariantDiff",
    "changes",
    "diff_variants",
    "diffs_against",
    "flat_configs",
    "flatten_config",
    "format_value",
]
