"""FixedRateClock: steps due per callback, catch-up cap, and the reported tick statistics."""

from __future__ import annotations

import time

import numpy as np
import pytest

from derg_ros.runtime.pacing import FixedRateClock

pytestmark = pytest.mark.unit


def test_on_time_callbacks_run_one_step_each():
    clock = FixedRateClock(0.002)
    due = [clock.due(1.0 + k * 0.002 + 1e-5) for k in range(100)]
    assert due == [1] * 100
    s = clock.stats()
    assert s['tick_share'] == pytest.approx(1.0)
    assert s['step_share'] == pytest.approx(1.0)
    assert s['period_p50_ms'] == pytest.approx(2.0)
    assert s['skipped'] == 0
    assert clock.real_time_factor() == pytest.approx(1.0)


def test_a_late_callback_catches_up_the_missed_steps():
    clock = FixedRateClock(0.002, max_catch_up=5)
    assert clock.due(0.0) == 1
    assert clock.due(0.0021) == 1
    assert clock.due(0.0025) == 0           # early: nothing due
    assert clock.due(0.0081) == 3           # ticks at 4, 6 and 8 ms were missed
    assert clock.steps == 5 and clock.time == pytest.approx(0.010)
    s = clock.stats()
    assert s['callbacks'] == 4
    assert s['step_share'] == pytest.approx(5 / (0.0081 / 0.002 + 1))


def test_steps_beyond_the_cap_are_skipped_and_lower_the_real_time_factor():
    clock = FixedRateClock(0.002, max_catch_up=2)
    clock.due(0.0)
    assert clock.due(0.0201) == 2           # 10 due, 2 run, 8 skipped
    assert clock.skipped == 8
    assert clock.due(0.0221) == 1           # the origin moved: back to one per tick
    assert clock.real_time_factor() == pytest.approx(3 * 0.002 / 0.0221, rel=1e-6)


def test_period_percentiles_see_the_jitter():
    rng = np.random.default_rng(0)
    clock = FixedRateClock(0.002)
    t = 0.0
    for _ in range(2000):
        t += 0.002 + (0.004 if rng.random() < 0.05 else 0.0)
        clock.due(t)
    s = clock.stats()
    assert s['period_p50_ms'] == pytest.approx(2.0)
    assert s['period_p99_ms'] == pytest.approx(6.0)
    assert 0.85 < s['tick_share'] < 0.95


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match='dt'):
        FixedRateClock(0.0)
    with pytest.raises(ValueError, match='max_catch_up'):
        FixedRateClock(0.002, max_catch_up=0)


def test_work_per_callback_is_the_thread_cpu_time_between_due_and_done():
    clock = FixedRateClock(0.002)
    for k in range(5):
        clock.due(k * 0.002)
        spin_until = time.thread_time() + 0.003      # 3 ms of CPU work
        while time.thread_time() < spin_until:
            pass
        clock.done()
    s = clock.stats()
    assert 2.9 <= s['work_p50_ms'] < 10.0
    assert s['work_cores'] > 1.0                     # 3 ms of work per 2 ms tick


def test_statistics_over_a_window_leave_out_what_came_before_it():
    """derg_run's window starts when the scenario plays: a start-up stall before it is not
    counted, one inside it is."""
    from derg_ros.runtime.pacing import tick_statistics
    clock = FixedRateClock(0.002)
    t = 0.0
    for k in range(3000):
        t += 0.002 + (0.3 if k in (100, 2500) else 0.0)    # 0.3 s stalls ending at 0.5, 5.6 s
        clock.due(t)
        clock.done()
    whole = clock.stats()
    window = tick_statistics(clock.record(), 0.002, since=1.0)
    assert whole['period_max_ms'] == pytest.approx(302.0)
    assert whole['periods_over_10ms'] == 2 and window['periods_over_10ms'] == 1
    assert window['period_max_at_s'] == pytest.approx(0.002 * 2501 + 0.6 - 1.0, abs=0.003)
    assert window['callbacks'] == sum(1 for k in range(3000) if clock.record()['times'][k] >= 1)
    late = tick_statistics(clock.record(), 0.002, since=6.0)   # after both stalls
    assert late['periods_over_10ms'] == 0 and late['tick_share'] == pytest.approx(1.0)
    assert late['real_time_factor'] == pytest.approx(1.0)
    assert whole['tick_share'] < window['tick_share'] < late['tick_share']


def test_a_node_that_stops_ticking_is_found_also_when_it_never_ticks_again():
    import numpy as np

    from derg_ros.runtime.pacing import TICK_GAP_LIMIT, tick_gaps
    t = np.concatenate([np.arange(0.0, 8.6, 0.002), [8.6]])     # the wand flood: last tick
    gaps = tick_gaps(t + 100.0, since=100.0, until=131.0)      # at 8.6 s of a 31 s run
    assert len(gaps) == 1 and gaps[0]['until_end']
    assert gaps[0]['start'] == pytest.approx(8.6) and gaps[0]['duration'] == pytest.approx(22.4)
    t = np.concatenate([np.arange(0.0, 3.0, 0.002), np.arange(5.0, 10.0, 0.002)])
    gaps = tick_gaps(t, since=0.0, until=10.0)                  # a 2 s stall mid-run
    assert len(gaps) == 1 and not gaps[0]['until_end']
    assert gaps[0]['start'] == pytest.approx(2.998) and gaps[0]['duration'] == pytest.approx(2.002)
    assert tick_gaps(np.arange(0.0, 10.0, 0.002), since=0.0, until=10.0) == []
    assert tick_gaps(np.arange(0.0, 10.0, TICK_GAP_LIMIT * 0.99), since=0.0, until=9.9) == []
    assert tick_gaps(np.zeros(0), since=0.0, until=3.0)[0]['duration'] == 3.0   # never
