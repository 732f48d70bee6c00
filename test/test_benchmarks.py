"""Smoke tests of the benchmarks on a tiny size: they run and print their figures."""

import subprocess
import sys

import pytest
from conftest import ROOT

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_bench_flood_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_flood.py', '--duration', '3',
                           '--rate', '200', '--floods', 'goal'], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    row = next(s for s in proc.stdout.splitlines() if 'governor steps' in s)
    assert 'goal' in row and 'collisions 0' in row and 'exit 0' in row, row
