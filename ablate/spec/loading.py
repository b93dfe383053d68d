"""Loading a spec: files -> one validated StudySpec, and each variant resolved over the base.

See :mod:`ablate.spec.models` for the steps (extends, --set, validation, variant merge) and the
error contract: every problem is a SpecError naming file, key path, bad value and expectation.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from ablate.report.checkpoints import CheckpointRule
from ablate.spec.checks import adapter_validation_issues, option_issues, seed_issues
from ablate.spec.files import (
    Provenance,
    SpecError,
    SpecIssue,
    apply_overrides,
    flatten_keys,
    load_yaml_chain,
)
from ablate.spec.models import (
    _AUTO_TRAIN,
    BenchmarkInfo,
    BenchmarkSpec,
    DataSpec,
    ResolvedVariant,
    StudySpec,
    VariantSpec,
)
from ablate.spec.tuning import tuning_seed_issues
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.variants import deep_merge  # lists replaced, mappings merged


def benchmark_info(bench: BenchmarkSpec) -> BenchmarkInfo:
    """Ask the adapter for its tasks and dimensions (raises SpecIssue-friendly errors)."""
    from core_policy.envs import get_benchmark  # lazy: adapters import simulators

    b = get_benchmark(bench.name, **bench.options)
    # The cloud size is the one data setting the policy must match; adapters expose it either
    # directly or on their point-cloud config.
    n_points = getattr(b, "n_points", None) or getattr(
        getattr(b, "point_cloud", None), "n_points", None
    )
    return BenchmarkInfo(
        bench.name,
        tuple(b.tasks()),
        int(b.state_dim),
        int(b.action_dim),
        None if n_points is None else int(n_points),
    )


def load_spec(path: str | Path, overrides: Sequence[str] = ()) -> StudySpec:
    """Load, merge, override and fully validate a spec file, or raise :class:`SpecError`."""
    raw, prov = load_yaml_chain(Path(path))
    raw = apply_overrides(raw, overrides, prov)
    try:
        spec = StudySpec.model_validate(raw)
    except ValidationError as e:
        raise SpecError.from_validation(e, prov, StudySpec) from None
    resolve_variants(spec, prov=prov)
    return spec


def resolve_variants(
    spec: StudySpec, info: BenchmarkInfo | None = None, prov: Provenance | None = None
) -> dict[str, ResolvedVariant]:
    """Check the spec against its benchmark and resolve every variant (SpecError on problems)."""
    prov = prov or Provenance.unknown()
    issues = _structural_issues(spec, prov)
    if info is None:
        bench_issues = option_issues(spec.benchmark, prov)
        if bench_issues:
            raise SpecError(issues + bench_issues)
        try:
            info = benchmark_info(spec.benchmark)
        except ValidationError as e:  # an option the adapter validates with its own model
            raise SpecError(issues + adapter_validation_issues(spec.benchmark, e, prov)) from None
        except Exception as e:  # an adapter's own message is the most useful thing to show
            named = [k for k in spec.benchmark.options if re.search(rf"\b{re.escape(k)}\b", str(e))]
            where = f"benchmark.options.{named[0]}" if named else "benchmark"
            value = spec.benchmark.options[named[0]] if named else spec.benchmark.name
            msg = f"benchmark {spec.benchmark.name!r} refused its options: {e}"
            raise SpecError([*issues, prov.issue(where, msg, value)]) from None
    issues += _task_issues(spec, info, prov)
    out: dict[str, ResolvedVariant] = {}
    if not issues:
        for i, v in enumerate(spec.variants):
            resolved = _resolve_one(spec, i, v, info, prov, issues)
            if resolved is not None:
                out[v.name] = resolved
    if not issues:
        issues += seed_issues(spec, out, prov)
    if issues:
        raise SpecError(issues)
    return out


def _structural_issues(spec: StudySpec, prov: Provenance) -> list[SpecIssue]:
    issues: list[SpecIssue] = []
    names = [v.name for v in spec.variants]
    for i, n in enumerate(names):
        if n in names[:i]:
            issues.append(prov.issue(f"variants[{i}].name", "duplicate variant name", n))
    for key in ("baseline", "method"):
        value = getattr(spec, key)
        if value not in names:
            issues.append(prov.issue(key, f"must be one of the variants {names}", value))
    for key in ("tasks", "seeds"):
        values = list(getattr(spec, key))
        for i, x in enumerate(values):
            if x in values[:i]:
                issues.append(prov.issue(f"{key}[{i}]", f"duplicate entry in {key}", x))
    for field, why in _AUTO_TRAIN.items():
        if field in spec.train.model_fields_set:
            issues.append(
                prov.issue(f"train.{field}", f"must not be set: {why}", getattr(spec.train, field))
            )
    issues += tuning_seed_issues(spec, prov)  # trials never scored on the report's episodes
    return issues


def _task_issues(spec: StudySpec, info: BenchmarkInfo, prov: Provenance) -> list[SpecIssue]:
    issues = []
    for i, task in enumerate(spec.tasks):
        if task not in info.tasks:
            near = difflib.get_close_matches(task, info.tasks, n=3)
            hint = (
                f"did you mean {', '.join(near)}?" if near else f"e.g. {', '.join(info.tasks[:3])}"
            )
            issues.append(
                prov.issue(
                    f"tasks[{i}]",
                    f"unknown task for benchmark {info.name!r} ({len(info.tasks)} tasks; {hint})",
                    task,
                )
            )
    return issues


def _auto_policy(spec: StudySpec, info: BenchmarkInfo) -> dict[str, Any]:
    """Policy fields derived from the benchmark and training mode, never typed by hand."""
    auto: dict[str, Any] = {
        "state_dim": info.state_dim,
        "action_dim": info.action_dim,
        "task_embedding": {"n_tasks": len(spec.tasks) if spec.training == "mixed" else 0},
    }
    if info.n_points is not None:
        auto["n_points"] = info.n_points
    return auto


def _resolve_one(
    spec: StudySpec,
    index: int,
    v: VariantSpec,
    info: BenchmarkInfo,
    prov: Provenance,
    issues: list[SpecIssue],
) -> ResolvedVariant | None:
    base = {
        "policy": spec.policy.model_dump(mode="json", exclude_unset=True),
        "train": spec.train.model_dump(mode="json", exclude_unset=True),
        "data": spec.data.model_dump(mode="json", exclude_unset=True),
    }
    diff = v.diff.model_dump(mode="json")
    merged = {k: deep_merge(base[k], diff[k]) for k in base}
    before = len(issues)
    for key, value in flatten_keys(_auto_policy(spec, info)).items():
        given = _get(merged["policy"], key)
        if given is not None and given != value:
            where = (
                f"variants[{index}].diff.policy.{key}"
                if _get(diff["policy"], key) is not None
                else f"policy.{key}"
            )
            issues.append(
                prov.issue(where, f"is set automatically to {value!r} ({_why(key, spec)})", given)
            )
    for field, why in _AUTO_TRAIN.items():
        if field in diff["train"]:
            issues.append(
                prov.issue(f"variants[{index}].diff.train.{field}", f"must not be set: {why}")
            )
    if len(issues) > before:
        return None
    merged["policy"] = deep_merge(merged["policy"], _auto_policy(spec, info))
    models: dict[str, Any] = {"policy": PolicyConfig, "train": TrainConfig, "data": DataSpec}
    out: dict[str, Any] = {}
    for key, model in models.items():
        try:
            out[key] = model.model_validate(merged[key])
        except ValidationError as e:
            issues += SpecError.from_validation(
                e, prov, model, root=key, variant=(index, v.name), diff=diff[key]
            ).issues
    if len(issues) > before:
        return None
    resolved = ResolvedVariant(**out)
    issues += _rule_issues(spec, v, resolved, prov)
    return resolved


def _rule_issues(
    spec: StudySpec, v: VariantSpec, r: ResolvedVariant, prov: Provenance
) -> list[SpecIssue]:
    """A checkpoint rule that can never be satisfied for some variant is a spec error."""
    rule = CheckpointRule.parse(spec.eval.checkpoint)
    evals = spec.eval.eval_epochs(r.train.epochs)
    if rule.kind == "epoch" and rule.value not in evals:
        msg = f"variant {v.name!r} is evaluated at epochs {evals}, not at {rule.value}"
        return [prov.issue("eval.checkpoint", msg, spec.eval.checkpoint)]
    if rule.kind == "best_k_mean" and rule.value is not None and rule.value > len(evals):
        msg = f"variant {v.name!r} has only {len(evals)} evaluations ({evals})"
        return [prov.issue("eval.checkpoint", msg, spec.eval.checkpoint)]
    return []


def _why(key: str, spec: StudySpec) -> str:
    if key.startswith("task_embedding"):
        return f"training: {spec.training} over {len(spec.tasks)} task(s)"
    return f"from benchmark {spec.benchmark.name!r}"


def _get(d: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def dump_spec(spec: StudySpec) -> str:
    """The merged, validated spec as YAML (logged on the study's parent run)."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)


# Policy fields resolve_variants fills in itself (see _auto_policy): a dump holds their defaults.
_AUTO_POLICY = ("state_dim", "action_dim", "n_points", "task_embedding.n_tasks")


def load_recorded_spec(text: str, source: str = "recorded spec.yaml") -> StudySpec:
    """The inverse of :func:`dump_spec`: the StudySpec a study was run with, as its parent run
    recorded it, so a report can plan the same run keys without the spec file.

    A dump spells out every field, including those the orchestrator sets itself (``train.seed``,
    ``train.num_threads``, the benchmark-derived policy dims) which a spec may not set; they are
    dropped again, and everything else validates as written. Raises SpecError (naming
    ``source``) when the text is no spec this code can validate, e.g. one from an older version.
    """
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise SpecError(f"invalid YAML: {e}", source) from None
    if not isinstance(raw, dict):
        raise SpecError("a spec must be a mapping", source)
    for section, keys in (("train", tuple(_AUTO_TRAIN)), ("policy", _AUTO_POLICY)):
        for key in keys:
            node = raw.get(section)
            *parents, leaf = key.split(".")
            for part in parents:
                node = node.get(part) if isinstance(node, dict) else None
            if isinstance(node, dict):
                node.pop(leaf, None)
    prov = Provenance(default=source)
    try:
        return StudySpec.model_validate(raw)
    except ValidationError as e:
        raise SpecError.from_validation(e, prov, StudySpec) from None
