"""One run's success, drawn: the episode level of the report's posterior and the rule.

A run's evaluation of k successes in n episodes gets draws of its true rate from the Jeffreys
posterior Beta(k + 1/2, n - k + 1/2); two runs that met the same episodes are drawn jointly
from a Dirichlet(1/4 x 4) posterior over their 2x2 table of outcomes (pairing); the checkpoint
rule is then applied to the drawn rates. See :mod:`ablate.uncertainty` for the whole method.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ablate.report.stats import Interval, jeffreys_interval

JEFFREYS = 0.5  # Beta(1/2, 1/2): the Jeffreys prior of a binomial rate
CELL_PRIOR = 0.25  # Dirichlet(1/4 x 4) on a paired 2x2 table: Jeffreys on each margin


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of one run on one task: k successes in n episodes.

    ``outcomes`` maps an episode's identity (eval seed, env seed) to its success when the
    per-episode records are available; it is what pairs two variants episode by episode.
    """

    epoch: int
    successes: int
    episodes: int
    outcomes: Mapping[tuple, bool] | None = None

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


# label -> task -> runs (one per seed)
Evidence = Mapping[str, Mapping[str, Sequence[RunEvidence]]]


def apply_rule(rates: np.ndarray, best_k: int | None) -> np.ndarray:
    """(reps, E) drawn rates of a run's candidate evaluations -> (reps,) its score.

    ``best_k`` None: the single candidate (last or epoch:N); else the mean of the K best.
    """
    if best_k is None or rates.shape[1] <= 1:
        return rates[:, -1]
    k = min(best_k, rates.shape[1])
    return np.sort(rates, axis=1)[:, -k:].mean(axis=1)


def _beta(ev: Evaluation, reps: int, rng: np.random.Generator) -> np.ndarray:
    k, n = ev.successes, ev.episodes
    return rng.beta(k + JEFFREYS, n - k + JEFFREYS, size=reps)


def _paired(a: Evaluation, b: Evaluation, reps: int, rng: np.random.Generator):
    """Joint draws of two evaluations on the same episodes, else independent ones."""
    if a.outcomes is None or b.outcomes is None or set(a.outcomes) != set(b.outcomes):
        return _beta(a, reps, rng), _beta(b, reps, rng)
    pairs = [(a.outcomes[key], b.outcomes[key]) for key in a.outcomes]
    counts = np.array(
        [sum(x and y for x, y in pairs), sum(x and not y for x, y in pairs),
         sum(y and not x for x, y in pairs), sum(not x and not y for x, y in pairs)],
        dtype=float,
    )  # fmt: skip
    g = rng.gamma(counts + CELL_PRIOR, size=(reps, 4))
    g /= g.sum(axis=1, keepdims=True)
    return g[:, 0] + g[:, 1], g[:, 0] + g[:, 2]


def run_draws(run: RunEvidence, best_k, reps, rng, partner: RunEvidence | None = None):
    """(reps,) scores of ``run`` (and of ``partner``, paired epoch by epoch, if given)."""
    if partner is None:
        if run.fixed is not None:
            return np.full(reps, run.fixed), None
        draws = np.stack([_beta(e, reps, rng) for e in run.evaluations], axis=1)
        return _score(run, draws, best_k), None
    mine, theirs = {e.epoch: e for e in run.evaluations}, {e.epoch: e for e in partner.evaluations}
    a_cols, b_cols = {}, {}
    for epoch, ev in mine.items():
        if epoch in theirs:
            a_cols[epoch], b_cols[epoch] = _paired(ev, theirs[epoch], reps, rng)
        else:
            a_cols[epoch] = _beta(ev, reps, rng)
    for epoch, ev in theirs.items():
        b_cols.setdefault(epoch, _beta(ev, reps, rng))
    a = _score(run, np.stack([a_cols[e] for e in sorted(a_cols)], axis=1), best_k)
    b = _score(partner, np.stack([b_cols[e] for e in sorted(b_cols)], axis=1), best_k)
    return a, b


def _score(run: RunEvidence, draws: np.ndarray, best_k: int | None) -> np.ndarray:
    """(reps, E) drawn rates -> (reps,) the run's score under the rule.

    A selecting rule (best K of more than K evaluations) is re-applied to every replicate, so
    the spread of the selected mean is the spread of the selection. Selecting among drawn
    rates also adds optimism of its own on top of the observed statistic's (the draws are
    noisier than the truth), so the replicates are recentred on the observed, reported value
    rather than drifting above it.
    """
    scores = apply_rule(draws, best_k)
    if best_k is None or draws.shape[1] <= best_k:
        return scores
    return np.clip(scores - (np.median(scores) - run.point(best_k)), 0.0, 1.0)


def single_run_interval(
    run: RunEvidence, best_k: int | None, reps: int = 2000, seed: int = 0
) -> Interval:
    """A cell one run stands behind: its success over its episodes (no seed level, one seed).

    A single candidate evaluation has the closed-form Jeffreys interval; a selecting rule
    (best of K) is simulated with the selection re-applied, like every other interval.
    """
    if run.fixed is not None:
        return Interval(run.fixed, float("nan"), float("nan"), "published")
    if len(run.evaluations) == 1 or best_k is None:
        last = run.evaluations[-1]
        return jeffreys_interval(last.successes, last.episodes)
    draws, _ = run_draws(run, best_k, reps, np.random.default_rng(seed))
    low, high = np.percentile(draws, [2.5, 97.5])
    return Interval(
        run.point(best_k), float(low), float(high), "Jeffreys episodes, rule re-applied"
    )
