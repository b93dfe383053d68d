"""The hierarchical posterior behind every interval: checked against theory and by simulation.

Coverage is checked against worlds that are not the posterior's model (tests/ablate/report/
worlds.py: shared state difficulty and variant x state interaction on the logit scale, seed
effects on the logit scale with a true SD drawn per study, cells near 0 and 1, mixed training,
best-of-K): at least 500 studies per layout, and the 95% intervals of a variant's mean and of
the paired difference must cover the truth 92-98% of the time in every layout with >= 2 seeds.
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

pytestmark = pytest.mark.fast

SEED_SD = 0.1


def run_of(seed: int, outcomes: np.ndarray, epoch: int = 10) -> RunEvidence:
    episodes = {(0, i): bool(o) for i, o in enumerate(outcomes)}
    return RunEvidence(seed, (Evaluation(epoch, int(outcomes.sum()), len(outcomes), episodes),))


def posterior(evidence, best_k=None, reps=2000, seed=0, mixed=False, **kw) -> Posterior:
    tasks = sorted({t for by_task in evidence.values() for t in by_task})
    sv = estimate_seed_variance(evidence, best_k, mixed=mixed)
    return Posterior(evidence, tasks, best_k, sv, **kw, reps=reps, seed=seed)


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
    SD sqrt(p(1-p)/n) (to within 2%), centred on the Jeffreys posterior mean."""
    ev = one_cell(60, 100)
    sv = estimate_seed_variance(ev, None, prior_sd=0.0)
    post = Posterior(ev, ["t"], None, sv, reps=20000)
    draws = post._cells("x")[0][:, 0]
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


def test_best_k_rule_reselects_and_removes_the_winners_curse_from_the_centre():
    """Six evaluations of one run on the same 40 states, every checkpoint truly at 0.5: the
    observed best-3 mean is optimistic; the replicates re-select on evaluations correlated
    through the shared states and are centred below the raw rule value. (A bootstrap bias
    estimate is smallest where the truths tie, as here: it removes about half the optimism;
    the coverage test checks best-of-K intervals where checkpoints nearly tie.)"""
    rng = np.random.default_rng(8)
    optimism, centred = [], []
    for _ in range(40):
        evals = tuple(
            Evaluation(e, int(o.sum()), 40, {(0, j): bool(x) for j, x in enumerate(o)})
            for e, o in ((10 * (i + 1), rng.random(40) < 0.5) for i in range(6))
        )
        run = RunEvidence(0, evals)
        sv = estimate_seed_variance({"x": {"t": [run]}}, 3, prior_sd=0.0)
        draws = Posterior({"x": {"t": [run]}}, ["t"], 3, sv, reps=2000)._cells("x")[0][:, 0]
        optimism.append(run.point(3) - 0.5)
        centred.append(np.median(draws) - 0.5)
        ci = single_run_interval(run, 3)
        assert ci.low <= run.point(3) <= ci.high
    assert np.mean(optimism) > 0.03  # the winner's curse of the raw rule
    assert np.mean(centred) < 0.6 * np.mean(optimism)
    # A run evaluated only K times selects nothing: the plain posterior mean (Jeffreys).
    plain = RunEvidence(0, tuple(Evaluation(e, 10 + (e == 60), 20) for e in range(10, 70, 10)))
    ev = {"x": {"t": [plain]}}
    sv = estimate_seed_variance(ev, 6, prior_sd=0.0)
    draws = Posterior(ev, ["t"], 6, sv, reps=4000)._cells("x")[0][:, 0]
    assert draws.mean() == pytest.approx((5 * 10.5 + 11.5) / 6 / 21, abs=0.005)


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
    per_task = posterior(ev).mean("x")
    mixed = posterior(ev, mixed=True)
    shared = mixed.mean("x")
    assert shared.high - shared.low > 1.3 * (per_task.high - per_task.low)
    assert "mixed training" not in per_task.method
    assert "assumed 10.0 pp" in mixed.method and "under-cover" in mixed.method


def test_shared_states_are_not_fresh_episodes():
    """Every seed met the same 20 states, whose difficulty varies: more seeds shrink the seed
    part of the mean's interval, never the states' part (the old model let it shrink to 0)."""
    rng = np.random.default_rng(12)
    difficulty = rng.random(20) < 0.5  # half the states always succeed, half never
    ev = {"x": {"t": [run_of(s, difficulty.copy()) for s in range(30)]}}
    ci = posterior(ev).mean("x")
    # 30 identical seeds: seed SD 0, yet the 20 states leave a binomial-sized interval.
    assert ci.high - ci.low > 0.8 * 2 * 1.96 * np.sqrt(0.25 / 20)


def test_seed_variance_subtracts_only_the_within_state_part():
    """State difficulty shared by every seed is not seed variance and is not subtracted."""
    rng = np.random.default_rng(13)
    ev = {"x": {}}
    for m in range(30):
        logits = rng.normal(0, 2.0, 40)  # strongly varying state difficulty
        ev["x"][f"t{m}"] = [
            run_of(s, rng.random(40) < 1 / (1 + np.exp(-(logits + rng.normal(0, 0.8)))))
            for s in range(4)
        ]
    sv = estimate_seed_variance(ev, None)
    assert sv.df == 90
    # true seed SD on the probability scale: ~0.8 * E[p(1-p)] ~ 0.1 for these states
    assert 0.06 < sv.sd < 0.16, sv.sd


def test_mixed_training_counts_degrees_of_freedom_by_policy():
    rng = np.random.default_rng(14)
    ev = {v: {f"t{m}": [run_of(s, rng.random(20) < 0.5) for s in range(3)] for m in range(6)}
          for v in ("x", "y")}  # fmt: skip
    assert estimate_seed_variance(ev, None).df == 2 * 6 * 2
    mixed = estimate_seed_variance(ev, None, mixed=True)
    assert mixed.df == 2 * 2 and mixed.policy is not None
    assert "by policy" in mixed.describe()


def test_every_interval_contains_its_estimate():
    """Property over random studies, cells at 0 and 1 included (a 0/2 cell printed
    '0.0 [0.8, 45.8]' before)."""
    rng = np.random.default_rng(15)
    for i in range(40):
        seeds, n = int(rng.integers(1, 4)), int(rng.integers(2, 12))
        ev = {
            v: {f"t{m}": [run_of(s, rng.random(n) < rng.choice([0.0, 1.0, rng.random()]))
                          for s in range(seeds)] for m in range(3)}
            for v in ("x", "y")
        }  # fmt: skip
        post = posterior(ev, reps=300, seed=i, mixed=bool(i % 2))
        checks = [post.mean("x"), post.iqm("x"), post.task("x", "t0"),
                  post.delta("x", "y").interval]  # fmt: skip
        checks += [single_run_interval(r, None) for r in ev["x"]["t1"]]
        for ci in checks:
            assert ci.low <= ci.point <= ci.high, (i, ci)
        zero = RunEvidence(0, (Evaluation(1, 0, 2),))
        assert single_run_interval(zero, None).low == 0.0
