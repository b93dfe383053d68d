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

import itertools
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    field_validator,
    model_validator,
)

from ablate.rules import CheckpointRule, CheckpointRuleError
from ablate.spec.errors import (
    SpecError,
    SpecIssue,
    check_name,
)
from ablate.spec.search import SearchSpec
from core_policy.config import (
    MAX_EPOCHS,
    MAX_SEED,
    MAX_STEPS,
    EvalConfig,
    PolicyConfig,
    RecordConfig,
    TrainConfig,
)
from core_policy.config import StrictModel as _Strict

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
    # Rollout videos (core_policy.config.RecordConfig): never dumped, so never in a run key.
    record: RecordConfig = Field(RecordConfig(), exclude=True)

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
            EvalConfig.model_validate(
                {
                    "every_epochs": self.every_epochs,
                    "episodes": self.episodes,
                    "seed": s,
                    "max_steps": self.max_steps,
                    "n_envs": self.n_envs,
                }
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
    image_size: int | None = None  # rendered frames per side (None: the benchmark renders none)


@dataclass(frozen=True)
class ResolvedVariant:
    """A variant's validated configs: the base with its diff merged in."""

    policy: PolicyConfig
    train: TrainConfig
    data: DataSpec
