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

from ablate.rules import CheckpointRule
from ablate.spec.checks import adapter_validation_issues, option_issues, seed_issues
from ablate.spec.errors import Provenance, SpecError, SpecIssue, flatten_keys
from ablate.spec.models import (
    _AUTO_TRAIN,
    BenchmarkInfo,
    BenchmarkSpec,
    DataSpec,
    ResolvedVariant,
    StudySpec,
    VariantSpec,
)
from ablate.spec.reading import apply_overrides, load_yaml_chain
from ablate.spec.sweeps import expand_sweeps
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
        getattr(b, "image_size", None),
    )


def load_spec(
    path: str | Path, overrides: Sequence[str] = (), allow_extends_outside: bool | None = None
) -> StudySpec:
    """Load, merge, override and fully validate a spec file, or raise :class:`SpecError`.

    Every problem is reported at once: when the study itself does not validate, the variants'
    diffs are still checked against the models, so a typo in a diff is not hidden behind a
    study-level error until that one is fixed. ``allow_extends_outside``: see
    :func:`ablate.spec.reading.load_yaml_chain` (None: the CLI's setting).
    """
    raw, prov = load_yaml_chain(Path(path), allow_outside=allow_extends_outside)
    raw = apply_overrides(raw, overrides, prov)
    raw, sweep_issues = expand_sweeps(raw, prov)  # `sweeps:` -> variants (ablate.spec.sweeps)
    try:
        spec = StudySpec.model_validate(raw)
    except ValidationError as e:
        issues = SpecError.from_validation(e, prov, StudySpec).issues
        raise SpecError(sweep_issues + issues + _raw_diff_issues(raw, prov)) from None
    if sweep_issues:
        raise SpecError(sweep_issues)
    resolve_variants(spec, prov=prov)
    return spec


_DIFF_MODELS: dict[str, Any] = {"policy": PolicyConfig, "train": TrainConfig, "data": DataSpec}


def _diff_issues(
    base: dict[str, Any], variants: Sequence[tuple[int, str, Any]], prov: Provenance
) -> list[SpecIssue]:
    """What the variants' diffs get wrong on their own: each diff merged over ``base`` and
    validated, keeping only problems at a key the diff sets (the base's are reported by the
    study's own validation). For specs whose study or benchmark fails, so that those problems
    and the diffs' are reported in one pass."""
    issues: list[SpecIssue] = []
    for index, name, diff in variants:
        if not isinstance(diff, dict):
            continue
        where = f"variants[{index}].diff."
        for root, model in _DIFF_MODELS.items():
            part = diff.get(root)
            if not isinstance(part, dict) or not part:
                continue
            if root == "train":
                issues += [
                    prov.issue(f"{where}train.{field}", f"must not be set: {why}")
                    for field, why in _AUTO_TRAIN.items()
                    if field in part
                ]
            found_below = base.get(root)
            below: dict[str, Any] = found_below if isinstance(found_below, dict) else {}
            try:
                model.model_validate(deep_merge(below, part))
            except ValidationError as e:
                found = SpecError.from_validation(
                    e, prov, model, root=root, variant=(index, name), diff=part
                ).issues
                issues += [i for i in found if i.path.startswith(where)]
    return issues


def _raw_diff_issues(raw: dict[str, Any], prov: Provenance) -> list[SpecIssue]:
    """:func:`_diff_issues` of a spec that did not validate as a study (the raw mappings)."""
    variants = raw.get("variants")
    if not isinstance(variants, list):
        return []
    found = [
        (i, str(v.get("name", f"#{i}")), v.get("diff"))
        for i, v in enumerate(variants)
        if isinstance(v, dict)
    ]
    return _diff_issues(raw, found, prov)


def resolve_variants(
    spec: StudySpec, info: BenchmarkInfo | None = None, prov: Provenance | None = None
) -> dict[str, ResolvedVariant]:
    """Check the spec against its benchmark and resolve every variant (SpecError on problems)."""
    prov = prov or Provenance.unknown()
    issues = _structural_issues(spec, prov)
    if info is None:
        # Without the benchmark the variants cannot be resolved, but their diffs can still be
        # checked: reported with the benchmark's problems, in the same pass.
        bench_issues = option_issues(spec.benchmark, prov)
        if bench_issues:
            raise SpecError(issues + bench_issues + _spec_diff_issues(spec, prov))
        try:
            info = benchmark_info(spec.benchmark)
        except ValidationError as e:  # an option the adapter validates with its own model
            found = adapter_validation_issues(spec.benchmark, e, prov)
            raise SpecError(issues + found + _spec_diff_issues(spec, prov)) from None
        except Exception as e:  # an adapter's own message is the most useful thing to show
            named = [k for k in spec.benchmark.options if re.search(rf"\b{re.escape(k)}\b", str(e))]
            where = f"benchmark.options.{named[0]}" if named else "benchmark"
            value = spec.benchmark.options[named[0]] if named else spec.benchmark.name
            msg = f"benchmark {spec.benchmark.name!r} refused its options: {e}"
            found = [prov.issue(where, msg, value), *_spec_diff_issues(spec, prov)]
            raise SpecError(issues + found) from None
    issues += _task_issues(spec, info, prov)
    out: dict[str, ResolvedVariant] = {}
    for i, v in enumerate(spec.variants):  # also after study-level problems: one pass
        resolved = _resolve_one(spec, i, v, info, prov, issues)
        if resolved is not None:
            out[v.name] = resolved
    issues += seed_issues(spec, out, prov)
    issues += _volume_issues(spec, out, prov)
    if issues:
        raise SpecError(issues)
    return out


def _spec_diff_issues(spec: StudySpec, prov: Provenance) -> list[SpecIssue]:
    """:func:`_diff_issues` of a validated study (its base as the spec set it)."""
    base = {
        "policy": spec.policy.model_dump(mode="json", exclude_unset=True),
        "train": spec.train.model_dump(mode="json", exclude_unset=True),
        "data": spec.data.model_dump(mode="json", exclude_unset=True),
    }
    diffs = [(i, v.name, v.diff.model_dump(mode="json")) for i, v in enumerate(spec.variants)]
    return _diff_issues(base, diffs, prov)


# Evaluation episodes a study records in all (eval.episodes x eval.seeds x seeds x tasks x
# evaluations, summed over its variants): what the driver logs, the store keeps and a report
# holds in memory to pair variants episode by episode. Each factor has its own bound, their
# product needs one too; 10 million is 600x the largest shipped study (16,200).
MAX_EPISODE_RECORDS = 10_000_000


def _volume_issues(
    spec: StudySpec, resolved: dict[str, ResolvedVariant], prov: Provenance
) -> list[SpecIssue]:
    """A design recording more than MAX_EPISODE_RECORDS episodes is a spec error naming the
    keys that multiply to it."""
    per_eval = spec.eval.episodes * len(spec.eval.seeds) * len(spec.seeds) * len(spec.tasks)
    evaluations = sum(len(spec.eval.eval_epochs(r.train.epochs)) for r in resolved.values())
    if per_eval * evaluations <= MAX_EPISODE_RECORDS:
        return []
    msg = (
        f"the study would record {per_eval * evaluations:,} evaluation episodes, more than "
        f"{MAX_EPISODE_RECORDS:,}: eval.episodes ({spec.eval.episodes}) x eval.seeds "
        f"({len(spec.eval.seeds)}) x seeds ({len(spec.seeds)}) x tasks ({len(spec.tasks)}) x "
        f"evaluations ({evaluations} over {len(resolved)} variants, from train.epochs and "
        f"eval.every_epochs); evaluate fewer episodes or less often"
    )
    return [prov.issue("eval.episodes", msg, spec.eval.episodes)]


def _structural_issues(spec: StudySpec, prov: Provenance) -> list[SpecIssue]:
    issues: list[SpecIssue] = []
    names = [v.name for v in spec.variants]
    for i, n in enumerate(names):
        if n in names[:i]:
            issues.append(prov.issue(f"variants[{i}].name", "duplicate variant name", n))
    for key in ("baseline", "method"):
        value = getattr(spec, key)
        if value in names:
            continue
        set_in, variants_in = prov.file_of((key,)), prov.file_of(("variants",))
        if set_in is not None and variants_in is not None and set_in != variants_in:
            # The name came from one file (a shipped base's dp3/ours) and the variants from
            # another: the fix belongs where the variants were written.
            message = (
                f"{key} {value!r} (set in {set_in}) is not one of these variants {names}: "
                f"add a variant named {value!r}, or set {key}: to one of them here"
            )
            issues.append(SpecIssue(variants_in, "variants", message))
        else:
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
    issues += _observation_issues(spec, index, diff, resolved, info, prov)
    return resolved


def _observation_issues(
    spec: StudySpec,
    index: int,
    diff: dict[str, Any],
    r: ResolvedVariant,
    info: BenchmarkInfo,
    prov: Provenance,
) -> list[SpecIssue]:
    """An image policy on a benchmark that renders no frames would fail in its first batch,
    after the demos were built: said here instead, where the observation was chosen."""
    if r.policy.encoder.observation != "image" or info.image_size is not None:
        return []
    set_here = _get(diff["policy"], "encoder.observation") is not None
    where = (
        f"variants[{index}].diff.policy.encoder.observation"
        if set_here
        else "policy.encoder.observation"
    )
    hint = (
        " (set benchmark.options.image_size, e.g. 84)" if spec.benchmark.name == "metaworld" else ""
    )
    msg = f"needs rendered frames, but benchmark {info.name!r} renders none{hint}"
    return [prov.issue(where, msg, "image")]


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


def load_recorded_spec(
    text: str, source: str = "recorded spec.yaml", overrides: Sequence[str] = ()
) -> StudySpec:
    """The inverse of :func:`dump_spec`: the StudySpec a study was run with, as its parent run
    recorded it, so a report can plan the same run keys without the spec file.

    A dump spells out every field, including those the orchestrator sets itself (``train.seed``,
    ``train.num_threads``, the benchmark-derived policy dims) which a spec may not set; they are
    dropped again, and everything else validates as written. Raises SpecError (naming
    ``source``) when the text is no spec this code can validate, e.g. one from an older version.
    ``overrides`` are ``--set`` strings, applied as :func:`load_spec` applies them.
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
    raw = apply_overrides(raw, overrides, prov)
    try:
        return StudySpec.model_validate(raw)
    except ValidationError as e:
        raise SpecError.from_validation(e, prov, StudySpec) from None
