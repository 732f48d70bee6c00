"""derg_ros.radio.neighbour_table.NeighbourTable: the rule for rows older than the stored one. One
sender's rows, however reordered, are dropped without a word; rows of a second source
for the same id (older, and farther than the speed bound allows) are refused by name,
which holds the receiver."""

from __future__ import annotations

import numpy as np
import pytest

from derg_ros.radio.link import RadioParams
from derg_ros.radio.neighbour_table import NeighbourTable

pytestmark = pytest.mark.unit


def table() -> NeighbourTable:
    return NeighbourTable(1, RadioParams(), 0.1, 0.0, ids=[1, 2, 3], speed_bound=2.0)


def send(t: NeighbourTable, stamp: float, point, now: float) -> list:
    return t.receive(np.array([2]), np.array([stamp]), np.array([point], float),
                     np.zeros(3), now)


def test_one_senders_jittered_rows_are_dropped_silently_and_the_newest_kept():
    t = table()
    rng = np.random.default_rng(1)
    stamps = np.arange(0.0, 1.0, 0.01)                 # 100 Hz, moving at 1.9 m/s
    arrive = stamps + 0.02 + rng.uniform(0.0, 0.05, stamps.size)    # 50 ms of jitter
    problems = []
    for k in np.argsort(arrive):
        problems += send(t, stamps[k], [1.9 * stamps[k], 0.0, 1.0], arrive[k])
    assert problems == [] and t.refusals == {}
    assert t.stamp[0] == stamps[-1] and t.points[0, 0] == pytest.approx(1.9 * stamps[-1])
    assert np.isneginf(t.refused_at)


def test_older_rows_far_from_the_stored_one_are_a_second_source_and_hold():
    t = table()
    assert send(t, 0.00, [1.0, 0.0, 1.0], 0.01) == []   # the radio's row
    assert send(t, 0.30, [100.0, 0.0, 1.0], 0.30) == []  # stale slot: a reappearance
    problems = send(t, 0.29, [1.0, 0.0, 1.0], 0.31)      # the radio again, older
    assert [c for c, _ in problems] == ['conflicting rows'], problems
    assert 'neighbour 2' in problems[0][1] and 'two sources' in problems[0][1]
    assert t.refused_at == 0.31 and t.refusals == {'conflicting rows': 1}
    assert t.points[0, 0] == 100.0                       # nothing is stored from it
    assert send(t, 0.295, [100.0, 0.0, 1.0], 0.32) == []  # older but where it was: silent


def oracle_receive(table: dict, ids, stamps, points, position, now, *, own, allowed,
                   speed_bound, timeout, tolerance, spread):
    """The receiver's row rules as docs/plausibility.md states them, one row after the
    other in plain Python: the causes of the refused rows; ``table`` (id -> [stamp, point,
    last distance, delivered]) updated."""
    causes = []
    for k, stamp, point in zip(ids, stamps, points):
        k = int(k)
        if k == own:
            causes.append('own id')
        elif k not in allowed:
            causes.append('unknown id')
        elif not (np.isfinite(point).all() and np.isfinite(stamp)):
            causes.append('not finite')
        elif len(point) > 3 and np.linalg.norm(point[3:]) > speed_bound:
            causes.append('implausible velocity')
        elif stamp > now + tolerance:
            causes.append('future stamp')
        elif k in table:
            old_stamp, old_point = table[k][0], table[k][1]
            step = float(np.linalg.norm(point[:3] - old_point[:3]))
            plausible = step <= speed_bound * (abs(stamp - old_stamp) + 0.01)
            if stamp < old_stamp:
                table[k][3] = now
                if not plausible:
                    causes.append('conflicting rows')
            elif now - old_stamp <= timeout and not plausible:
                causes.append('implausible jump')
            else:
                table[k] = [stamp, point.copy(),
                            float(np.linalg.norm(point[:3] - position)) + spread, now]
        else:
            table[k] = [stamp, point.copy(),
                        float(np.linalg.norm(point[:3] - position)) + spread, now]
    return causes


def test_rows_follow_the_stated_rules_in_order_against_a_plain_python_oracle():
    """Random messages (repeated ids, own and unknown ids, NaNs, future stamps, jumps,
    reorders, fast velocities) against :func:`oracle_receive`: the same refusals in the
    same order, and the same stored rows, message after message."""
    rng = np.random.default_rng(7)
    for velocities in (False, True):
        width = 6 if velocities else 3
        t = NeighbourTable(1, RadioParams(), 0.1, 0.25, ids=[1, 2, 3, 4], speed_bound=2.0,
                           velocities=velocities)
        model: dict = {}
        now = 0.0
        for _ in range(400):
            now += 0.01
            n = int(rng.integers(0, 7))
            ids = rng.choice([1, 2, 2, 3, 3, 4, 9], n)
            stamps = now - rng.choice([0.0, 0.005, 0.02, 0.2, -0.05], n)
            points = rng.normal(0.0, 0.02, (n, width))
            points[:, 0] += ids * 1.0 + rng.choice([0.0, 0.0, 0.0, 3.0], n)
            if velocities:
                points[:, 3:] *= rng.choice([1.0, 200.0], (n, 1))
            points[rng.random((n, width)) < 0.02] = np.nan
            position = rng.normal(0.0, 1.0, 3)
            got = [cause for cause, _ in t.receive(ids, stamps, points, position, now)]
            want = oracle_receive(model, ids, stamps, points, position, now, own=1,
                                  allowed={1, 2, 3, 4}, speed_bound=2.0, timeout=0.1,
                                  tolerance=0.01, spread=0.25)
            assert got == want, (ids, stamps, points)
            assert set(t.slots) == set(model)
            for k, (stamp, point, distance, delivered) in model.items():
                j = t.slots[k]
                assert t.stamp[j] == stamp and t.delivered[j] == delivered
                assert np.array_equal(t.points[j], point)
                assert t.last_distance[j] == pytest.approx(distance, abs=1e-12)


def test_every_refusal_names_its_row():
    t = table()
    send(t, 0.0, [1.0, 0.0, 1.0], 0.0)
    ids = np.array([1, 7, 2, 2, 3])
    stamps = np.array([0.01, 0.01, np.nan, 0.5, 0.01])
    points = np.array([[0, 0, 1], [0, 0, 1], [1, 0, 1], [1, 0, 1], [0, 0, 1.0]])
    problems = t.receive(ids, stamps, points, np.zeros(3), 0.02)
    assert [c for c, _ in problems] == ['own id', 'unknown id', 'not finite', 'future stamp']
    assert '(id 1) itself' in problems[0][1] and 'neighbour id 7' in problems[1][1]
    assert '0.480 s ahead' in problems[3][1]
    assert set(t.slots) == {2, 3}
    problems = send(t, 0.03, [2.0, 0.0, 1.0], 0.03)
    assert [c for c, _ in problems] == ['implausible jump']
    assert '1.000 m from its last one, 0.030 s before' in problems[0][1]
