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

- ``a`` splits into a block part common to the variants of one seed and each variant's own
  seed x variant interaction, at a correlation ``block_rho`` (0, 0.3, 0.6, 0.9, or drawn per
  study); a heterogeneous layout gives x 3x the others' interaction SD, a missing one leaves y
  untrained at the last seed.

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
    # Seeds as blocks: the correlation of two variants' seed effects at one seed (None: drawn
    # per study from U(0, 0.9)); x's seed x variant interaction SD 3x the others' (hetero);
    # y not trained at the last seed (missing: a block with a missing run).
    rho: float | None = 0.0
    hetero: bool = False
    missing: bool = False

    @property
    def evaluations(self) -> int:
        return 1 if self.best_k is None else len(CURVE)

    @property
    def name(self) -> str:
        rule = "last" if self.best_k is None else f"best_k_mean:{self.best_k}"
        training = "mixed" if self.mixed else "per task"
        blocks = "rho U(0,0.9)" if self.rho is None else f"rho {self.rho:g}"
        extra = (", x 3x interaction" if self.hetero else "") + (
            ", y misses a seed" if self.missing else ""
        )
        return (
            f"{self.tasks}t x {self.seeds}s x {self.episodes}ep, {training}, {rule}, "
            f"{self.variants} variants, {blocks}{extra}"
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
    block_rho: float = 0.0  # correlation of two variants' seed effects at one seed
    scale: np.ndarray | None = None  # (V,) each variant's interaction SD, in units of the rest

    def seed_sd_of(self, v: int) -> float:
        """Variant v's whole seed SD (logit): its block part and its interaction part."""
        scale = 1.0 if self.scale is None else float(self.scale[v])
        return self.seed_sd * np.sqrt(self.block_rho + (1 - self.block_rho) * scale**2)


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
        block_rho=rng.uniform(0.0, 0.9) if layout.rho is None else layout.rho,
        scale=np.where(np.arange(layout.variants) == 0, 3.0 if layout.hetero else 1.0, 1.0),
    )


def _curve(layout: Layout) -> np.ndarray:
    return CURVE[-layout.evaluations :]


def truth(world: World, layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """(2, T) true success of variants x (0) and y (1) per task under the layout's rule."""
    out = np.empty((2, layout.tasks))
    state_sd = np.hypot(world.tau, world.inter)
    curve = _curve(layout)
    for v in (0, 1):
        seed_sd = np.hypot(world.seed_sd_of(v), world.specific_sd)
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
    # A seed's effect: a block part common to the variants of the seed, and each variant's own
    # interaction (x's 3x the others' in a heterogeneous layout).
    scale = w.scale[:, None, None]  # (V, 1, 1)
    rho = w.block_rho
    if layout.mixed:  # one policy per (variant, seed), plus a little per task
        block = rng.normal(0, w.seed_sd, (1, 1, s))
        own = rng.normal(0, w.seed_sd, (nv, 1, s)) * scale
        seed = np.sqrt(rho) * block + np.sqrt(1 - rho) * own
        seed = seed + rng.normal(0, w.specific_sd, (nv, t, s))
    else:
        block = rng.normal(0, w.seed_sd, (1, t, s))
        own = rng.normal(0, w.seed_sd, (nv, t, s)) * scale
        seed = np.sqrt(rho) * block + np.sqrt(1 - rho) * own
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
            trained = range(s - 1) if layout.missing and v == 1 else range(s)
            evidence[label][f"t{ti}"] = [
                RunEvidence(si, tuple(_evaluation(10 * (ei + 1), outcomes[si, ei])
                                      for ei in range(e)))
                for si in trained
            ]  # fmt: skip
    return evidence, w, truth(w, layout, rng)


def _evaluation(epoch: int, outcomes: np.ndarray) -> Evaluation:
    episodes = dict(zip(_states(len(outcomes)), outcomes.tolist(), strict=True))
    return Evaluation(epoch, sum(episodes.values()), len(episodes), episodes)


@functools.cache
def _states(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((0, j) for j in range(n))


LAYOUTS = (
    Layout(6, 1, 20),  # one seed: nothing about the seeds is observable (bench only)
    Layout(4, 3, 20, rho=0.0),  # specs/main.yaml, variants of a seed sharing nothing
    Layout(4, 3, 20, rho=0.9),
    Layout(4, 2, 20, rho=0.6),
    Layout(4, 5, 20, rho=0.3),
    Layout(6, 3, 10, mixed=True, variants=8, rho=0.6),  # specs/offsets.yaml: dp3 + 7 offsets
    Layout(6, 2, 20, mixed=True, variants=4, rho=0.9),
    Layout(4, 3, 20, variants=4, rho=0.6, hetero=True),
    Layout(6, 3, 10, mixed=True, variants=8, rho=0.3, hetero=True),
    Layout(4, 3, 20, variants=4, rho=0.6, missing=True),
    Layout(6, 3, 10, mixed=True, variants=4, rho=0.6, missing=True),
    Layout(4, 3, 20, best_k=3, rho=0.3),
    Layout(6, 3, 10, mixed=True, best_k=3, variants=8, rho=None),
    Layout(6, 1, 20, mixed=True),  # specs/act_small.yaml (bench only)
)
# Printed by bench/interval_coverage.py beside LAYOUTS, not tested: two seeds of a mixed policy
# on 10 episodes per task cover 0.976-0.992 (1000 studies, two study seeds): conservative, the
# independent-seed method too (0.990), from the few states the bootstrap resamples.
BENCH_LAYOUTS = (Layout(6, 2, 10, mixed=True, variants=4, rho=0.9),)


def coverage(
    layout: Layout, studies: int, reps: int, seed: int = 7, independent: bool = False
) -> dict:
    """Coverage and mean width of the 95% intervals of x's mean and of Δ = x - y; with
    ``independent`` also of Δ by the method before seeds were blocks (the variants of a seed
    assumed to share nothing), on the same studies."""
    import dataclasses

    from ablate.report.uncertainty import Posterior, estimate_seed_variance

    rng = np.random.default_rng(
        [seed, layout.tasks, layout.seeds, layout.episodes, layout.variants,
         int(100 * (layout.rho if layout.rho is not None else 1.5)), layout.hetero, layout.missing,
         layout.mixed, layout.best_k or 0]
    )  # fmt: skip
    hits, widths = np.zeros(3), np.zeros(3)
    for i in range(studies):
        evidence, _, true = simulate(rng, layout)
        sv = estimate_seed_variance(evidence, layout.best_k, mixed=layout.mixed)
        tasks = sorted(evidence["x"])
        post = Posterior(evidence, tasks, layout.best_k, sv, reps=reps, seed=i)
        target = (true[0] - true[1]).mean()
        checks = [(post.mean("x"), true[0].mean()), (post.delta("x", "y").interval, target)]
        if independent:
            alone = dataclasses.replace(sv, blocks=None)
            plain = Posterior(evidence, tasks, layout.best_k, alone, reps=reps, seed=i)
            checks.append((plain.delta("x", "y").interval, target))
        for j, (ci, want) in enumerate(checks):
            hits[j] += ci.low <= want <= ci.high
            widths[j] += ci.high - ci.low
    extra = (
        {"independent_delta_coverage": hits[2] / studies,
         "independent_delta_width_pp": 100 * widths[2] / studies}
        if independent else {}
    )  # fmt: skip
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
        **extra,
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
