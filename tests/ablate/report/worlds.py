"""Synthetic studies from a world that is *not* the report's model, to check its intervals.

The report's posterior resamples states with a Bayesian bootstrap and shifts cell means by a
normal seed effect on the probability scale. The world here generates outcomes differently, on
the logit scale, as a real benchmark does:

    logit p = mu_t + delta_vt + d_tj + i_vtj + a + c_e + eta_se

- ``mu_t``: the task's base rate, from U(0.1, 0.9) or, for 30% of tasks, pinned near a floor
  or a ceiling (0.02 or 0.98);
- ``d_tj``: state difficulty of evaluation state j, shared by every run of every variant
  (SD ``tau`` ~ U(0.3, 1.5)); ``i_vtj``: a variant x state interaction (SD ~ U(0, 0.6));
- ``a``: the seed effect, one per (variant, task, seed) in per-task training, one per policy
  (variant, seed) shared by all its tasks plus a small task-specific part in mixed training;
  its SD is drawn per study so that the probability-scale SD at p = 0.5 lies in 0.03-0.25
  (never the report's 10 pp prior);
- ``c_e``: a learning curve over E evaluations that plateaus (so best-of-K has near-ties),
  ``eta_se``: checkpoint-to-checkpoint noise of one run;
- paired outcomes share their random numbers with probability ``rho`` ~ U(0, 1) per study
  (the same diffusion noise makes two policies' outcomes correlated beyond the state).

The truth is the estimand the report claims: success over the state distribution and the
seed distribution (integrated by Gauss-Hermite quadrature and Monte Carlo over seeds), with the
rule applied per run to its checkpoints' true rates.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from ablate.report.uncertainty import Evaluation, RunEvidence

NODES, WEIGHTS = np.polynomial.hermite_e.hermegauss(24)
WEIGHTS = WEIGHTS / WEIGHTS.sum()
CURVE = np.array([-0.9, -0.5, -0.2, -0.05, 0.0, 0.0])  # logit offsets of 6 checkpoints
TRUTH_SEEDS = 400  # Monte Carlo seeds for a best-of-K truth


@dataclass(frozen=True)
class Layout:
    tasks: int
    seeds: int
    episodes: int
    mixed: bool = False
    best_k: int | None = None  # None: `last`; else best_k_mean:K over len(CURVE) evaluations
    variants: int = 2  # x, y and further ablations (they pool seed degrees of freedom)

    @property
    def evaluations(self) -> int:
        return 1 if self.best_k is None else len(CURVE)

    @property
    def name(self) -> str:
        rule = "last" if self.best_k is None else f"best_k_mean:{self.best_k}"
        training = "mixed" if self.mixed else "per task"
        return (
            f"{self.tasks}t x {self.seeds}s x {self.episodes}ep, {training}, {rule}, "
            f"{self.variants} variants"
        )


@dataclass(frozen=True)
class World:
    mu: np.ndarray  # (T,) logit base rate per task
    delta: np.ndarray  # (V, T) logit effect of each variant over y (row 1, all zeros)
    tau: float  # state difficulty SD
    inter: float  # variant x state SD
    seed_sd: float  # seed effect SD (logit)
    specific_sd: float  # task-specific seed SD in mixed training (logit)
    eta: float  # checkpoint noise SD (logit)
    rho: float  # probability that paired outcomes share their random number


def draw_world(rng: np.random.Generator, layout: Layout) -> World:
    t = layout.tasks
    p = rng.uniform(0.1, 0.9, t)
    pinned = rng.random(t) < 0.3
    p[pinned] = rng.choice([0.02, 0.98], pinned.sum())
    seed_sd = 4 * rng.uniform(0.03, 0.25)  # probability-scale 0.03-0.25 at p = 0.5
    return World(
        mu=np.log(p / (1 - p)),
        delta=rng.normal(0, 0.4, (layout.variants, t)) * (np.arange(layout.variants) != 1)[:, None],
        tau=rng.uniform(0.3, 1.5),
        inter=rng.uniform(0.0, 0.6),
        seed_sd=seed_sd,
        specific_sd=0.3 * seed_sd if layout.mixed else 0.0,
        eta=0.3,
        rho=rng.uniform(0.0, 1.0),
    )


def _curve(layout: Layout) -> np.ndarray:
    return CURVE[-layout.evaluations :]


def truth(world: World, layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """(2, T) true success of variants x (0) and y (1) per task under the layout's rule."""
    out = np.empty((2, layout.tasks))
    state_sd = np.hypot(world.tau, world.inter)
    seed_sd = np.hypot(world.seed_sd, world.specific_sd)
    curve = _curve(layout)
    for v in (0, 1):
        centre = world.mu + world.delta[v]  # (T,)
        if layout.best_k is None:
            spread = np.sqrt(state_sd**2 + seed_sd**2 + world.eta**2)
            logits = centre[:, None] + curve[-1] + spread * NODES[None, :]
            out[v] = expit(logits) @ WEIGHTS
            continue
        seeds = rng.normal(0, seed_sd, (TRUTH_SEEDS, 1, 1))
        noise = rng.normal(0, world.eta, (TRUTH_SEEDS, 1, len(curve)))
        base = centre[None, :, None] + curve[None, None, :] + seeds + noise  # (R, T, E)
        rates = expit(base[..., None] + state_sd * NODES) @ WEIGHTS  # (R, T, E)
        best = np.sort(rates, axis=2)[..., -layout.best_k :].mean(axis=2)
        out[v] = best.mean(axis=0)
    return out


def simulate(rng: np.random.Generator, layout: Layout) -> tuple[dict, World, np.ndarray]:
    """(evidence {x, y}, the world, its (2, T) truth) for one synthetic study."""
    w = draw_world(rng, layout)
    t, s, n, e, nv = (
        layout.tasks,
        layout.seeds,
        layout.episodes,
        layout.evaluations,
        layout.variants,
    )
    difficulty = rng.normal(0, w.tau, (t, n))  # shared by every run
    if layout.mixed:  # one policy per (variant, seed), plus a little per task
        seed = rng.normal(0, w.seed_sd, (nv, 1, s)) + rng.normal(0, w.specific_sd, (nv, t, s))
    else:
        seed = rng.normal(0, w.seed_sd, (nv, t, s))
    noise = rng.normal(0, w.eta, (nv, t, s, e))
    u = rng.random((t, s, e, n))
    share = rng.random((t, s, e, n)) < w.rho
    curve = _curve(layout)
    labels = ["x", "y"] + [f"v{i}" for i in range(2, nv)]
    evidence: dict[str, dict[str, list[RunEvidence]]] = {label: {} for label in labels}
    for v, label in enumerate(labels):
        inter = rng.normal(0, w.inter, (t, n))
        draws = u if v == 0 else np.where(share, u, rng.random(u.shape))
        for ti in range(t):
            logit = (
                w.mu[ti] + w.delta[v, ti] + difficulty[ti] + inter[ti]  # (n,)
                + seed[v, ti][:, None, None] + curve[None, :, None]  # (S, E, 1)
                + noise[v, ti][..., None]
            )  # fmt: skip
            outcomes = draws[ti] < expit(logit)  # (S, E, n)
            evidence[label][f"t{ti}"] = [
                RunEvidence(si, tuple(_evaluation(10 * (ei + 1), outcomes[si, ei])
                                      for ei in range(e)))
                for si in range(s)
            ]  # fmt: skip
    return evidence, w, truth(w, layout, rng)


def _evaluation(epoch: int, outcomes: np.ndarray) -> Evaluation:
    episodes = dict(zip(_states(len(outcomes)), outcomes.tolist(), strict=True))
    return Evaluation(epoch, sum(episodes.values()), len(episodes), episodes)


@functools.cache
def _states(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((0, j) for j in range(n))


LAYOUTS = (
    Layout(6, 1, 20),
    Layout(4, 3, 20),  # specs/main.yaml
    Layout(6, 3, 10, mixed=True, variants=8),  # specs/offsets.yaml: dp3 + 7 offset sets
    Layout(6, 3, 10, mixed=True),  # a two-variant mixed study: 4 seed df only
    Layout(6, 1, 20, mixed=True),  # specs/act_small.yaml
    Layout(4, 3, 20, best_k=3),
    Layout(6, 3, 10, mixed=True, best_k=3, variants=8),
)


def coverage(layout: Layout, studies: int, reps: int, seed: int = 7) -> dict:
    """Coverage and mean width of the 95% intervals of x's mean and of Δ = x - y."""
    from ablate.report.uncertainty import Posterior, estimate_seed_variance

    rng = np.random.default_rng(
        [seed, layout.tasks, layout.seeds, layout.episodes, layout.variants]
    )
    hits, widths = np.zeros(2), np.zeros(2)
    for i in range(studies):
        evidence, _, true = simulate(rng, layout)
        sv = estimate_seed_variance(evidence, layout.best_k, mixed=layout.mixed)
        tasks = sorted(evidence["x"])
        post = Posterior(evidence, tasks, layout.best_k, sv, reps=reps, seed=i)
        for j, (ci, target) in enumerate(
            ((post.mean("x"), true[0].mean()), (post.delta("x", "y").interval,
                                                 (true[0] - true[1]).mean()))
        ):  # fmt: skip
            hits[j] += ci.low <= target <= ci.high
            widths[j] += ci.high - ci.low
    return {
        "layout": layout.name,
        "tasks": layout.tasks,
        "seeds": layout.seeds,
        "episodes": layout.episodes,
        "mixed": layout.mixed,
        "best_k": layout.best_k,
        "studies": studies,
        "mean_coverage": hits[0] / studies,
        "delta_coverage": hits[1] / studies,
        "mean_width_pp": 100 * widths[0] / studies,
        "delta_width_pp": 100 * widths[1] / studies,
    }


def iid_study(rng: np.random.Generator, tasks: int, seeds: int, episodes: int):
    """The planner's own model, for checking ``ablate plan --design`` against the report:
    two variants, true per-task rates from U(0.2, 0.8), seed SD 0.1 on the probability scale,
    fresh independent episodes (no state difficulty). Returns (evidence, true mean of x, Δ)."""
    mu_y = rng.uniform(0.2, 0.8, tasks)
    mu_x = np.clip(mu_y + rng.uniform(-0.15, 0.15, tasks), 0.2, 0.8)
    evidence: dict[str, dict[str, list[RunEvidence]]] = {"x": {}, "y": {}}
    for m in range(tasks):
        for label, mu in (("x", mu_x[m]), ("y", mu_y[m])):
            evidence[label][f"t{m}"] = [
                RunEvidence(s, (_evaluation(10, rng.random(episodes)
                                            < np.clip(mu + 0.1 * rng.standard_normal(), 0, 1)),))
                for s in range(seeds)
            ]  # fmt: skip
    return evidence, mu_x.mean(), (mu_x - mu_y).mean()
