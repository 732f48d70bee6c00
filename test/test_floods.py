"""Floods on an agent's inputs never freeze the one-process swarm: every input is taken by
the tick from a reader of bounded depth, never called back on the executor. Each flood
(goal, neighbour rows, wand poses) at 1 kHz through a second rclpy process, against
derg_run in the one-process layout at normal priority, measured with derg_swarm's own tick
record between the flood's first and last message (benchmarks/bench_flood.py, the same
run). Before the polled inputs the wand flood stopped every tick for good; the flood's own
processes (the flooder, the recorder, DDS) still take most of the two cores, so the share
asserted here is the freeze's floor, not the 95 % target (docs/plausibility.md)."""

from __future__ import annotations

import pytest
from conftest import load_script, log_lines, next_domain_id

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _bench():
    return load_script('benchmarks/bench_flood.py')


@pytest.mark.parametrize('flood', ['goal', 'neighbours', 'wand'])
def test_a_1khz_flood_never_freezes_the_governor(tmp_path, flood):
    row = _bench().one_run(flood, 1000.0, 8.0, tmp_path / flood, next_domain_id())
    assert row['sent'] > 3000, row                            # the flood really ran
    assert row['step_share_during_flood'] >= 0.05, row        # measured 21-50 %, 0 before
    assert row['flight_collision'] is False and not row['unstable'], row
    assert row['exit_code'] == 0, (row['incomplete_causes'], log_lines(
        tmp_path / flood, nodes=[c.split()[0] for c in row['incomplete_causes']]))
