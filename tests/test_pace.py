"""The control loop's pace on given times (twin/sync/pace.py): overruns, the window's rate
and start jitter, and the judgement behind LOOP_SLOW, against figures worked by hand."""

from __future__ import annotations

import pytest

from twin.sync.pace import Pace


def run(pace: Pace, starts: list[float], period: float = 0.01) -> None:
    """Cycles that started at `starts` (s), each due a period after the one before."""
    deadline = starts[0]
    for start in starts:
        if pace.started(start, deadline):
            deadline = start
        deadline += period


def test_a_loop_on_time_keeps_its_rate_and_is_not_slow():
    pace = Pace(100.0, window=20)
    run(pace, [0.01 * k for k in range(4)])
    stats, fresh = pace.stats(1.0, 4, 0.5, 0)
    assert fresh and pace.slow(stats) is None  # 4 of 20: too few cycles to judge
    run(pace, [0.04 + 0.01 * k for k in range(16)])
    stats, fresh = pace.stats(1.5, 20, 0.5, 0)
    assert not fresh and stats.cycles == 20  # (recomputed once a second)
    stats, fresh = pace.stats(2.0, 20, 0.5, 0)
    assert fresh and stats.rate_hz == pytest.approx(100.0) and stats.jitter_p99_ms < 1e-9
    assert pace.slow(stats) is False and pace.overruns == 0


def test_cycles_a_period_late_are_overruns_and_the_loop_is_slow():
    pace = Pace(100.0, window=20)
    run(pace, [0.022 * k for k in range(20)])  # each 12 ms late: 45 Hz
    stats, _ = pace.stats(1.0, 20, 0.5, 0)
    assert pace.overruns == 19 and stats.rate_hz == pytest.approx(1 / 0.022)
    assert stats.jitter_max_ms == pytest.approx(12.0) and pace.slow(stats) is True


@pytest.mark.parametrize(("late", "slow"), [(0.026, True), (0.011, False)])
def test_a_rate_kept_with_late_starts_is_slow_by_its_jitter_alone(late, slow):
    """On time on average, but every tenth cycle starts `late` (then catches up): the rate
    is 100 Hz, and the loop is slow by its p99 when that is over 2.5 periods (26 ms), not
    for a shared machine's hiccups of a period (11 ms)."""
    pace = Pace(100.0, window=100)
    starts = [0.01 * k + (late if k % 10 == 5 else 0.0) for k in range(100)]
    deadline = 0.0
    for start in starts:
        pace.started(start, deadline)
        deadline += 0.01  # (the schedule kept: a late start is not a restart here)
    stats, _ = pace.stats(1.0, 100, 0.5, 0)
    assert stats.rate_hz == pytest.approx(100.0)
    assert stats.jitter_p99_ms == pytest.approx(late * 1e3)
    assert pace.slow(stats) is slow
