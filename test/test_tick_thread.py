"""The tick out of rclpy's executor (:class:`~derg_ros.nodes.tick_thread.TickThread`): it
ticks on its own thread until stopped, does not chase deadlines it missed (the tick's
FixedRateClock catches up), and hands an exception of the tick to the main thread."""

from __future__ import annotations

import threading
import time

import pytest

from derg_ros.nodes.tick_thread import TickThread, rt_throttling_warning

pytestmark = pytest.mark.unit


def test_it_ticks_on_its_own_thread_until_stopped():
    seen = []
    thread = TickThread(lambda: seen.append(threading.current_thread().name), 0.002)
    thread.start()
    time.sleep(0.2)
    thread.join_and_raise()
    count = len(seen)
    time.sleep(0.02)
    assert count > 10 and len(seen) == count            # it ran, and it stopped
    assert set(seen) == {'tick'} and not thread.is_alive()


def test_a_late_tick_is_not_followed_by_a_burst():
    starts = []

    def slow():
        starts.append(time.monotonic())
        time.sleep(0.025)                        # 2.5 periods of 10 ms

    thread = TickThread(slow, 0.010)
    thread.start()
    time.sleep(0.3)
    thread.join_and_raise()
    gaps = [b - a for a, b in zip(starts, starts[1:])]
    assert len(gaps) >= 3
    assert min(gaps) >= 0.025                    # the missed deadlines were not replayed


def test_an_exception_in_the_tick_reaches_the_main_thread():
    def broken():
        raise ZeroDivisionError('in the tick')

    thread = TickThread(broken, 0.002)
    thread.start()
    thread.join(1.0)
    assert not thread.is_alive()
    with pytest.raises(ZeroDivisionError, match='in the tick'):
        thread.join_and_raise()


def test_a_chasing_loop_still_ticks_the_deadlines_a_slow_tick_passed():
    def run(chase):
        starts = []

        def tick():
            starts.append(time.monotonic())
            if len(starts) == 3:
                time.sleep(0.045)                # one slow tick: 4.5 periods of 10 ms
        thread = TickThread(tick, 0.010, chase=chase)
        thread.start()
        time.sleep(0.2)
        thread.join_and_raise()
        return starts

    skipping, chasing = run(0), run(5)
    # the chasing loop runs the passed deadlines back to back, then keeps to the clock
    assert len(chasing) >= len(skipping) + 3
    assert min(b - a for a, b in zip(chasing[3:], chasing[4:])) < 0.005


@pytest.mark.parametrize('runtime,period,warned', [
    ('950000', '1000000', False), ('1000000', '1000000', True), ('-1', '1000000', True)])
def test_a_host_that_does_not_throttle_real_time_tasks_is_named(tmp_path, runtime, period,
                                                                warned):
    limits = (tmp_path / 'runtime', tmp_path / 'period')
    limits[0].write_text(runtime + '\n')
    limits[1].write_text(period + '\n')
    message = rt_throttling_warning(limits)
    assert bool(message) == warned
    if warned:
        assert f'sched_rt_runtime_us {runtime} of sched_rt_period_us {period}' in message


def test_unreadable_limits_say_nothing(tmp_path):
    assert rt_throttling_warning((tmp_path / 'none', tmp_path / 'none')) == ''


def test_a_stop_while_compiling_ends_the_start_at_once():
    from types import SimpleNamespace

    from derg_ros.nodes.tick_thread import COMPILE_NOTICE_AFTER, compile_before_ready
    logged: list[str] = []
    logger = SimpleNamespace(info=logged.append, warning=logged.append)
    node = SimpleNamespace(compile_tick=lambda: time.sleep(5.0), get_logger=lambda: logger)
    stop = SimpleNamespace(signum=None)
    threading.Timer(0.2, lambda: setattr(stop, 'signum', 2)).start()
    begin = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        compile_before_ready(node, stop=stop)
    assert time.monotonic() - begin < COMPILE_NOTICE_AFTER + 0.5      # not the 5 s compile
    assert logged[-1] == 'stopped while compiling: not starting'
