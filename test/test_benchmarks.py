"""Smoke tests of the benchmarks on a tiny size: they run and print their figures."""

import json
import subprocess
import sys

import pytest
from conftest import ROOT, next_domain_id

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def run_benchmark(script: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``benchmarks/<script>`` with ``args`` in a fresh interpreter, its output captured."""
    return subprocess.run([sys.executable, f'benchmarks/{script}', *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_bench_flood_runs_on_a_tiny_size():
    proc = run_benchmark('bench_flood.py', '--duration', '3', '--rate', '200', '--floods',
                         'goal', '--domain-id', str(next_domain_id()), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    row = next(s for s in proc.stdout.splitlines() if 'governor steps' in s)
    assert 'goal' in row and 'collisions 0' in row and 'exit 0' in row, row


def test_bench_readers_runs_on_a_tiny_size():
    proc = run_benchmark('bench_readers.py', '--topics', '2', '--readers', '0,1',
                         '--seconds', '1', '--domain-id', str(next_domain_id()), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert any(s.startswith('0 readers: publisher median') for s in lines), lines
    one = next(s for s in lines if s.startswith('  1 readers, run 0'))
    assert int(one.rsplit('took', 1)[1]) > 0, one           # the reader took messages


def test_bench_dds_ops_runs_on_a_tiny_size():
    proc = run_benchmark('bench_dds_ops.py', '--seconds', '1', '--readers', '0,1',
                         '--domain-id', str(next_domain_id()), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    one = next(s for s in proc.stdout.splitlines() if s.startswith('  1 p^v readers'))
    assert 'publish' in one and 'process cores' in one, one
    taken = float(one.rsplit('odometry taken', 1)[1])
    assert taken > 0.0, one          # the source's messages came (a loaded suite: not all)


@pytest.mark.parametrize('work', ['none', 'kernel'])
def test_bench_graph_floor_runs_on_a_tiny_size(work):
    proc = run_benchmark('bench_graph_floor.py', '--agents', '2', '--seconds', '1',
                         '--agent-work', work, '--domain-id', str(next_domain_id()),
                         timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert f'agent work: {work}' in lines[0], lines
    agent = next(s for s in lines if s.strip().startswith('agent'))
    assert 'worst tick share' in agent and agent.count(', ') >= 3, lines   # two agents
    assert any(s.strip().startswith('sim') for s in lines), lines


def test_bench_discovery_runs_on_a_tiny_size():
    proc = run_benchmark('bench_discovery.py', '--runs', '1', '--domain-id',
                         str(next_domain_id()), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [s for s in proc.stdout.splitlines() if s.startswith('profile ')]
    assert [s.split(':')[0] for s in lines] == ['profile none', 'profile shm'], proc.stdout


def test_bench_governor_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_governor.py', '--repeats', '1',
                           '--scale', '0.01'], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cases = {line[:44].strip() for line in proc.stdout.splitlines() if 'N=' in line}
    assert {'kernel rows N=1', 'governor N=1', 'PSC N=100', 'RK4 N=9'} <= cases, proc.stdout


def test_bench_tick_runs_on_a_tiny_size():
    """Both layouts fly (the agents move once Fig. 13's goals come at 3 s) and every part
    of the tick is timed: the glue is what is left of a tick that took time."""
    proc = run_benchmark('bench_tick.py', '--seconds', '3.2', '--repeats', '1',
                         '--cold-mb', '1', '--domain-id', str(next_domain_id()), timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'caches cold (1 MB read before each tick)' in proc.stdout, proc.stdout
    runs = [s for s in proc.stdout.splitlines() if ' run 0 ' in s]
    assert [r.split()[3] for r in runs] == ['swarm:', 'agent:'], proc.stdout
    for row in runs:
        parts = dict(p.split() for p in row.split(': ', 1)[1].split(' (')[0].split(', '))
        assert float(parts['tick']) > float(parts['glue']) > 0, row
        assert float(parts['kernel']) > 0 and float(parts['publish']) > 0, row
        assert float(row.rsplit('up to ', 1)[1].split()[0]) > 0.01, row       # they flew
    assert any(s.startswith('agent this: median') and 'target 20' in s
               for s in proc.stdout.splitlines()), proc.stdout


def test_bench_sim_tick_runs_on_a_tiny_size():
    """Every part of sim_world's tick is timed, and the rest is what is left of it."""
    proc = run_benchmark('bench_sim_tick.py', '--ticks', '200', '--repeats', '1',
                         '--cold-mb', '1', '--domain-id', str(next_domain_id()), timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    row = next(s for s in proc.stdout.splitlines() if ' run 0: ' in s)
    parts = dict(p.split() for p in row.split(': ', 1)[1].split(', '))
    assert float(parts['tick']) > float(parts['intake']) > 0, row
    assert float(parts['tick']) > float(parts['rest']) > 0 and float(parts['publish']) > 0
    assert any(s.startswith('this: median') for s in proc.stdout.splitlines()), proc.stdout


def test_bench_summary_runs_on_a_tiny_size():
    proc = run_benchmark('bench_summary.py', '--seconds', '2', '--no-plots', timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    floor = next(s for s in lines if s.startswith('memory floor'))
    assert 'import numba' in floor and 'one compiled call' in floor, floor
    row = next(s for s in lines if 'repeat 0:' in s)
    assert 'collisions 0' in row and int(row.split(' instants')[0].rsplit()[-1]) > 100, row


def test_bench_peers_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_peers.py', '--repeats', '1',
                           '--agents', '3', '--seconds', '0.02', '--sizes', '2,9'], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in ('derg', 'nf', 'cbf_si', 'bvc', 'compiled exact projection', 'clarabel',
                 '9 rows'):
        assert f'  {name} ' in proc.stdout, proc.stdout


def test_bench_startup_runs_on_a_tiny_size():
    proc = run_benchmark('bench_startup.py', '--warm', '1', '--no-cold', '--ready', '1',
                         '--agent-id', '1', '--scenario', 'config/scenarios/fig8.yaml',
                         '--refusals', '1', '--param-list', '1', '--domain-id',
                         str(next_domain_id()))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.startswith('warm') for line in lines), proc.stdout
    ready = next(s for s in lines if s.startswith('derg_agent ready [s]:'))
    assert 0.0 < float(ready.split()[3].rstrip(';')) < 60.0, ready
    assert any(s.startswith('floor (numba') and 'derg_agent / floor =' in s for s in lines)
    refusals = [s for s in lines if s.startswith('refusal, ')]
    assert len(refusals) == 5, proc.stdout                 # each case exited 2 (else raised)
    assert any(s.startswith('the same from a fresh process') for s in lines), proc.stdout


def test_bench_campaign_compares_plants_on_a_tiny_size():
    plants = 'paper,drone_models:first_principles:cf2x_L250'
    proc = subprocess.run([sys.executable, 'benchmarks/bench_campaign.py', '--seconds', '0.02',
                           '--worlds', '2', '--repeats', '2', '--plants', plants,
                           '--plant-cells', '0,4'], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = [s.split() for s in proc.stdout.splitlines()[1:]]
    assert [r[1] for r in rows] == plants.split(','), proc.stdout
    assert rows[0][3] == '1.00' and len(rows[1]) == 6, proc.stdout     # 2 repeats each


def test_bench_campaign_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_campaign.py', '--seconds', '0.02',
                           '--worlds', '2', '--repeats', '1', '--sims', '2'], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert any(s.startswith('baseline M=1 N=1:') for s in lines), proc.stdout
    assert sum(' 2x' in s for s in lines) == 14, proc.stdout           # 7 cells x 1a, 2a
    assert any(s.startswith('full campaign') and 'target 15 min' in s for s in lines)


def test_bench_graph_runs_on_a_tiny_size():
    """One 3-agent grid run of the sweep, kept, with its figures printed and as JSON."""
    import json
    domain = next_domain_id()
    proc = subprocess.run([sys.executable, 'benchmarks/bench_graph.py', '--duration', '3',
                           '--layouts', 'single', '--sweep', '3', '--domain-id', str(domain)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    row = next(s for s in proc.stdout.splitlines() if 'grid3' in s and 'agent ticks' in s)
    assert 'single N= 3' in row and ('meets targets' in row or 'misses targets' in row), row
    figures = json.loads(proc.stdout[proc.stdout.index('['):])
    assert figures[0]['agents'] == 3 and 0.0 < figures[0]['agent_tick_share_min'] <= 1.0


def test_bench_faults_runs_on_a_tiny_size():
    proc = subprocess.run([sys.executable, 'benchmarks/bench_faults.py', '--worlds', '1',
                           '--horizon', '0.2', '--cells', '5,5', '--faults', 'none,wind_0.2',
                           '--sims', '4', '--profile'], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert sum(' s for 1 runs ' in s for s in lines) == 4, proc.stdout      # 2 settings x 2
    assert any(s.startswith('whole table:') and 'target 30 min' in s for s in lines)
    flown = next(s for s in lines if s.startswith('agent-steps flown:'))
    assert int(flown.split()[2].replace(',', '')) > 0, flown
    # the profile is printed: pstats' table, with the project's own functions in it (which
    # ones lead depends on the size: at this one the wind bound's one-off step response does)
    profile = proc.stdout.partition('Ordered by: internal time')[2]
    assert 'derg_ros/' in profile and 'ncalls' in profile, proc.stdout


def test_bench_dask_runs_on_a_tiny_size(tmp_path):
    """Dask against the pool of db1a4e4 in a worktree, on 4 runs of one small cell."""
    have = subprocess.run(['git', 'cat-file', '-e', 'db1a4e4^{commit}'], cwd=ROOT,
                          capture_output=True)
    if have.returncode != 0:
        pytest.skip('the baseline commit db1a4e4 is not in this clone (shallow?)')
    proc = subprocess.run([sys.executable, 'benchmarks/bench_dask.py', '--sims', '1',
                           '--cells', '0,4', '--horizon', '0.5', '--jobs', '1',
                           '--baseline', 'db1a4e4', '--out',
                           str(tmp_path / 'bench.json')], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert any('verdicts (I, C, D) equal in 4 of 4' in s for s in lines), proc.stdout
    assert any(s.startswith('median: pool') and 'dask / pool =' in s for s in lines)
    figures = json.loads((tmp_path / 'bench.json').read_text())     # the record agrees
    assert figures['runs'] == 4 == figures['verdicts_equal']
    assert len(figures['wall_s']['pool']) == 1 == len(figures['wall_s']['dask'])
    assert figures['ratio'] == figures['median_s']['dask'] / figures['median_s']['pool']
    assert figures['baseline_commit'].startswith('db1a4e4')


def test_bench_dask_per_cell_resumes_only_what_it_lacks(tmp_path):
    """--per-cell times each cell in both engines (this checkout on Dask and on the process
    pool, whose verdicts must be the same); --resume keeps the cells already timed, times
    the rest, and refuses a record written with other arguments."""
    out = tmp_path / 'bench.json'
    cmd = [sys.executable, 'benchmarks/bench_dask.py', '--sims', '1', '--cells', '0,1;0,4',
           '--horizon', '0.5', '--jobs', '1', '--per-cell', '--out', str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads(out.read_text())
    units = figures['units']
    assert sorted(units) == ['0:0,1', '0:0,4'] and figures['runs'] == 8
    assert figures['verdicts_equal'] == 8
    assert figures['baseline_commit'] == figures['candidate']['git_commit']
    assert [units[k]['first'] for k in ('0:0,1', '0:0,4')] == ['pool', 'dask']
    for name in ('pool', 'dask'):                                   # totals are the sums
        assert figures['wall_s'][name] == [units['0:0,1'][name] + units['0:0,4'][name]]
    kept = units['0:0,1']
    del figures['units']['0:0,4']                                   # as if cut off there
    out.write_text(json.dumps(figures))
    proc = subprocess.run(cmd + ['--resume'], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'cells 0,1: timed before, kept' in proc.stdout
    assert 'cells 0,4: pool' in proc.stdout and 'cells 0,4: dask' in proc.stdout
    again = json.loads(out.read_text())
    assert again['units']['0:0,1'] == kept and again['units']['0:0,4']['runs'] == 4
    assert len(again['sittings']) == 2 and again['verdicts_equal'] == 8
    def worktrees() -> str:
        return subprocess.run(['git', 'worktree', 'list'], cwd=ROOT, capture_output=True,
                              text=True).stdout

    before = worktrees()
    other = [a if a != '0.5' else '0.4' for a in cmd]               # another horizon
    proc = subprocess.run(other + ['--resume'], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode != 0 and 'not resuming into it' in proc.stdout + proc.stderr
    assert json.loads(out.read_text()) == again                     # left as it was
    assert worktrees() == before                                    # its worktree went


def test_pool_campaign_runs_the_campaign_on_a_process_pool(tmp_path):
    """bench_dask's baseline: derg_campaign with the process pool for its engine, not Dask."""
    proc = subprocess.run([sys.executable, 'benchmarks/pool_campaign.py', '--sims', '1',
                           '--cells', '0,1', '--horizon', '0.2', '--jobs', '1', '--out',
                           str(tmp_path / 'c')], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert '1 batches on a process pool of 1 workers' in out and 'Dask' not in out, out
    assert len(json.loads((tmp_path / 'c' / 'table2.json').read_text())) > 0


def test_bench_graph_floor_with_every_stream_of_the_graph_runs_on_a_tiny_size():
    """``--topics graph``: the radio-like process runs and is reported beside the others."""
    proc = run_benchmark('bench_graph_floor.py', '--agents', '2', '--seconds', '1',
                         '--topics', 'graph', '--domain-id', str(next_domain_id()),
                         timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert 'topics: graph' in lines[0], lines
    for role in ('sim', 'recorder', 'radio', 'agent'):
        assert any(s.strip().startswith(role) for s in lines), (role, lines)


def test_bench_crazyflies_runs_on_a_tiny_size(tmp_path):
    text = (ROOT / 'config' / 'crazyflies' / 'virtual_fig13.yaml').read_text()
    for i in range(3, 10):                    # two drones: cf1 and cf2
        text = text.replace(f'  cf{i}:\n    enabled: true', f'  cf{i}:\n    enabled: false')
    swarm = tmp_path / 'two.yaml'
    swarm.write_text(text)
    proc = run_benchmark('bench_crazyflies.py', '--swarm', str(swarm), '--duration', '3',
                         '--out', str(tmp_path / 'runs'))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '"collision": false' in proc.stdout and 'setpoint_rate_min_hz: median' in proc.stdout
    assert float(proc.stdout.split('fleet_cores: median ')[1].split()[0]) > 0, proc.stdout


def test_bench_direct_tick_runs_on_a_tiny_size():
    """Both paths tick; every tick of the direct path was fused and its p^v heard."""
    proc = run_benchmark('bench_direct_tick.py', '--ticks', '60', '--repeats', '1',
                         '--domain-id', str(next_domain_id()), timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = next(s for s in proc.stdout.splitlines() if s.startswith('  run 0:'))
    numbers = [float(w) for w in run.replace('|', ' ').split() if w.replace('.', '').isdigit()]
    assert all(x > 0 for x in numbers[:4]), run
    assert 'direct ticks fused 60,' in run, run
    assert int(run.rsplit('heard ', 1)[1]) >= 50, run
    assert any(s.startswith('median: rclpy calls') for s in proc.stdout.splitlines())
