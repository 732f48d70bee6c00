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


def test_bench_governor_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_governor.py', '--repeats', '1',
                           '--scale', '0.01'], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cases = {line[:44].strip() for line in proc.stdout.splitlines() if 'N=' in line}
    assert {'kernel rows N=1', 'governor N=1', 'PSC N=100', 'RK4 N=9'} <= cases, proc.stdout


def test_bench_startup_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_startup.py', '--warm', '1',
                           '--no-cold', '--scenario', 'config/scenarios/fig8.yaml'],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert any(line.startswith('warm') for line in proc.stdout.splitlines()), proc.stdout
