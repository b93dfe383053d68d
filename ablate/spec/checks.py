"""Spec checks that need the benchmark adapter or the resolved variants (used by ablate.spec).

- options: the adapter's signature says which ``benchmark.options`` it takes, so a switched
  benchmark (``name: zarr`` over a MetaWorld base) names each option it refuses and the file
  that set it, before anything is built;
- adapter validation errors point at the (nested) option they came from;
- evaluation seed streams, the report's and the tuning trials' (ablate.spec.tuning), must not
  reach into the demo seeds (demos.demo_seed_block).
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING

from pydantic import ValidationError

from ablate.spec.errors import Provenance, SpecIssue, has_key

if TYPE_CHECKING:
    from ablate.spec.models import BenchmarkSpec, ResolvedVariant, StudySpec


def option_issues(bench: BenchmarkSpec, prov: Provenance) -> list[SpecIssue]:
    """Unknown benchmark names and options the adapter does not take, before building it."""
    from core_policy.envs import BenchmarkPluginError, benchmark_names
    from core_policy.envs.base import benchmark_factory

    try:  # installed plugins (entry points) are names like the built-ins
        names = benchmark_names()
        if bench.name not in names:
            msg = f"unknown benchmark; available: {', '.join(names)}"
            return [prov.issue("benchmark.name", msg, bench.name)]
        factory = benchmark_factory(bench.name)
    except BenchmarkPluginError as e:  # a clash or a plugin that fails to import
        return [prov.issue("benchmark.name", str(e), bench.name)]
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no introspectable signature: let the adapter judge
        return []
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return []
    takes = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    listed = ", ".join(takes) or "none"
    named_in = prov.file_of(("benchmark", "name"))

    def chosen(key: str | None = None) -> str:
        elsewhere = named_in and named_in != prov.file_of(("benchmark", "options", key or ""))
        return f"benchmark {bench.name!r}" + (f" (named in {named_in})" if elsewhere else "")

    issues = [
        prov.issue(
            f"benchmark.options.{key}",
            f"{chosen(key)} takes no option {key!r} (its options: {listed})",
            value,
        )
        for key, value in bench.options.items()
        if key not in takes
    ]
    for p in params:
        if p.default is p.empty and p.name in takes and p.name not in bench.options:
            msg = f"{chosen()} needs option {p.name!r}"
            issues.append(prov.issue("benchmark.options", msg))
    return issues


def adapter_validation_issues(
    bench: BenchmarkSpec, error: ValidationError, prov: Provenance
) -> list[SpecIssue]:
    """An adapter's pydantic error, pointed at the option (or nested option) it came from."""
    nested = [(k,) for k, v in bench.options.items() if isinstance(v, dict)]
    issues = []
    for err in error.errors():
        loc = tuple(err["loc"])
        base = next((p for p in [(), *nested] if has_key(bench.options, p + loc)), ())
        msg = str(err["msg"]).removeprefix("Value error, ")
        value = err.get("input", None)
        path = ("benchmark", "options", *base, *loc)
        issues.append(prov.issue(path, f"in benchmark {bench.name!r}: {msg}", value))
    return issues


def seed_issues(
    spec: StudySpec, resolved: dict[str, ResolvedVariant], prov: Provenance
) -> list[SpecIssue]:
    """Evaluation episodes must never start from a state a demonstration was recorded from."""
    from ablate.spec.tuning import KEY, tuning_seeds, tuning_streams
    from core_policy.envs.demos import demo_seed_block

    checked = [("eval.seeds", list(spec.eval.seeds), spec.eval.streams())]
    if spec.search is not None:
        checked.append((KEY, list(tuning_seeds(spec)), tuning_streams(spec)))
    issues = []
    for data_seed in sorted({r.data.seed for r in resolved.values()}):
        lo, hi = demo_seed_block(data_seed)
        for key, seeds, streams in checked:
            for first, last in streams:
                if first <= hi and lo <= last:
                    msg = (
                        f"eval seed {first} (env seeds {first}..{last}) overlaps the demo seeds "
                        f"{lo}..{hi} of data.seed {data_seed}; evaluation would replay training "
                        f"states"
                    )
                    issues.append(prov.issue(key, msg, seeds))
    return issues
