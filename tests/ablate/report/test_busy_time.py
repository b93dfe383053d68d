"""The time a study kept the machine busy, from its runs' metric timestamps."""

from __future__ import annotations

import pytest

from ablate.report.busy_time import active_spans, union_seconds

pytestmark = pytest.mark.fast


def _ms(*seconds: float) -> list[int]:
    return [int(1000 * s) for s in seconds]


def test_one_attempt_is_one_span_of_its_own_seconds_ending_at_its_last_point() -> None:
    points = _ms(*range(1000, 1600, 5))  # an epoch every 5 s
    assert active_spans(points, [620.0]) == [(1595 - 620.0, 1595.0)]


def test_a_stopped_and_resumed_run_is_two_spans_and_the_gap_is_not_counted() -> None:
    first = list(range(1000, 1200, 5))  # stopped after ~200 s, resumed an hour later
    second = list(range(5000, 5800, 5))
    spans = active_spans(_ms(*first, *second), [210.0, 805.0])
    assert spans == [(1195 - 210.0, 1195.0), (5795 - 805.0, 5795.0)]
    assert union_seconds(spans) == pytest.approx(1015.0)


def test_an_evaluation_pause_is_not_mistaken_for_a_stop() -> None:
    # one attempt with a 250 s evaluation in the middle: one span, whatever the attempt count
    points = _ms(*range(0, 100, 5), *range(345, 445, 5))
    assert len(active_spans(points, [450.0, 10.0])) == 1


def test_clusters_that_do_not_match_the_attempts_share_the_uncovered_seconds() -> None:
    # two attempts, but the first logged nothing before it was stopped: one cluster of 95 s
    points = _ms(*range(0, 100, 5))
    assert active_spans(points, [50.0, 200.0]) == [(95 - 250.0, 95.0)]


def test_the_union_counts_overlapping_runs_once() -> None:
    assert union_seconds([(0, 10), (5, 20), (30, 40), (32, 35)]) == 30
    assert union_seconds([]) == 0 and active_spans([], [1.0]) == []
