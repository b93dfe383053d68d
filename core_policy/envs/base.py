"""The benchmark interface the orchestrator talks to, and the registry that names benchmarks.

The orchestrator never imports a simulator: it asks `get_benchmark(name, **options)` for an object
that lists tasks, builds (or finds) the demonstration dataset, and optionally builds an evaluator.
Dataset-only benchmarks (an existing DP3-layout zarr from RoboTwin, LIBERO, ...) implement the same
interface and return no evaluator, so a study can train on them without any code change.

Benchmarks are named by the "ablate.benchmarks" entry-point group: an installed package that
declares ``my_sim = "my_lab.bench:MySimBenchmark"`` there is usable as ``benchmark: {name:
my_sim}`` with no change here. Discovery reads metadata only; a plugin's module is imported when
its benchmark is first used.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from core_policy.evaluate import Evaluator


@dataclass(frozen=True)
class DatasetRef:
    """Where a finished DP3-layout zarr lives and the digest that identifies its content.

    The digest goes into run keys: two runs on the same digest trained on the same data.
    """

    path: Path
    digest: str


class Benchmark(ABC):
    """One benchmark suite: tasks, their categories, dimensions, demo datasets, evaluators."""

    name: str = "abstract"
    # Side of the square colour frames its demos and evaluators carry beside the point clouds
    # (Frame.image, data/image); None: it renders none, so no image policy can train on it.
    image_size: int | None = None

    @abstractmethod
    def tasks(self) -> list[str]:
        """All task names this benchmark knows, in a stable order (task ids index into it)."""

    @abstractmethod
    def categories(self) -> dict[str, str]:
        """task -> category (e.g. difficulty), used to group results in reports."""

    @property
    @abstractmethod
    def state_dim(self) -> int:
        """Length of the robot state vector fed to the policy (data/state last axis)."""

    @property
    @abstractmethod
    def action_dim(self) -> int:
        """Length of an action vector (data/action last axis)."""

    @abstractmethod
    def make_dataset(
        self,
        tasks: str | Sequence[str],
        n_demos: int,
        seed: int,
        cache_dir: str | Path,
        progress: bool = True,
    ) -> DatasetRef:
        """Return a DP3-layout zarr with `n_demos` episodes per task (built or found in the cache).

        Several tasks give one "mixed" dataset whose meta/episode_task indexes into attrs["tasks"]
        in the order given here.
        """

    @abstractmethod
    def dataset_digest(self, tasks: str | Sequence[str], n_demos: int, seed: int) -> str:
        """The digest make_dataset would return for these arguments, without building anything
        (run keys are planned before any data exists)."""

    def episode_lengths(
        self, tasks: str | Sequence[str], n_demos: int, seed: int, cache_dir: str | Path
    ) -> tuple[list[int], str] | None:
        """Frame counts of the episodes make_dataset would return, and where they come from,
        without generating anything (planning asks this); None when they cannot be known."""
        return None

    def make_evaluator(self, task: str) -> Evaluator | None:
        """An evaluator for closed-loop rollouts of `task`, or None when there is no simulator."""
        self.check_tasks([task])
        return None

    def check_tasks(self, tasks: str | Sequence[str]) -> list[str]:
        """Normalise to a list and fail with the valid names when one is unknown or repeated."""
        names = [tasks] if isinstance(tasks, str) else list(tasks)
        if not names:
            raise ValueError(f"{self.name}: no task given")
        known = self.tasks()
        unknown = [t for t in names if t not in known]
        if unknown:
            raise ValueError(
                f"{self.name}: unknown task(s) {unknown}; valid tasks are: {', '.join(known)}"
            )
        dupes = sorted({t for t in names if names.count(t) > 1})
        if dupes:
            raise ValueError(f"{self.name}: task(s) listed twice: {dupes}")
        return names


BenchmarkFactory = Callable[..., Benchmark]

ENTRY_POINT_GROUP = "ablate.benchmarks"
"""Entry-point group a lab's package declares its benchmarks in, ``name = "module:Class"``
(a plain string: core_policy never imports the orchestrator that reads it)."""

_OWN_DISTRIBUTION = "ablate"  # the distribution that ships core_policy and its two benchmarks

# The two benchmarks of this repository, also declared as entry points in its pyproject.toml.
# This table is the fallback for a source tree whose distribution metadata is absent or predates
# those entry points (not installed, or not reinstalled since): the same names, the same targets.
_BUILTIN: dict[str, str] = {
    "metaworld": "core_policy.envs.metaworld:MetaWorldBenchmark",
    "zarr": "core_policy.envs.zarr_benchmark:ZarrBenchmark",
    "gym": "core_policy.envs.gym_door:GymBenchmark",  # no entry point needed: built-in table
}
_BUILTIN_SOURCE = "core_policy's built-in table"


class BenchmarkPluginError(RuntimeError):
    """A benchmark plugin that cannot be used: two sources declare one name, or its module fails
    to import. The message names the plugin, its entry point and the cause, since the traceback
    of an import inside the registry says nothing about which installed package is at fault."""


@dataclass(frozen=True)
class _Entry:
    """One registered benchmark: "module:attribute" (imported on first use, so that listing
    benchmarks or building the dataset-only one never imports MuJoCo or a lab's simulator) or
    an already imported factory, and where it was declared (for clash and import errors)."""

    target: str | BenchmarkFactory
    source: str


_registry: dict[str, _Entry] | None = None  # filled on first use by _discover


def _entry_point_source(ep: importlib.metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    where = (
        f"distribution {dist.name} {dist.version}"
        if dist is not None
        else "an unknown distribution"
    )
    return f"entry point '{ep.name} = {ep.value}' of {where} (group {ENTRY_POINT_GROUP!r})"


def _discover() -> dict[str, _Entry]:
    """The registry: built-ins, then every installed ``ablate.benchmarks`` entry point.

    Reads distribution metadata only; no plugin module is imported here. Cached: a package
    installed after the first call is seen by the next process (Ray workers are new processes).
    """
    global _registry
    if _registry is not None:
        return _registry
    found = {name: _Entry(target, _BUILTIN_SOURCE) for name, target in _BUILTIN.items()}
    for ep in sorted(
        importlib.metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name
    ):
        dist = getattr(ep, "dist", None)
        source = _entry_point_source(ep)
        own = dist is not None and dist.name == _OWN_DISTRIBUTION
        if own and found.get(ep.name, _Entry("", "")).source == _BUILTIN_SOURCE:
            found[ep.name] = _Entry(ep.value, f"{source}, built-in")  # installed form of one
            continue
        if ep.name in found:
            if found[ep.name].source == source:
                continue  # one distribution seen twice on sys.path (e.g. a checkout and a copy)
            raise BenchmarkPluginError(
                f"benchmark {ep.name!r} is declared twice: by {found[ep.name].source} and by "
                f"{source}; uninstall one of them or rename its entry point"
            )
        found[ep.name] = _Entry(ep.value, source)
    _registry = found
    return found


def register_benchmark(name: str, factory: str | BenchmarkFactory) -> None:
    """Add a benchmark under `name` in this process (a factory or a lazy "module:attribute").

    Ray workers do not see it: a benchmark a study runs on belongs in an entry point.
    """
    registry = _discover()
    if name in registry:
        raise ValueError(f"benchmark {name!r} is already registered (by {registry[name].source})")
    registry[name] = _Entry(factory, "register_benchmark()")


def benchmark_names() -> list[str]:
    """Names accepted by get_benchmark: built-ins, installed plugins, registered factories."""
    return sorted(_discover())


def benchmark_source(name: str) -> str:
    """Where `name` was declared (a built-in, an entry point of some distribution, ...)."""
    return _lookup(name).source


def _lookup(name: str) -> _Entry:
    registry = _discover()
    try:
        return registry[name]
    except KeyError:
        raise ValueError(
            f"unknown benchmark {name!r}; available: {', '.join(sorted(registry))}"
        ) from None


def benchmark_factory(name: str) -> BenchmarkFactory:
    """The class (or factory) registered as `name`; its signature lists the benchmark's options.

    The first call for a plugin imports its module; any failure there becomes one
    BenchmarkPluginError naming the plugin, its entry point and the error.
    """
    entry = _lookup(name)
    if not isinstance(entry.target, str):
        return entry.target
    module, _, attr = entry.target.partition(":")
    try:
        factory = importlib.import_module(module)
        for part in filter(None, attr.split(".")):
            factory = getattr(factory, part)
    except Exception as e:
        raise BenchmarkPluginError(
            f"benchmark {name!r} ({entry.source}) cannot be loaded: importing "
            f"{entry.target!r} failed with {type(e).__name__}: {e}"
        ) from e
    if not callable(factory):
        raise BenchmarkPluginError(
            f"benchmark {name!r} ({entry.source}): {entry.target!r} is not a class or factory"
        )
    return factory  # type: ignore[return-value]


def get_benchmark(name: str, **options: Any) -> Benchmark:
    """Build the benchmark `name` with its options (e.g. camera settings, or a zarr path)."""
    return benchmark_factory(name)(**options)


def dataset_digest(
    name: str, tasks: str | Sequence[str], n_demos: int, seed: int, **options: Any
) -> str:
    """Digest of the dataset `get_benchmark(name, **options).make_dataset(...)` would return."""
    return get_benchmark(name, **options).dataset_digest(tasks, n_demos, seed)
