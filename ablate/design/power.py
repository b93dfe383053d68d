"""Power planning before training: what difference can a declared design resolve?

``ablate plan SPEC --design`` answers it from the design alone (tasks x seeds x episodes,
per-task or mixed training) and a variance model with two levels, the same two levels the
report's intervals carry (see :mod:`ablate.report.uncertainty`):

- episodes: a paired difference of two success rates on n shared episodes has variance
  2 p (1 - p) (1 - rho) / n, with p the success rate and rho the correlation of the paired
  outcomes (rho = 0 by default: no credit for pairing, the conservative choice);
- seeds: each variant's run differs from its expectation by a seed effect of SD sigma, so a
  difference of two cells with S seeds each carries 2 sigma^2 / S when the variants of a seed
  share nothing (independent seeds), and 2 sigma^2 (1 - r) / S when their seed effects are
  correlated at r (seeds as blocks: ablate.report.seed_blocks; the report measures r from 2
  seeds on, the planner takes it from earlier studies or ``--seed-correlation``). With
  per-task training each task's runs have their own seed effects (the variance of the mean
  over M tasks is divided by M); one mixed-training run serves every task, so its seed effect
  is not averaged away.

Repeated evaluations of one run (``best_k_mean`` over K epochs) are not independent draws and
are not counted: a run contributes one evaluation's episodes. p and sigma are stated defaults
(p = 0.5, the widest binomial case; sigma = 10 pp), or the values measured by earlier studies on
the same tasks in the same work directory when there are any (the output says which; they are
read by :mod:`ablate.report.design`, which stands above the tracking store).

Half-width = 1.96 SD(Δ); minimum detectable effect at 80% power (two-sided 5% test) =
(1.96 + 0.84) SD(Δ).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from ablate.design.clipping import Clipping
from ablate.rules import DEFAULT_SEED_SD
from ablate.spec.models import StudySpec

Z_95, Z_80 = 1.959964, 0.841621
DEFAULT_RATE = 0.5


@dataclass(frozen=True)
class Assumptions:
    success_rate: float = DEFAULT_RATE
    seed_sd: float = DEFAULT_SEED_SD
    episode_corr: float = 0.0
    source: str = "ablate defaults (p = 0.5, seed SD 10 pp, no pairing credit)"
    seed_corr: float | None = None  # two variants' seed effects at one seed; None: unknown
    seed_corr_source: str = ""

    def independent(self) -> Assumptions:
        """The same, with the variants of a seed assumed to share nothing."""
        from dataclasses import replace

        return replace(self, seed_corr=None, seed_corr_source="")


@dataclass(frozen=True)
class Design:
    tasks: int
    seeds: int
    episodes: int  # per task and evaluation (all eval seeds together)
    training: str  # per_task | mixed
    checkpoint: str

    @classmethod
    def of(cls, spec: StudySpec) -> Design:
        return cls(
            tasks=len(spec.tasks),
            seeds=len(spec.seeds),
            episodes=spec.eval.episodes * len(spec.eval.seeds),
            training=spec.training,
            checkpoint=spec.eval.checkpoint,
        )


def blocked(design: Design, a: Assumptions) -> bool:
    """Whether the report will treat seeds as blocks: a correlation is assumed and at least
    two seeds let the report measure the interaction (one seed: independent seeds)."""
    return a.seed_corr is not None and design.seeds >= 2


def delta_sd(design: Design, a: Assumptions) -> float:
    """SD of the paired difference of two variants' mean success (fractions)."""
    p, n, s, m = a.success_rate, design.episodes, design.seeds, design.tasks
    episode = 2 * p * (1 - p) * (1 - a.episode_corr) / n
    share = (a.seed_corr or 0.0) if blocked(design, a) else 0.0
    seed = 2 * a.seed_sd**2 * (1 - share)
    if design.training == "mixed":
        return math.sqrt(seed / s + episode / (s * m))
    return math.sqrt((seed + episode) / (s * m))


@dataclass
class DesignReport:
    study: str
    design: Design
    assumptions: Assumptions
    delta_half_width_pp: float
    min_detectable_effect_pp: float
    baseline: str
    variants: list[dict[str, Any]] = field(default_factory=list)
    effect_pp: float | None = None
    clipping: dict[str, Clipping] = field(default_factory=dict)
    independent_half_width_pp: float | None = None  # the same, assuming independent seeds
    independent_mde_pp: float | None = None

    @property
    def resolvable(self) -> bool | None:
        if self.effect_pp is None:
            return None
        return self.min_detectable_effect_pp <= self.effect_pp

    def to_json(self) -> dict[str, Any]:
        return {
            "study": self.study,
            "design": asdict(self.design),
            "assumptions": asdict(self.assumptions),
            "baseline": self.baseline,
            "delta_half_width_pp": round(self.delta_half_width_pp, 3),
            "min_detectable_effect_pp": round(self.min_detectable_effect_pp, 3),
            "seeds_as_blocks": blocked(self.design, self.assumptions),
            "independent_seeds": {
                "delta_half_width_pp": _r3(self.independent_half_width_pp),
                "min_detectable_effect_pp": _r3(self.independent_mde_pp),
            },
            "effect_pp": self.effect_pp,
            "resolvable": self.resolvable,
            "seed_sd_observable": self.design.seeds >= 2,
            "variants": [
                {**v, **self.clipping[v["variant"]].to_json()}
                if v["variant"] in self.clipping
                else v
                for v in self.variants
            ],
        }

    def lines(self) -> list[str]:
        d, a = self.design, self.assumptions
        out = [
            f"design of study {self.study}: {d.tasks} task(s) x {d.seeds} seed(s) x "
            f"{d.episodes} episode(s) per task and evaluation, {d.training} training, "
            f"checkpoint {d.checkpoint} (repeated evaluations of a run not counted)",
            f"assumed: success {100 * a.success_rate:.0f}%, seed-to-seed SD "
            f"{100 * a.seed_sd:.1f} pp, paired-episode correlation {a.episode_corr:.2f} "
            f"[{a.source}]",
            f"Δ vs {self.baseline}: expected 95% half-width ±{self.delta_half_width_pp:.1f} pp; "
            f"minimum detectable effect at 80% power {self.min_detectable_effect_pp:.1f} pp"
            + (
                f" (seeds as blocks: variants of one seed correlated at {a.seed_corr:.2f} "
                f"[{a.seed_corr_source}]); assuming independent seeds "
                f"±{self.independent_half_width_pp:.1f} pp, {self.independent_mde_pp:.1f} pp"
                if blocked(d, a)
                else " (independent seeds"
                + (
                    "; one seed cannot show how much the variants of a seed share)"
                    if d.seeds < 2
                    else "; --seed-correlation R shows what seeds as blocks would gain)"
                )
            ),
        ]
        if d.seeds < 2:
            out.append(
                "one seed per cell: the seed-to-seed SD cannot be measured, so the report's "
                f"intervals rest on the assumed {100 * a.seed_sd:.1f} pp and under-cover if the "
                "real one is larger; with 2 or more seeds it is measured from the study itself"
            )
        for c in self.clipping.values():
            share = "unknown" if c.fraction is None else f"{100 * c.fraction:.1f}%"
            use = "" if c.supervised else ", unused: no future loss"
            out.append(
                f"clipped future targets of {c.variant} (offsets {list(c.offsets)}{use}): "
                f"{share} [episode lengths from {c.source}]"
            )
        if self.effect_pp is not None and not self.resolvable:
            out.append(
                f"warning: this design cannot resolve an effect of {self.effect_pp:g} pp "
                f"(needs {self.min_detectable_effect_pp:.1f}); add seeds, episodes or tasks"
            )
        return out


def design_report(
    spec: StudySpec,
    assumptions: Assumptions | None = None,
    effect_pp: float | None = None,
    clipping: dict[str, Clipping] | None = None,
) -> DesignReport:
    a = assumptions or Assumptions()
    design = Design.of(spec)
    sd = 100 * delta_sd(design, a)
    independent = 100 * delta_sd(design, a.independent())
    variants = [
        {"variant": v.name, "axis": v.axis}
        | (
            {}
            if v.name == spec.baseline
            else {
                "delta_half_width_pp": round(Z_95 * sd, 3),
                "min_detectable_effect_pp": round((Z_95 + Z_80) * sd, 3),
            }
        )
        for v in spec.variants
    ]
    return DesignReport(
        spec.name,
        design,
        a,
        Z_95 * sd,
        (Z_95 + Z_80) * sd,
        spec.baseline,
        variants,
        effect_pp,
        clipping or {},
        Z_95 * independent,
        (Z_95 + Z_80) * independent,
    )


def _r3(value: float | None) -> float | None:
    return None if value is None else round(value, 3)
