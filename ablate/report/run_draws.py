"""One run's success, drawn: the evaluation-state level of the report's posterior, and the rule.

Every run of every variant and seed of an ablate study meets the same evaluation episodes: the
same initial states (episode i of eval seed s is env seed s + i) and the same diffusion noise.
The estimand is success over the task's initial-state distribution, so the states themselves
are a sample, shared by every run. A replicate therefore draws **one Bayesian-bootstrap weight
vector per task** over its evaluation states, shared by every run, evaluation and variant, and
a run's rate in that replicate is the weighted mean of its outcomes on those states:

- a variant's mean over seeds keeps the sampling error of the states (state difficulty), which
  no number of training seeds removes;
- a difference X - Y is paired: a state easy or hard for both cancels, and what is left is the
  variant x state interaction plus each run's own luck, as it should be;
- a selecting rule (best K of E evaluations) re-selects on evaluations that are correlated the
  way the real ones are (the same states, the same weights).

**Prior atom.** The weights are the posterior of a Dirichlet process with base mass 1: besides
the n observed states there is one unseen state, with weight Dirichlet(1, ..., 1 | 1) like the
others, whose outcome for a run is drawn from the Jeffreys prior Beta(1/2, 1/2) (one draw per
run, shared by its evaluations). A 0/n or n/n run is then not certainty, and a single run's
posterior mean is (k + 1/2) / (n + 1), the Jeffreys posterior mean.

Runs whose per-episode outcomes are unknown (no ``episodes/<epoch>.json``, nor an older
run's ``episodes.json``) fall back to independent Jeffreys draws per evaluation: nothing
pairs them, and the caption says which labels did.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ablate.report.stats import Interval, jeffreys_interval

JEFFREYS = 0.5  # Beta(1/2, 1/2): the Jeffreys prior of a binomial rate
PRIOR_MASS = 1.0  # Dirichlet-process base mass: one unseen state beside the observed ones

State = tuple  # an episode's identity: (eval seed, env seed)


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of one run on one task: k successes in n episodes.

    ``outcomes`` maps an episode's identity (eval seed, env seed) to its success when the
    per-episode records are available; it is what ties runs to the shared states.
    """

    epoch: int
    successes: int
    episodes: int
    outcomes: Mapping[State, bool] | None = None

    @property
    def rate(self) -> float:
        return self.successes / self.episodes


@dataclass(frozen=True)
class RunEvidence:
    """The candidate evaluations of one run on one task under the checkpoint rule.

    ``fixed`` is a published number (no episodes known): it enters every replicate unchanged.
    """

    seed: int
    evaluations: tuple[Evaluation, ...] = ()
    fixed: float | None = None

    def point(self, best_k: int | None) -> float:
        if self.fixed is not None:
            return self.fixed
        rates = np.array([e.rate for e in self.evaluations])
        return float(apply_rule(rates[None, :], best_k)[0])

    @property
    def episodes(self) -> int:
        return max((e.episodes for e in self.evaluations), default=0)

    @property
    def has_outcomes(self) -> bool:
        return bool(self.evaluations) and all(e.outcomes for e in self.evaluations)

    def selected(self, best_k: int | None) -> tuple[Evaluation, ...]:
        """The evaluations the rule uses on the observed rates (the last, or the K best)."""
        if best_k is None or len(self.evaluations) <= 1:
            return self.evaluations[-1:]
        order = np.argsort([e.rate for e in self.evaluations], kind="stable")
        return tuple(self.evaluations[i] for i in sorted(order[-best_k:]))

    def state_outcomes(self, states: Sequence[State], best_k: int | None) -> np.ndarray:
        """(n,) mean outcome per state over the rule's selected evaluations (NaN: not met)."""
        chosen = self.selected(best_k)
        table = np.array(
            [[e.outcomes.get(s, np.nan) if e.outcomes else np.nan for s in states] for e in chosen],
            dtype=float,
        )
        return table.mean(axis=0)


# label -> task -> runs (one per seed)
Evidence = Mapping[str, Mapping[str, Sequence[RunEvidence]]]


def apply_rule(rates: np.ndarray, best_k: int | None) -> np.ndarray:
    """(reps, E) rates of a run's candidate evaluations -> (reps,) its score.

    ``best_k`` None: the single candidate (last or epoch:N); else the mean of the K best.
    """
    if best_k is None or rates.shape[1] <= 1:
        return rates[:, -1]
    k = min(best_k, rates.shape[1])
    return np.sort(rates, axis=1)[:, -k:].mean(axis=1)


def task_states(runs: Sequence[RunEvidence]) -> list[State]:
    """Every evaluation state met by any of ``runs``, in a stable order."""
    seen: dict[State, None] = {}
    for run in runs:
        for ev in run.evaluations:
            for s in ev.outcomes or ():
                seen.setdefault(s, None)
    return sorted(seen)


def state_weights(n: int, reps: int, rng: np.random.Generator) -> np.ndarray:
    """(reps, n + 1) Bayesian-bootstrap weights; column 0 is the unseen prior state."""
    alpha = np.concatenate([[PRIOR_MASS], np.ones(n)])
    g = rng.gamma(alpha, size=(reps, n + 1))
    return g / g.sum(axis=1, keepdims=True)


def run_draws(
    run: RunEvidence,
    best_k: int | None,
    weights: np.ndarray | None,
    states: Sequence[State],
    rng: np.random.Generator,
) -> np.ndarray:
    """(reps,) scores of ``run`` in each replicate, under the rule.

    With outcomes and shared ``weights`` (reps, n + 1) over ``states``: each evaluation's rate
    is the weighted mean of its outcomes (its own unseen-state draw in column 0); states an
    evaluation did not meet drop out of its weights. Without: independent Jeffreys draws.
    """
    if run.fixed is not None:
        reps = weights.shape[0] if weights is not None else 1
        return np.full(reps, run.fixed)
    if weights is None or not run.has_outcomes:
        reps = weights.shape[0] if weights is not None else 1
        rates = np.stack(
            [
                rng.beta(e.successes + JEFFREYS, e.episodes - e.successes + JEFFREYS, reps)
                for e in run.evaluations
            ],
            axis=1,
        )
    else:
        index = {s: j for j, s in enumerate(states)}
        y = np.zeros((len(run.evaluations), len(states)))  # (E, n) outcomes
        met = np.zeros_like(y)  # (E, n) 1 where the evaluation met the state
        for e, ev in enumerate(run.evaluations):
            for s, ok in (ev.outcomes or {}).items():
                y[e, index[s]], met[e, index[s]] = float(ok), 1.0
        unseen = rng.beta(JEFFREYS, JEFFREYS, size=weights.shape[0])  # (reps,)
        w0, w = weights[:, :1], weights[:, 1:]
        rates = (w @ y.T + w0 * unseen[:, None]) / (w @ met.T + w0)  # (reps, E)
    return _score(run, rates, best_k)


def _score(run: RunEvidence, rates: np.ndarray, best_k: int | None) -> np.ndarray:
    """(reps, E) drawn rates -> (reps,) the run's score under the rule.

    A selecting rule (best K of more than K evaluations) is re-applied in every replicate, so
    the spread of the selected mean is the spread of the selection. The observed best-K mean
    is optimistic (the winner's curse: the K best of E noisy rates sit above their truths); the
    replicates measure that optimism as ``bias`` = mean re-selected score - the rule on the
    replicates' mean rates, and are moved down by twice it (bootstrap bias correction), so the
    interval is centred on the corrected estimate, not on the optimistic one.
    """
    scores = apply_rule(rates, best_k)
    if best_k is None or rates.shape[1] <= best_k:
        return scores
    bias = float(scores.mean() - apply_rule(rates.mean(axis=0, keepdims=True), best_k)[0])
    return np.clip(scores - 2.0 * bias, 0.0, 1.0)


def single_run_interval(
    run: RunEvidence, best_k: int | None, reps: int = 2000, seed: int = 0
) -> Interval:
    """A cell one run stands behind: its success over its episodes (no seed level, one seed).

    A single candidate evaluation has the closed-form Jeffreys interval with the
    Brown-Cai-DasGupta ends (0 at k = 0, 1 at k = n); a selecting rule is simulated over the
    run's states with the selection re-applied, like every other interval. The interval always
    contains the printed estimate.
    """
    if run.fixed is not None:
        return Interval(run.fixed, float("nan"), float("nan"), "published")
    if len(run.evaluations) == 1 or best_k is None:
        last = run.evaluations[-1]
        return jeffreys_interval(last.successes, last.episodes)
    rng = np.random.default_rng(seed)
    states = task_states([run])
    weights = state_weights(len(states), reps, rng)
    draws = run_draws(run, best_k, weights, states, rng)
    low, high = np.percentile(draws, [2.5, 97.5])
    point = run.point(best_k)
    return Interval(
        point,
        float(min(low, point)),
        float(max(high, point)),
        "evaluation states resampled, rule re-applied",
    )
