"""stats.py: point estimates agree with rliable; closed-form binomial intervals are right."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import metrics as rl

from ablate.report import stats

pytestmark = pytest.mark.fast


@pytest.fixture
def matrices():
    rng = np.random.default_rng(1)
    x = rng.random((4, 6))  # runs x tasks
    y = np.clip(x - 0.1 + 0.05 * rng.standard_normal((4, 6)), 0, 1)
    return x, y


def cols(matrix):
    return [matrix[:, j] for j in range(matrix.shape[1])]


def test_point_estimates_match_rliable(matrices):
    x, y = matrices
    assert stats.iqm(cols(x)) == pytest.approx(rl.aggregate_iqm(x))
    assert stats.mean_score(cols(x)) == pytest.approx(rl.aggregate_mean(x))
    assert stats.probability_of_improvement(cols(x), cols(y)) == pytest.approx(
        rl.probability_of_improvement(x, y)
    )


def test_vectorised_poi_equals_mann_whitney(matrices):
    x, y = matrices
    x[0, 0] = y[1, 0]  # a tie counts half
    for j in range(x.shape[1]):
        mine = stats.poi_per_task(x[None, :, j], y[None, :, j])[0]
        assert mine == pytest.approx(rl.probability_of_improvement(x[:, [j]], y[:, [j]]))


def test_ragged_columns_and_missing_values():
    columns = [np.array([0.2, 0.4, np.nan]), np.array([1.0]), np.array([])]
    assert stats.mean_score(columns) == pytest.approx((0.3 + 1.0) / 2)
    assert np.isnan(stats.mean_score([np.array([])]))


@pytest.mark.parametrize(("k", "n"), [(0, 5), (4, 5), (5, 5), (13, 20)])
def test_jeffreys_brackets_the_rate_and_tightens_with_episodes(k, n):
    small, large = stats.jeffreys_interval(k, n), stats.jeffreys_interval(10 * k, 10 * n)
    assert small.low <= k / n <= small.high
    assert large.high - large.low < small.high - small.low
    # 0 of n and n of n keep a one-sided interval (the Jeffreys convention), never zero width.
    assert small.high - small.low > 0.3
