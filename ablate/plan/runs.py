"""Planning: a validated StudySpec becomes the list of runs to train, each with a content hash.

The run key is what makes studies resumable and deduplicated: it hashes exactly what determines
a trained policy and its evaluations (resolved configs, seed, dataset, code version) and nothing
that merely names it (study, variant, axis, labels, paths). Two variants that resolve to the
same config therefore share a key and train once, also across studies in one work directory.

Excluded from the key on purpose: ``train.num_threads`` (set from resources; speed only),
``eval.checkpoint`` (a reporting rule over the logged evaluations) and ``resources``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from pydantic import BaseModel, ConfigDict

from ablate.code_identity import CODE_VERSION
from ablate.plan.param_cache import cached_param_count
from ablate.spec.loading import resolve_variants
from ablate.spec.models import (
    BenchmarkInfo,
    BenchmarkSpec,
    DataSpec,
    EvalProtocol,
    Resources,
    StudySpec,
)
from ablate.vocab import MIXED
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.digest import sha256_of


def component_versions(policy: PolicyConfig) -> dict[str, int]:
    """Versions of components whose code changed for some variants only: they enter the run
    keys of the configurations that use them and leave every other key as it was.

    diffusion_predictor 2: the whole trend predictor (F_phi + denoiser) is parameter-matched to
    F_phi + the MLP head (it was the head alone, which left the denoiser 20 units wide).
    """
    t = policy.trend
    return {"diffusion_predictor": 2} if t.enabled and t.predictor == "diffusion" else {}


__all__ = ["CODE_VERSION", "RunSpec", "component_versions", "count_params", "identity", "plan"]


class RunSpec(BaseModel):
    """One trainable unit: a variant on one task (or all tasks, mixed) with one seed."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    study: str
    variant: str
    axis: str
    task: str  # a task name, or MIXED
    tasks: tuple[str, ...]  # what the policy is trained and evaluated on
    seed: int
    benchmark: BenchmarkSpec
    data: DataSpec
    policy: PolicyConfig
    train: TrainConfig
    eval: EvalProtocol
    resources: Resources
    dataset_digest: str
    run_key: str
    params: int

    @property
    def name(self) -> str:
        return f"{self.variant}/{self.task}/s{self.seed}"

    def identity(self) -> dict[str, Any]:
        """Everything the run key hashes (also logged as the run's config.yaml)."""
        return identity(
            self.benchmark,
            self.tasks,
            self.data,
            self.dataset_digest,
            self.policy,
            self.train,
            self.eval,
            self.seed,
        )


def dataset_digest(bench: BenchmarkSpec, tasks: tuple[str, ...], data: DataSpec) -> str:
    """Digest of the demo request; uses the adapter's own digest function when it has one."""
    from core_policy.envs import dataset_digest as adapter_digest

    return str(adapter_digest(bench.name, list(tasks), data.demos, data.seed, **bench.options))


def identity(
    bench: BenchmarkSpec,
    tasks: tuple[str, ...],
    data: DataSpec,
    digest: str,
    policy: PolicyConfig,
    train: TrainConfig,
    eval_: EvalProtocol,
    seed: int,
) -> dict[str, Any]:
    # Config fields added after runs were keyed stay out of the dumps while at their defaults
    # (core_policy.config._Versioned), so adding an option does not orphan finished runs.
    ident = {
        "code_version": CODE_VERSION,
        **({"components": versions} if (versions := component_versions(policy)) else {}),
        "benchmark": {"name": bench.name, "options": bench.options},
        "tasks": list(tasks),
        "data": data.model_dump(mode="json"),
        "dataset_digest": digest,
        "policy": policy.model_dump(mode="json"),
        "train": train.model_dump(mode="json", exclude={"num_threads"}),
        "eval": eval_.model_dump(mode="json", exclude={"checkpoint"}),
        "seed": seed,
    }
    return ident


@lru_cache(maxsize=256)
def _params(policy_json: str) -> int:
    return cached_param_count(policy_json)


def count_params(policy: PolicyConfig) -> int:
    """Total trainable parameters (built on the meta device; cached on disk per machine)."""
    return _params(policy.model_dump_json())


def plan(spec: StudySpec, info: BenchmarkInfo | None = None) -> list[RunSpec]:
    """All runs of ``spec``: variant x (task | mixed) x seed, in spec order. Deterministic."""
    resolved = resolve_variants(spec, info)
    groups = [(MIXED, spec.tasks)] if spec.training == "mixed" else [(t, (t,)) for t in spec.tasks]
    runs: list[RunSpec] = []
    for v in spec.variants:
        r = resolved[v.name]
        params = count_params(r.policy)
        for task, tasks in groups:
            digest = dataset_digest(spec.benchmark, tasks, r.data)
            for seed in spec.seeds:
                train = TrainConfig.model_validate({**r.train.model_dump(), "seed": seed})
                ident = identity(
                    spec.benchmark, tasks, r.data, digest, r.policy, train, spec.eval, seed
                )
                runs.append(
                    RunSpec(
                        study=spec.name,
                        variant=v.name,
                        axis=v.axis,
                        task=task,
                        tasks=tasks,
                        seed=seed,
                        benchmark=spec.benchmark,
                        data=r.data,
                        policy=r.policy,
                        train=train,
                        eval=spec.eval,
                        resources=spec.resources,
                        dataset_digest=digest,
                        run_key=sha256_of(ident),
                        params=params,
                    )
                )
    return runs
