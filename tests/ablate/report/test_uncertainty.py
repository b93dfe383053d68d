"""The hierarchical posterior behind every interval: checked against theory and by simulation.

Coverage is checked the way the issue states it: at least 500 synthetic studies per layout,
true per-task rates from U(0.2, 0.8), a seed-to-seed SD of 0.1 around them; the 95% intervals
of the mean success and of the paired difference must cover the truth 92-98% of the time.
"""

from __future__ import annotations

import numpy as np
import pytest
from rliable import metrics as rl

from ablate.report import stats
from ablate.report.uncertainty import (
    DEFAULT_SEED_SD,
    Evaluation,
    Posterior,
    RunEvidence,
    estimate_seed_variance,
    holm,
    single_run_interval,
)

SEED_SD = 0.1


def run_of(seed: int, outcomes: np.ndarray, epoch: int = 10) -> RunEvidence:
    episodes = {(0, i): bool(o) for i, o in enumerate(outcomes)}
    return RunEvidence(seed, (Evaluation(epoch, int(outcomes.sum()), len(outcomes), episodes),))


def posterior(evidence, best_k=None, reps=2000, seed=0, **kw) -> Posterior:
    tasks = sorted({t for by_task in evidence.values() for t in by_task})
    return Posterior(evidence, tasks, best_k, estimate_seed_variance(evidence, best_k), **kw,
                     reps=reps, seed=seed)  # fmt: skip


def one_cell(k: int, n: int) -> dict:
    return {"x": {"t": [run_of(0, np.array([1] * k + [0] * (n - k)))]}}


@pytest.mark.parametrize(("k", "n"), [(4, 5), (5, 5), (0, 5)])
def test_five_episode_cells_are_wide(k, n):
    ci = posterior(one_cell(k, n)).mean("x")
    assert ci.point == k / n
    assert ci.high - ci.low >= 0.30, (ci.low, ci.high)


def test_single_run_cell_is_closed_form_jeffreys():
    run = one_cell(4, 5)["x"]["t"][0]
    ci = single_run_interval(run, best_k=None)
    ref = stats.jeffreys_interval(4, 5)
    assert (ci.low, ci.high) == (ref.low, ref.high)


def test_episode_level_matches_binomial_variance_without_seed_noise():
    """With the seed level switched off, the replicate SD of a 60-of-100 cell is the binomial
    SD sqrt(p(1-p)/n) (the Jeffreys posterior's, to within 2%)."""
    ev = one_cell(60, 100)
    sv = estimate_seed_variance(ev, None, prior_sd=0.0)
    post = Posterior(ev, ["t"], None, sv, reps=20000)
    draws = post._single["x"][0][:, 0]
    assert draws.std() == pytest.approx(np.sqrt(0.6 * 0.4 / 100), rel=0.02)
    assert draws.mean() == pytest.approx(0.6, abs=0.005)


def test_seed_variance_is_estimated_less_the_episode_part():
    rng = np.random.default_rng(5)
    ev = {"x": {}}
    for m in range(20):
        mu = rng.uniform(0.3, 0.7)
        ev["x"][f"t{m}"] = [
            run_of(s, rng.random(200) < np.clip(mu + SEED_SD * rng.standard_normal(), 0, 1))
            for s in range(3)
        ]
    sv = estimate_seed_variance(ev, None)
    assert sv.df == 40 and sv.sd == pytest.approx(SEED_SD, abs=0.03)
    assert "estimated" in sv.describe()
    one_seed = estimate_seed_variance({"x": {"t": ev["x"]["t0"][:1]}}, None)
    assert one_seed.df == 0 and one_seed.sd == DEFAULT_SEED_SD
    assert "assumed 10.0 pp" in one_seed.describe()


def test_point_estimates_agree_with_rliable():
    rng = np.random.default_rng(2)
    x = {f"t{m}": [run_of(s, rng.random(10) < 0.3 + 0.1 * m) for s in range(3)] for m in range(4)}
    y = {f"t{m}": [run_of(s, rng.random(10) < 0.5) for s in range(3)] for m in range(4)}
    post = posterior({"x": x, "y": y}, reps=200)
    mx = np.array([[r.point(None) for r in x[f"t{m}"]] for m in range(4)]).T  # runs x tasks
    my = np.array([[r.point(None) for r in y[f"t{m}"]] for m in range(4)]).T
    assert post.mean("x").point == pytest.approx(rl.aggregate_mean(mx))
    assert post.iqm("x").point == pytest.approx(rl.aggregate_iqm(mx))
    poi = post.probability_of_improvement("x", "y", rl.probability_of_improvement(mx, my))
    assert 0 <= poi.low <= poi.point <= poi.high <= 1
    assert post.delta("x", "y").interval.point == pytest.approx(mx.mean() - my.mean())


def test_paired_difference_is_narrower_than_unpaired_on_correlated_pairs():
    """Same episodes, outcomes driven by a shared episode difficulty: pairing cancels it."""
    rng = np.random.default_rng(3)
    paired, unpaired = {"x": {}, "y": {}}, {"x": {}, "y": {}}
    for m in range(6):
        u = rng.random(20)  # per-episode difficulty, shared by both variants
        px, py = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7)
        ox, oy = u < px, u < py
        paired["x"][f"t{m}"], paired["y"][f"t{m}"] = [run_of(0, ox)], [run_of(0, oy)]
        # The same counts without episode identities cannot be paired.
        unpaired["x"][f"t{m}"] = [RunEvidence(0, (Evaluation(10, int(ox.sum()), 20),))]
        unpaired["y"][f"t{m}"] = [RunEvidence(0, (Evaluation(10, int(oy.sum()), 20),))]
    a = posterior(paired).delta("x", "y").interval
    b = posterior(unpaired).delta("x", "y").interval
    assert a.point == pytest.approx(b.point)
    assert a.high - a.low < 0.9 * (b.high - b.low)


def test_best_k_rule_is_reapplied_in_every_replicate():
    """Six evaluations of about 10/20 on a flat training curve: the replicates re-select the
    best 5 of 6 drawn rates and stay centred on the reported value instead of adding the
    draws' own selection optimism on top of the reported statistic's."""
    run = RunEvidence(0, tuple(Evaluation(e, 10 + (e == 60), 20) for e in range(10, 70, 10)))
    ev = {"x": {"t": [run]}}
    sv = estimate_seed_variance(ev, 5, prior_sd=0.0)
    best5 = Posterior(ev, ["t"], 5, sv, reps=4000)._single["x"][0][:, 0]
    assert np.median(best5) == pytest.approx(run.point(5))
    assert run.point(5) == pytest.approx((10 * 4 + 11) / 5 / 20)
    # A run evaluated only K times selects nothing: no recentring, the plain posterior mean.
    plain = Posterior(ev, ["t"], 6, sv, reps=4000)._single["x"][0][:, 0]
    assert plain.mean() == pytest.approx((5 * 10.5 + 11.5) / 6 / 21, abs=0.005)  # Jeffreys
    ci = single_run_interval(run, 5)
    assert ci.low < run.point(5) < ci.high


def test_holm_adjustment():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def test_task_resampling_is_wider_than_fixed_tasks():
    rng = np.random.default_rng(4)
    ev = {
        "x": {
            f"t{m}": [run_of(0, rng.random(50) < p)] for m, p in enumerate(np.linspace(0.1, 0.9, 6))
        }
    }
    fixed = posterior(ev).mean("x")
    resampled = posterior(ev, resample_tasks=True, categories={f"t{m}": "A" for m in range(6)})
    wide = resampled.mean("x")
    assert wide.high - wide.low > fixed.high - fixed.low
    assert "tasks resampled" in resampled.method


def test_mixed_training_shares_the_seed_effect_across_tasks():
    """One mixed policy per seed serves all tasks: its seed effect does not average away over
    tasks, so the overall interval is wider than with independent per-task policies."""
    rng = np.random.default_rng(6)
    ev = {"x": {f"t{m}": [run_of(0, rng.random(40) < 0.5)] for m in range(12)}}
    tasks = sorted(ev["x"])
    sv = estimate_seed_variance(ev, None)
    per_task = Posterior(ev, tasks, None, sv).mean("x")
    mixed = Posterior(ev, tasks, None, sv, shared_seed_effect=True)
    shared = mixed.mean("x")
    assert shared.high - shared.low > 1.3 * (per_task.high - per_task.low)
    assert "mixed training" in mixed.method


def synthetic_study(rng: np.random.Generator, tasks: int, seeds: int, episodes: int):
    """Two variants on the same episodes; truths are the per-task means over seeds."""
    mu_y = rng.uniform(0.2, 0.8, tasks)
    mu_x = np.clip(mu_y + rng.uniform(-0.15, 0.15, tasks), 0.2, 0.8)
    evidence = {"x": {}, "y": {}}
    for m in range(tasks):
        for label, mu in (("x", mu_x[m]), ("y", mu_y[m])):
            evidence[label][f"t{m}"] = [
                run_of(
                    s, rng.random(episodes) < np.clip(mu + SEED_SD * rng.standard_normal(), 0, 1)
                )
                for s in range(seeds)
            ]
    return evidence, mu_x.mean(), (mu_x - mu_y).mean()


@pytest.mark.parametrize(("tasks", "seeds", "episodes"), [(6, 1, 20), (6, 3, 10)])
def test_coverage_by_simulation(tasks, seeds, episodes):
    """The one-seed layout relies on the stated prior seed SD (10 pp, the simulation's value):
    with one seed per cell the design cannot measure it, and the caption says so."""
    rng = np.random.default_rng(2026)
    studies, hit_mean, hit_delta = 500, 0, 0
    for i in range(studies):
        evidence, true_mean, true_delta = synthetic_study(rng, tasks, seeds, episodes)
        post = posterior(evidence, reps=1000, seed=i)
        mean, delta = post.mean("x"), post.delta("x", "y").interval
        hit_mean += mean.low <= true_mean <= mean.high
        hit_delta += delta.low <= true_delta <= delta.high
    assert 0.92 <= hit_mean / studies <= 0.98, hit_mean / studies
    assert 0.92 <= hit_delta / studies <= 0.98, hit_delta / studies
