"""The `search:` section of a spec: an Optuna search space over config key paths.

Example::

    search:
      base_variant: ours          # the variant every trial starts from
      trials: 8
      direction: maximize
      objective: success          # aggregated success under eval.checkpoint, or `metric: NAME`
      sampler: {name: tpe, seed: 0}  # or random, or grid (every point once; see SamplerSpec)
      pruner: {name: median, warmup_evals: 1}
      eval_seeds: [110000]        # optional; trials are scored on these, never on eval.seeds
      space:
        policy.trend.lambda_future: {type: float, low: 0.1, high: 10.0, log: true}
        policy.trend.latent_dim: {type: int, low: 64, high: 256, step: 64}
        policy.trend.offsets: {type: categorical, choices: [[5, 10, 15, 20], [2, 4, 6, 8]]}
        policy.trend.gate_bias: {type: float, low: -4.0, high: -0.5}

Key paths start with ``policy.``, ``train.`` or ``data.``, exactly like a variant's diff.
Categorical choices may be any YAML value (lists included); Optuna stores a JSON label for them.

Trials are evaluated on ``eval_seeds``, an evaluation-seed block disjoint from the study's
``eval.seeds`` (same ``episodes``, ``max_steps`` and so on): a config picked as best on the
episodes a report is computed on would carry that selection into the reported number. Left
out, the block is derived (ablate.spec.tuning.default_tuning_seeds): one seed per entry of
``eval.seeds``, starting at the first multiple of 10,000 at or after the last env seed the
report's episodes use, spaced ``eval.episodes`` apart. Set explicitly, its streams (episode i of
seed s is env seed s + i) must not overlap the report's: loading the spec says so otherwise.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from core_policy.config import MAX_SEED
from core_policy.config import StrictModel as _Strict

if TYPE_CHECKING:  # Optuna is imported where a search runs: every spec load would pay ~0.25 s
    import optuna

# As many tuning eval seeds as a study may have eval seeds (ablate.spec.models.MAX_SEEDS).
MAX_TUNING_SEEDS = 100
# A grid search tries every point once: as many as `ablate tune` may run trials.
MAX_GRID_POINTS = 10_000


class FloatRange(_Strict):
    type: Literal["float"]
    low: float
    high: float
    log: bool = False
    step: float | None = None

    @model_validator(mode="after")
    def _range(self) -> FloatRange:
        if self.low >= self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError("a log range needs low > 0")
        return self


class IntRange(_Strict):
    type: Literal["int"]
    low: int
    high: int
    log: bool = False
    step: int = 1

    @model_validator(mode="after")
    def _range(self) -> IntRange:
        if self.low >= self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        return self


class Categorical(_Strict):
    type: Literal["categorical"]
    choices: tuple[Any, ...] = Field(min_length=2, max_length=1000)


Dimension = Annotated[FloatRange | IntRange | Categorical, Field(discriminator="type")]


class SamplerSpec(_Strict):
    """``grid`` tries every point of the space once (Optuna's GridSampler): categorical choices,
    int ranges and float ranges with a ``step``; a continuous float range has no grid."""

    name: Literal["tpe", "random", "grid"] = "tpe"
    seed: int = 0
    n_startup_trials: int = Field(3, ge=0, le=10_000)


class PrunerSpec(_Strict):
    """Fed by the periodic evaluations (step = epoch)."""

    name: Literal["median", "none"] = "median"
    warmup_evals: int = Field(
        1, ge=0, le=10_000, description="evaluations before pruning may happen"
    )
    startup_trials: int = Field(
        2, ge=0, le=10_000, description="completed trials before pruning starts"
    )


class SearchSpec(_Strict):
    base_variant: str = "ours"
    trials: int = Field(8, ge=1, le=10_000)
    direction: Literal["maximize", "minimize"] = "maximize"
    objective: Literal["success", "metric"] = "success"
    metric: str | None = None
    sampler: SamplerSpec = SamplerSpec()
    pruner: PrunerSpec = PrunerSpec()
    space: dict[str, Dimension] = Field(min_length=1, max_length=100)
    # None: derived from eval.seeds (see the module docstring); never the report's episodes.
    eval_seeds: tuple[Annotated[int, Field(ge=0, le=MAX_SEED)], ...] | None = Field(
        None, min_length=1, max_length=MAX_TUNING_SEEDS
    )

    @field_validator("eval_seeds")
    @classmethod
    def _distinct(cls, v: tuple[int, ...] | None) -> tuple[int, ...] | None:
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"tuning eval seeds must be distinct, got {list(v)}")
        return v

    @field_validator("space")
    @classmethod
    def _paths(cls, v: dict[str, Any]) -> dict[str, Any]:
        for path in v:
            root, _, rest = path.partition(".")
            if root not in ("policy", "train", "data") or not rest:
                raise ValueError(
                    f"search key {path!r} must start with policy., train. or data. "
                    "(like a variant diff)"
                )
        return v

    @model_validator(mode="after")
    def _metric(self) -> SearchSpec:
        if self.objective == "metric" and not self.metric:
            raise ValueError("objective: metric needs `metric: NAME`")
        return self

    @field_validator("space")
    @classmethod
    def _grid(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        sampler = info.data.get("sampler")
        if sampler is not None and sampler.name == "grid":
            grid_of(v)  # a dimension without listed values, or too many points: said here
        return v

    def grid(self) -> dict[str, list[Any]]:
        """{key path: the values a grid search tries} (see :func:`grid_of`)."""
        return grid_of(self.space)

    def grid_points(self) -> int | None:
        """How many points a grid search has (None: another sampler)."""
        if self.sampler.name != "grid":
            return None
        return math.prod(len(v) for v in self.grid().values())

    def make_sampler(self) -> optuna.samplers.BaseSampler:
        import optuna

        if self.sampler.name == "grid":
            return _ask_tell_grid_sampler()(self.grid(), seed=self.sampler.seed)
        if self.sampler.name == "random":
            return optuna.samplers.RandomSampler(seed=self.sampler.seed)
        return optuna.samplers.TPESampler(
            seed=self.sampler.seed, n_startup_trials=self.sampler.n_startup_trials
        )

    def make_pruner(self) -> optuna.pruners.BasePruner:
        import optuna

        if self.pruner.name == "none":
            return optuna.pruners.NopPruner()
        return optuna.pruners.MedianPruner(
            n_startup_trials=self.pruner.startup_trials,
            n_warmup_steps=0,
            n_min_trials=1,
        )


@functools.cache
def _ask_tell_grid_sampler() -> type[optuna.samplers.GridSampler]:
    """Optuna's GridSampler for an ask/tell loop (defined on first use, with Optuna's import)."""
    import optuna

    class AskTellGridSampler(optuna.samplers.GridSampler):
        """Its ``after_trial`` does not call ``study.stop()`` once the grid is done (which
        raises outside ``study.optimize``): `ablate tune` stops at the grid's size itself
        (ablate.tune.tune)."""

        def after_trial(
            self,
            study: optuna.Study,
            trial: optuna.trial.FrozenTrial,
            state: optuna.trial.TrialState,
            values: Sequence[float] | None,
        ) -> None:
            return None

    return AskTellGridSampler


def grid_of(space: dict[str, Dimension]) -> dict[str, list[Any]]:
    """{key path: the values a grid tries}: categorical choices (Optuna's labels), int ranges
    and stepped float ranges value by value; a continuous float range, or a grid of more than
    MAX_GRID_POINTS points, is a ValueError naming the dimension."""
    out: dict[str, list[Any]] = {}
    for path, dim in space.items():
        if isinstance(dim, Categorical):
            out[path] = [_label(c) for c in dim.choices]
        elif isinstance(dim, IntRange):
            out[path] = _int_values(path, dim)
        elif dim.step is None:
            raise ValueError(
                f"sampler grid: {path} is a continuous range ({dim.low} to {dim.high}) "
                f"without listed values; give it a `step:`, or make it `type: categorical` "
                f"with `choices:`"
            )
        else:
            out[path] = _float_values(path, dim, dim.step)
    points = math.prod(len(v) for v in out.values())
    if points > MAX_GRID_POINTS:
        sizes = " x ".join(f"{len(v)} ({p})" for p, v in out.items())
        raise ValueError(
            f"sampler grid: the space has {points:,} points ({sizes}), more than "
            f"{MAX_GRID_POINTS:,}; list fewer values"
        )
    return out


def _int_values(path: str, dim: IntRange) -> list[int]:
    """An int range's grid: low, low + step, ... up to high (log ranges: every integer)."""
    step = 1 if dim.log else dim.step
    _check_count(path, dim, step, (dim.high - dim.low) // step + 1)
    return list(range(dim.low, dim.high + 1, step))


def _float_values(path: str, dim: FloatRange, step: float) -> list[float]:
    """A stepped float range's grid: low, low + step, ... up to high, as Optuna's ``step``
    discretises it (rounded, so 0.1 + 2 x 0.1 is 0.3)."""
    n = math.floor((dim.high - dim.low) / step + 1e-9) + 1
    _check_count(path, dim, step, n)
    return [round(dim.low + k * step, 12) for k in range(n)]


def _check_count(path: str, dim: FloatRange | IntRange, step: float, n: int) -> None:
    if n > MAX_GRID_POINTS:
        raise ValueError(
            f"sampler grid: {path} has {n:,} values ({dim.low} to {dim.high}, step "
            f"{step}), more than {MAX_GRID_POINTS:,}; give a larger `step:` or `choices:`"
        )


def _label(value: Any) -> str | int | float | bool | None:
    """Optuna stores only scalars; other categorical values travel as their JSON text."""
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return json.dumps(value)


def suggest(trial: optuna.Trial, space: dict[str, Dimension]) -> dict[str, Any]:
    """Sample one point: {key path: value}."""
    point: dict[str, Any] = {}
    for path, dim in space.items():
        if isinstance(dim, FloatRange):
            point[path] = trial.suggest_float(path, dim.low, dim.high, log=dim.log, step=dim.step)
        elif isinstance(dim, IntRange):
            point[path] = trial.suggest_int(path, dim.low, dim.high, log=dim.log, step=dim.step)
        else:
            labels = [_label(c) for c in dim.choices]
            picked = trial.suggest_categorical(path, labels)
            point[path] = dim.choices[labels.index(picked)]
    return point


def decode_params(params: dict[str, Any], space: dict[str, Dimension]) -> dict[str, Any]:
    """Optuna's stored params (labels) -> real values."""
    out = dict(params)
    for path, dim in space.items():
        if isinstance(dim, Categorical) and path in params:
            labels = [_label(c) for c in dim.choices]
            out[path] = dim.choices[labels.index(params[path])]
    return out


def point_to_diff(point: dict[str, Any]) -> dict[str, Any]:
    """{"policy.trend.lambda_future": 2.0} -> {"policy": {"trend": {"lambda_future": 2.0}}}."""
    diff: dict[str, Any] = {}
    for path, value in point.items():
        node = diff
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return diff
