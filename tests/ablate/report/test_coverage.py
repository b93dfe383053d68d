"""Coverage of the report's 95% intervals against a world that is not the model.

Studies from tests/ablate/report/worlds.py (shared state difficulty and a variant x state
interaction on the logit scale, seed effects on the logit scale with a true SD drawn per study,
a block part of the seed effect shared by the variants of one seed at correlation 0 to 0.9,
a variant with 3x the others' seed x variant interaction, a variant missing a seed, cells near
0 and 1, mixed training, best-of-K): the paired difference must cover the truth 92-98% of the
time in every layout with >= 2 seeds, and a variant's mean in every such layout where the
variants' seed effects are alike (under a heterogeneous variant the mean of that variant rests
on the pooled seed variance: bench/interval_coverage.py prints it). The bench prints the whole
table with 1000 studies, one-seed layouts and the independent-seed method's widths included.
"""

from __future__ import annotations

import pytest

from tests.ablate.report.worlds import LAYOUTS, coverage

pytestmark = pytest.mark.slow

TESTED = [w for w in LAYOUTS if w.seeds >= 2]


@pytest.mark.parametrize("layout", TESTED, ids=lambda w: w.name)
def test_coverage_against_a_world_that_is_not_the_model(layout):
    """92-98% for Δ in every layout with >= 2 seeds; for a variant's mean where no variant is
    heterogeneous."""
    row = coverage(layout, studies=300, reps=400, seed=2026)
    assert 0.92 <= row["delta_coverage"] <= 0.98, row
    if not layout.hetero:
        assert 0.92 <= row["mean_coverage"] <= 0.98, row
