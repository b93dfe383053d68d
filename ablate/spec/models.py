"""Study specs: the declarative YAML a researcher writes, validated before anything trains.

A spec names a benchmark, its tasks, seeds, the base policy/train/data configs and a list of
variants, each a *diff* over the base. Loading:

1. ``extends: other.yaml`` (path relative to the file; a list is merged in order) is resolved
   recursively: mappings are deep-merged, child keys win, **lists are replaced, not merged**
   (``tasks``, ``seeds``, ``variants``, ``offsets`` ... are always taken whole from one file).
2. ``--set key.path=value`` overrides apply next; values are parsed as YAML scalars/flow values.
3. The result is validated as :class:`StudySpec` (unknown keys are errors), then every variant
   is deep-merged into the base, auto-filled (state/action dims from the benchmark, the task
   embedding size from the training mode) and re-validated as ``PolicyConfig``/``TrainConfig``.

Every problem becomes a :class:`SpecError` that names the file the offending key came from, the
key path, the bad value and what was expected, so a typo never reaches a worker.
"""

from __future__ import annotations

import difflib
import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from ablate.report.checkpoints import CheckpointRule, CheckpointRuleError
from ablate.spec.checks import adapter_validation_issues, option_issues, seed_issues
from ablate.spec.files import (
    Provenance,
    SpecError,
    SpecIssue,
    apply_overrides,
    check_name,
    load_yaml_chain,
)
from ablate.spec.search import SearchSpec
from core_policy.config import (
    MAX_EPOCHS,
    MAX_SEED,
    MAX_STEPS,
    EvalConfig,
    PolicyConfig,
    TrainConfig,
)
from core_policy.variants import deep_merge  # lists replaced, mappings merged

__all__ = [
    "BenchmarkInfo",
    "BenchmarkSpec",
    "DataSpec",
    "EvalProtocol",
    "ResolvedVariant",
    "Resources",
    "SpecError",
    "SpecIssue",
    "StudySpec",
    "VariantSpec",
    "benchmark_info",
    "load_spec",
    "resolve_variants",
]

# Sanity limits of the study-level counts (see core_policy.config for the model's own).
MAX_SEEDS = 100  # training seeds, and evaluation seeds
MAX_TASKS = 1_000
MAX_VARIANTS = 1_000
MAX_DEMOS = 10_000
MAX_EPISODES = 10_000
MAX_ENVS = 1_024
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
# Fields the orchestrator sets per run; a spec that sets them would be silently overridden.
_AUTO_TRAIN = {"seed": "set per run from `seeds`", "num_threads": "set from `resources.cpus`"}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BenchmarkSpec(_Strict):
    """Which benchmark adapter builds demos and evaluators (``core_policy.envs``)."""

    name: str = "metaworld"
    options: dict[str, Any] = Field(default_factory=dict)


class DataSpec(_Strict):
    """The demonstration request; part of the dataset digest and of every run key."""

    demos: int = Field(10, ge=1, le=MAX_DEMOS, description="demonstrations per task")
    # demo env seeds are 1e9 + 1e5 * seed + attempt (core_policy.envs.demos.demo_seed)
    seed: int = Field(
        0, ge=0, lt=40_000, description="seed of demo generation; the same for every run"
    )


class EvalProtocol(_Strict):
    """How every run of the study is evaluated (study-wide, so comparisons stay paired).

    Evaluated epochs are every ``every_epochs`` plus the final epoch; each evaluation runs
    ``episodes`` episodes per task *per* eval seed (episode i of seed s uses seed s + i).
    ``checkpoint`` is the reporting rule (last | epoch:N | best_k_mean:K); it selects among the
    logged evaluations and is therefore not part of a run's identity.
    """

    every_epochs: int = Field(10, ge=1, le=MAX_EPOCHS)
    episodes: int = Field(10, ge=1, le=MAX_EPISODES)
    seeds: tuple[Seed, ...] = Field((100_000,), max_length=MAX_SEEDS)
    max_steps: int = Field(300, ge=1, le=MAX_STEPS)
    n_envs: int = Field(10, ge=1, le=MAX_ENVS)
    checkpoint: str = "last"

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v:
            raise ValueError("at least one eval seed is required")
        if len(set(v)) != len(v):
            raise ValueError(f"eval seeds must be distinct, got {list(v)}")
        return v

    @model_validator(mode="after")
    def _disjoint_streams(self) -> EvalProtocol:
        """Episode i of eval seed s uses env seed s + i: two streams must not share a state."""
        ordered = sorted(self.seeds)
        for a, b in itertools.pairwise(ordered):
            if a + self.episodes > b:
                raise ValueError(
                    f"eval seeds {a} and {b} overlap: with episodes={self.episodes} they use env "
                    f"seeds {a}..{a + self.episodes - 1} and {b}..{b + self.episodes - 1}; space "
                    f"eval seeds at least `episodes` apart"
                )
        return self

    def streams(self) -> list[tuple[int, int]]:
        """(first, last) env seed of every evaluation seed's episodes."""
        return [(s, s + self.episodes - 1) for s in self.seeds]

    @field_validator("checkpoint")
    @classmethod
    def _rule(cls, v: str) -> str:
        try:
            return str(CheckpointRule.parse(v))
        except CheckpointRuleError as e:
            raise ValueError(str(e)) from None

    def eval_epochs(self, epochs: int) -> list[int]:
        return sorted({*range(self.every_epochs, epochs + 1, self.every_epochs), epochs})

    def configs(self) -> list[EvalConfig]:
        """One core_policy EvalConfig per eval seed."""
        return [
            EvalConfig(
                every_epochs=self.every_epochs,
                episodes=self.episodes,
                seed=s,
                max_steps=self.max_steps,
                n_envs=self.n_envs,
            )
            for s in self.seeds
        ]


class Resources(_Strict):
    """What one run asks the Ray scheduler for; torch uses ``int(cpus)`` threads."""

    cpus: float = Field(1.0, gt=0, le=1024)
    gpus: float = Field(0.0, ge=0, le=64)


class VariantDiff(_Strict):
    """A variant changes the model, the optimisation or the demos, never the eval protocol."""

    policy: dict[str, Any] = Field(default_factory=dict)
    train: dict[str, Any] = Field(default_factory=dict)
    data: dict[str, Any] = Field(default_factory=dict)


class VariantSpec(_Strict):
    name: str

    _name = field_validator("name")(lambda v: check_name(v, "variant"))
    axis: str = "main"
    description: str = ""
    diff: VariantDiff = VariantDiff()


class StudySpec(_Strict):
    """A whole ablation study; see the module docstring and specs/*.yaml."""

    name: str
    description: str = ""
    benchmark: BenchmarkSpec = BenchmarkSpec()
    tasks: tuple[str, ...] = Field(max_length=MAX_TASKS)
    training: Literal["per_task", "mixed"] = "per_task"
    seeds: tuple[Seed, ...] = Field(max_length=MAX_SEEDS)
    policy: PolicyConfig = PolicyConfig()
    train: TrainConfig = TrainConfig()
    data: DataSpec = DataSpec()
    eval: EvalProtocol = EvalProtocol()
    resources: Resources = Resources()
    variants: tuple[VariantSpec, ...] = Field(max_length=MAX_VARIANTS)
    baseline: str = "dp3"
    method: str = "ours"
    search: SearchSpec | None = None  # only `ablate tune` reads it

    _name = field_validator("name")(lambda v: check_name(v, "study"))

    @field_validator("tasks", "seeds", "variants", mode="before")
    @classmethod
    def _non_empty(cls, v: Any, info: Any) -> Any:
        if isinstance(v, list | tuple) and not v:
            raise ValueError(f"at least one entry is required in {info.field_name}")
        return v


@dataclass(frozen=True)
class BenchmarkInfo:
    """What validation and planning need from a benchmark adapter."""

    name: str
    tasks: tuple[str, ...]
    state_dim: int
    action_dim: int
    n_points: int | None


@dataclass(frozen=True)
class ResolvedVariant:
    """A variant's validated configs: the base with its diff merged in."""

    policy: PolicyConfig
    train: TrainConfig
    data: DataSpec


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
    for key, value in _flatten(_auto_policy(spec, info)).items():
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


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _get(d: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def dump_spec(spec: StudySpec) -> str:
    """The merged, validated spec as YAML (logged on the study's parent run)."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
