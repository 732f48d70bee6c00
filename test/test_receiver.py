"""derg_ros.receiver.NeighbourTable: the rule for rows older than the stored one. One
sender's rows, however reordered, are dropped without a word; rows of a second source
for the same id (older, and farther than the speed bound allows) are refused by name,
which holds the receiver."""

from __future__ import annotations

import numpy as np
import pytest

from derg_ros.radio import RadioParams
from derg_ros.receiver import NeighbourTable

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
