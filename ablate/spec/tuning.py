"""The episodes `ablate tune` scores its trials on: an evaluation-seed block the report never uses.

Every run of a study meets the same evaluation episodes, so a search that picks the best trial
on those episodes picks, in part, the config that happens to suit *those* initial states and
noise seeds; reported on the same episodes, the winner's number carries that selection (a
winner's curse). Tuning trials are therefore evaluated on ``search.eval_seeds`` and reports on
``eval.seeds``, and the two streams (episode i of eval seed s is env seed s + i) may not share an
env seed. Since the eval protocol is part of a run key, a trial's runs never collide with the
study's own runs either.

The default block, when ``search.eval_seeds`` is left out: as many seeds as ``eval.seeds``, the
first at the first multiple of :data:`TUNING_BLOCK` at or after the end of the report's last
stream, the next ones ``eval.episodes`` apart (eval seeds [100000] with 20 episodes -> [110000]).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING

from pydantic import ValidationError

from ablate.spec.errors import Provenance, SpecIssue
from ablate.spec.models import EvalProtocol, StudySpec

if TYPE_CHECKING:
    from ablate.spec.models import VariantSpec

TUNING_BLOCK = 10_000
KEY = "search.eval_seeds"


def default_tuning_seeds(protocol: EvalProtocol) -> tuple[int, ...]:
    """The derived block (module docstring): disjoint from ``protocol``'s streams by construction,
    because it starts at or after their end."""
    end = max(s + protocol.episodes for s in protocol.seeds)  # first env seed past every stream
    start = -(-end // TUNING_BLOCK) * TUNING_BLOCK
    return tuple(start + i * protocol.episodes for i in range(len(protocol.seeds)))


def tuning_seeds(spec: StudySpec) -> tuple[int, ...]:
    """``search.eval_seeds`` if set, else the derived default."""
    explicit = spec.search.eval_seeds if spec.search is not None else None
    return explicit or default_tuning_seeds(spec.eval)


def tuning_eval(spec: StudySpec) -> EvalProtocol:
    """The spec's eval protocol with the tuning seeds (re-validated, never copied with update)."""
    data = spec.eval.model_dump(mode="json")
    return EvalProtocol.model_validate({**data, "seeds": list(tuning_seeds(spec))})


def tuning_spec(spec: StudySpec, variants: Sequence[VariantSpec]) -> StudySpec:
    """The tuning study as a plain study: the trials are its variants (the first one is its
    baseline and method) and it is evaluated on the tuning seeds."""
    data = spec.model_dump(mode="json", exclude_unset=True, exclude={"variants", "search"})
    data["eval"] = {**data.get("eval", {}), "seeds": list(tuning_seeds(spec))}
    data["variants"] = [v.model_dump(mode="json") for v in variants]
    data["baseline"] = data["method"] = variants[0].name
    return StudySpec.model_validate(data)


def _streams(seeds: Sequence[int], episodes: int) -> list[tuple[int, int]]:
    return [(s, s + episodes - 1) for s in seeds]


def tuning_seed_issues(spec: StudySpec, prov: Provenance) -> list[SpecIssue]:
    """Tuning episodes that are also report episodes, or tuning seeds that overlap each other.

    Issues name ``search.eval_seeds`` (also for the derived default, which can only fail at the
    edge of the seed range).
    """
    if spec.search is None:
        return []
    seeds = tuning_seeds(spec)
    derived = "" if spec.search.eval_seeds else " (derived default; set search.eval_seeds)"
    try:
        tuning_eval(spec)
    except ValidationError as e:
        msg = "; ".join(str(err["msg"]).removeprefix("Value error, ") for err in e.errors())
        return [prov.issue(KEY, f"{msg}{derived}", list(seeds))]
    issues = []
    ours = _streams(seeds, spec.eval.episodes)
    for (t0, t1), (s0, s1) in itertools.product(ours, spec.eval.streams()):
        if t0 <= s1 and s0 <= t1:
            msg = (
                f"tuning eval seed {t0} (env seeds {t0}..{t1}) overlaps eval seed {s0} of "
                f"eval.seeds (env seeds {s0}..{s1}); trials must be scored on other episodes "
                f"than the report's{derived}"
            )
            issues.append(prov.issue(KEY, msg, list(seeds)))
    return issues


def tuning_streams(spec: StudySpec) -> list[tuple[int, int]]:
    """(first, last) env seed of every tuning eval seed's episodes; none without ``search:``."""
    return [] if spec.search is None else _streams(tuning_seeds(spec), spec.eval.episodes)
