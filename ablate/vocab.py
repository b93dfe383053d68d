"""The store's vocabulary: the contract between tracking (writer) and results/report (readers).

MLflow is the store; these names are how ablate finds its runs in it (named ``vocab``, not
``records``: run records are the exported Parquet evidence of :mod:`ablate.tracking.bundle`). Keep every tag and metric
name here so that writer and readers can never drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# Tags on every ablate-made MLflow run.
TAG_KIND = "ablate.kind"  # "study" (parent run) | "run" (trained RunSpec) | "reference" (imported)
TAG_STUDY = "ablate.study"
TAG_VARIANT = "ablate.variant"
TAG_AXIS = "ablate.axis"
TAG_RUN_KEY = "ablate.run_key"
TAG_SEED = "ablate.seed"
TAG_TASK = "ablate.task"  # a task name, or MIXED for one policy over all tasks
TAG_PARAMS = "ablate.params"  # total parameter count of the policy
TAG_CPUS = "ablate.cpus"  # CPUs the run was granted (its torch threads): throughput per thread
TAG_IMPORTED = "ablate.imported"  # "true" on published numbers imported from a CSV
TAG_ERROR = "ablate.error"  # why the run failed or was stopped (removed once it finishes)
TAG_PREVIOUS_ERROR = "ablate.previous_error"  # the error of an earlier launch of a resumed run
# Tags on the study's parent run.
TAG_BASELINE = "ablate.baseline"
TAG_METHOD = "ablate.method"
TAG_CHECKPOINT_RULE = "ablate.checkpoint_rule"
TAG_BENCHMARK = "ablate.benchmark"
TAG_VARIANTS = "ablate.variants"  # JSON list of variant names in spec order (report columns)
# Tags on imported reference runs (ablate import-results).
TAG_CATEGORIES = "ablate.categories"  # JSON {task: category} from the CSV's category column
TAG_SOURCE = "ablate.source"  # file name the published numbers were imported from
# Published numbers of another benchmark (the paper's RoboTwin2.0, DexArt, ...): their tasks
# are not the study's, so they stand beside it (report/paper.py), never in its tables or Δs.
TAG_REFERENCE_BENCHMARK = "ablate.reference.benchmark"
TAG_REFERENCE_OF = "ablate.reference.of"  # the study's variant a published system stands for
TAG_REFERENCE_SYSTEM = "ablate.reference.system"  # its column name (the variant adds @ benchmark)
# Added by orchestration (scheduler/tracking).
TAG_SOURCE_RUN = "ablate.source_run"  # run id a child was copied from (same key, trained once)
TAG_SOURCE_STUDY = "ablate.source_study"  # study of that source run
TAG_RESUMED_FROM = "ablate.resumed_from_epoch"  # epoch of the checkpoint a resumed run started from
TAG_ATTEMPTS = "ablate.attempts"  # how many times the driver launched this run
TAG_CHECKPOINT_RECOVERY = "ablate.checkpoint_recovery"  # a damaged checkpoint set aside, how
TAG_TRAINING = "ablate.training"  # per_task | mixed (on runs and the study parent)
TAG_HOST = "ablate.host"  # machine that trained the run (checkpoints live in its run dir)
TAG_TRIAL = "ablate.trial"  # Optuna trial number of a run made by `ablate tune`
TAG_SPEC_DIGEST = (
    "ablate.spec_digest"  # sha256 of the validated spec (canonical JSON), on the parent
)
TAG_COMMAND = "ablate.command"  # the latest `ablate run` command line, on the study parent
TAG_PRUNED = "ablate.pruned"  # "true" on a run stopped because its tuning trial was pruned
# On runs loaded from run records (`ablate import DIR`): the sha256 of the bundle's manifest and
# the folder it was read from; a FINISHED imported run counts as cached and as measured.
TAG_RECORDS_MANIFEST = "ablate.records.manifest"
TAG_RECORDS_SOURCE = "ablate.records.source"
# On a run imported with --keep-mismatched: the key the current code plans for its slot.
TAG_RECORDS_PLANNED_KEY = "ablate.records.planned_key"
# What a run trained with (ablate.code_identity.run_environment, from the worker that ran it):
# ablate.env.code_version, .numerics_digest, .git_commit, .git_dirty, .torch, .numpy, ...
TAG_ENV_PREFIX = "ablate.env."
TAG_GIT_COMMIT = TAG_ENV_PREFIX + "git_commit"
TAG_GIT_DIRTY = TAG_ENV_PREFIX + "git_dirty"

# Artifacts of a child run.
# One table per evaluation, episodes/<epoch>.json, in MLflow's table format {"columns": [...],
# "data": [[...]]}: an evaluation writes its own rows, never the run's whole history again.
ARTIFACT_EPISODES_DIR = "episodes"
# The single table of every evaluation that runs logged before (same format); still read.
ARTIFACT_EPISODES = "episodes.json"
ARTIFACT_CONFIG = "config.yaml"  # the resolved RunSpec identity (what the run key hashes)
ARTIFACT_CHECKPOINT_DIR = "checkpoint"  # final checkpoint file(s)
ARTIFACT_SPEC = "spec.yaml"  # on the study parent: the merged, validated spec
EPISODE_COLUMNS = ("epoch", "task", "eval_seed", "seed", "success", "steps", "first_success_step")

MIXED = "mixed"
DEFAULT_REFERENCE_AXIS = "published"  # the axis imported reference columns are summarised under

# Metrics. Evaluation metrics use step = epoch.
METRIC_SUCCESS = "eval/success"  # mean over the evaluated tasks
METRIC_TASK_SUCCESS = "eval/success/{task}"
METRIC_TASK_EPISODES = "eval/episodes/{task}"
METRIC_MECHANISM_PREFIX = "mech/"  # mech/gate, mech/trend_effect... (execution.mechanism)
METRIC_PHASE_PREFIX = "time/"  # time/demos_s, eval_s, train_s of the attempt that finished
METRIC_RUN_SECONDS = "time/run_s"  # wall seconds of every attempt together
METRIC_ATTEMPT_SECONDS = "time/attempt_s"  # wall seconds of one attempt, step = attempt number
METRIC_STUDY_WALL = "study/wall_s"  # on the parent: wall time of each `ablate run` invocation

# Detail columns `ablate report` writes after the value columns of per_task.csv, named
# "<column> <detail>"; the reference importer skips them, so that CSV imports again.
PER_TASK_DETAILS = ("std", "ci_low", "ci_high", "interim")
# The study's state on every row of per_task.csv and summary.csv (interim: planned runs are
# still missing; complete; unplanned: no plan to measure against); also skipped on import.
STUDY_STATUS_COLUMN = "study_status"
# Row labels of per_task.csv's averages, which the reference importer skips.
CATEGORY_AVG = "Category Avg."
OVERALL = "Overall"

KIND_STUDY, KIND_RUN, KIND_REFERENCE = "study", "run", "reference"
# `ablate eval`: a finished run's checkpoint evaluated again, stored as an MLflow child of that
# run, tagged with what it evaluated; reports leave it out unless --include-extra-evals.
KIND_EXTRA_EVAL = "extra_eval"
TAG_EVAL_OF = "ablate.eval_of"  # the MLflow run id whose checkpoint was evaluated
TAG_EVAL_EPOCH = "ablate.eval_epoch"  # the checkpoint's epoch
TAG_EVAL_SEED = "ablate.eval_seed"  # first env seed of the episodes (episode i: seed + i)
TAG_EVAL_EPISODES = "ablate.eval_episodes"  # episodes per task

# Columns of the tidy results table (one row per run x task x evaluated epoch).
TIDY_COLUMNS = [
    "study", "variant", "label", "axis", "task", "category", "seed", "epoch", "success",
    "episodes", "params", "run_key", "imported", "status", "run_id",
]  # fmt: skip


@dataclass(frozen=True)
class EvalPoint:
    """Success of one run on one task at one evaluated epoch (fraction in [0, 1])."""

    epoch: int
    task: str
    success: float
    episodes: int


@dataclass(frozen=True)
class PlannedRun:
    """One run a spec plans, as a report or an import matches it against the runs it has."""

    variant: str
    axis: str
    task: str  # a task name, or MIXED
    seed: int
    run_key: str

    @property
    def slot(self) -> tuple[str, str]:
        return self.variant, self.run_key

    def describe(self) -> str:
        return f"{self.task} seed {self.seed}"


@dataclass
class RunRecord:
    """One tracked run of a study, as every reader gives it (MLflow store or run records)."""

    study: str
    variant: str
    axis: str
    task: str  # task name or MIXED
    seed: int
    run_key: str
    status: str  # MLflow status: FINISHED | RUNNING | FAILED | KILLED | SCHEDULED
    params: int | None = None
    evals: list[EvalPoint] = field(default_factory=list)
    imported: bool = False
    mlflow_run_id: str | None = None
    artifact_uri: str | None = None  # where its episode tables are (read without a lookup)
    tags: dict[str, str] = field(default_factory=dict)  # every tag the run carries
    config: dict[str, str] = field(default_factory=dict)  # the flattened identity (its params)
    metrics: dict[str, float] = field(default_factory=dict)  # the latest value of each metric
    start_time: int | None = None  # ms since the epoch; readers give runs oldest first
    end_time: int | None = None
    name: str | None = None  # the run's name in the store (variant/task/s<seed>)


def spec_digest(spec: Any) -> str:
    """sha256 of the validated spec (a StudySpec): two studies with one digest declared the same
    thing. Here, not in the tracker, so the MLflow-free completeness check can compute it."""
    from core_policy.digest import sha256_of

    return sha256_of(spec.model_dump(mode="json"))
