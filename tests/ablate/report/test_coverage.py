"""Coverage of the report's 95% intervals against a world that is not the model.

At least 500 studies per layout from tests/ablate/report/worlds.py (shared state difficulty
and a variant x state interaction on the logit scale, seed effects on the logit scale with a
true SD drawn per study, cells near 0 and 1, mixed training, best-of-K): a variant's mean and
the paired difference must cover the truth 92-98% of the time in every layout with >= 2
seeds. bench/interval_coverage.py prints the whole table, one-seed layouts included.
"""

from __future__ import annotations

import pytest

from tests.ablate.report.worlds import LAYOUTS, coverage


@pytest.mark.parametrize("layout", [w for w in LAYOUTS if w.seeds >= 2], ids=lambda w: w.name)
def test_coverage_against_a_world_that_is_not_the_model(layout):
    """92-98% for a variant's mean and for Δ in every layout with >= 2 seeds."""
    row = coverage(layout, studies=500, reps=500, seed=2026)
    assert 0.92 <= row["mean_coverage"] <= 0.98, row
    assert 0.92 <= row["delta_coverage"] <= 0.98, row
