"""Seeds as blocks (ablate/report/seed_blocks.py, the Posterior's per-seed shifts): the seed x
variant interaction estimated from the study, a block with a missing run, the caption."""

from __future__ import annotations

import numpy as np
import pytest

from ablate.report.seed_blocks import _additive_fit, estimate_blocks
from ablate.report.uncertainty import Posterior, estimate_seed_variance
from tests.ablate.report.test_uncertainty import run_of

pytestmark = pytest.mark.fast


def test_the_additive_fit_takes_a_missing_cell_and_counts_its_degrees_of_freedom() -> None:
    # y = variant + seed exactly, with one cell missing: residuals 0, df = N - V - S + 1.
    v, s = {"a": 0.1, "b": 0.3, "c": 0.6}, {0: 0.0, 1: 0.05, 2: -0.02}
    y = {(lab, seed): v[lab] + s[seed] for lab in v for seed in s if (lab, seed) != ("c", 2)}
    resid, df = _additive_fit(y)
    assert df == 8 - 3 - 3 + 1
    assert max(abs(r) for r in resid.values()) < 1e-12


def _study(shift, n=400, seeds=(0, 1, 2), variants=("x", "y", "z"), missing=(), rng_seed=0):
    """Three variants, two tasks, many episodes; each run's rate 0.5 + shift(variant, seed)."""
    rng = np.random.default_rng(rng_seed)
    out: dict = {}
    for v in variants:
        out[v] = {}
        for t in ("t0", "t1"):
            runs = []
            for s in seeds:
                if (v, s) in missing:
                    continue
                rate = 0.5 + shift(v, s)
                runs.append(run_of(s, rng.random(n) < rate))
            out[v][t] = runs
    return out


def test_a_seed_effect_every_variant_shares_is_a_block_and_leaves_a_delta() -> None:
    """All seed-to-seed spread common to the variants: the interaction is estimated near 0,
    the correlation near 1, and Δ's interval is far narrower than a variant's mean's."""
    common = {0: -0.15, 1: 0.0, 2: 0.15}
    evidence = _study(lambda v, s: common[s])
    sv = estimate_seed_variance(evidence, None)
    assert sv.blocks is not None and sv.blocks.cell is not None
    assert sv.blocks.cell.df == 2 * (3 - 1) * (3 - 1)  # two tasks, (V-1)(S-1) each
    assert sv.correlation() > 0.8
    post = Posterior(evidence, ["t0", "t1"], None, sv, reps=2000, seed=1)
    delta, mean = post.delta("x", "y").interval, post.mean("x")
    assert (delta.high - delta.low) < 0.5 * (mean.high - mean.low)
    assert "seeds as blocks" in post.method and "correlation of" in post.method


def test_a_block_with_a_missing_run_keeps_the_seed_effect_it_does_not_cancel() -> None:
    """y not trained at seed 2: its mean over seeds 0-1 and x's over 0-2 meet different seed
    effects, so Δ(x, y) keeps the blocks' variance (wider), while Δ(x, z), both complete,
    cancels it."""
    common = {0: -0.15, 1: 0.0, 2: 0.15}
    evidence = _study(lambda v, s: common[s], missing={("y", 2)})
    post = Posterior(evidence, ["t0", "t1"], None, estimate_seed_variance(evidence, None),
                     reps=2000, seed=1)  # fmt: skip
    full, partial = post.delta("x", "z").interval, post.delta("x", "y").interval
    assert (partial.high - partial.low) > 1.5 * (full.high - full.low)


def test_one_seed_keeps_the_conservative_independent_assumption_and_says_so() -> None:
    evidence = _study(lambda v, s: 0.0, seeds=(0,))
    sv = estimate_seed_variance(evidence, None)
    assert sv.blocks is None and sv.correlation() is None
    assert "assumed to share no seed effect" in sv.describe()


def test_a_variant_with_a_larger_interaction_gets_its_own_estimate() -> None:
    """x's seed effect swings 6x the others' (which share theirs): the preliminary test flags
    x, whose Δ then carries its own, larger interaction."""
    own = {("x", 0): -0.3, ("x", 1): 0.3, ("x", 2): -0.3, ("x", 3): 0.3}
    evidence = _study(lambda v, s: own.get((v, s), 0.05 * (s % 2)), seeds=(0, 1, 2, 3),
                      variants=("x", "y", "z", "w"))  # fmt: skip
    blocks = estimate_blocks(evidence, None, mixed=False)
    assert blocks is not None and set(blocks.heterogeneous) == {"x"}
    assert blocks.heterogeneous["x"].value > 3 * blocks.cell.value  # the pooled holds x too
    post = Posterior(evidence, ["t0", "t1"], None, estimate_seed_variance(evidence, None),
                     reps=2000, seed=2)  # fmt: skip
    dx, dz = post.delta("x", "y").interval, post.delta("z", "y").interval
    assert (dx.high - dx.low) > 1.5 * (dz.high - dz.low)
    assert "x: interaction larger than the others'" in post.method


def test_independent_seeds_is_the_method_before_blocks_and_says_so() -> None:
    """`ablate report --independent-seeds`: the same study with the variants of a seed treated
    as sharing nothing (wider Δ where they share their seed effects), captioned so."""
    from ablate.report.seed_variance import without_blocks

    common = {0: -0.15, 1: 0.0, 2: 0.15}
    evidence = _study(lambda v, s: common[s])
    sv = estimate_seed_variance(evidence, None)
    blocked = Posterior(evidence, ["t0", "t1"], None, sv, reps=2000, seed=1)
    plain = Posterior(evidence, ["t0", "t1"], None, without_blocks(sv), reps=2000, seed=1)
    d_blocked, d_plain = blocked.delta("x", "y").interval, plain.delta("x", "y").interval
    assert (d_plain.high - d_plain.low) > 2 * (d_blocked.high - d_blocked.low)
    assert "(--independent-seeds)" in plain.method
