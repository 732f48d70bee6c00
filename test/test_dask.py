"""derg_campaign on Dask: a real ``dask scheduler`` and ``dask worker`` processes on
loopback, and the embedded LocalCluster. Killing a worker, the scheduler or the client
mid-campaign loses no finished run, and the rows equal the single-machine run of the same
seeds, run for run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT  # noqa: I001

from derg_ros.campaign.engine import run_batches
from derg_ros.campaign.paper import SETTINGS, CampaignParams
from derg_ros.campaign.runner import run_settings_chunk
from derg_ros.campaign.store import load_finished, runs_file

pytestmark = pytest.mark.slow

CELLS = ((2, 3), (3, 4), (2, 5), (4, 4), (3, 3), (5, 5), (4, 6), (6, 4))
SIMS, HORIZON = 3, 4.0
ARGS = ['--sims', str(SIMS), '--horizon', str(HORIZON), '--no-progress',
        '--cells', ';'.join(f'{o},{a}' for o, a in CELLS)]
DASK = str(Path(sys.executable).with_name('dask'))


@pytest.fixture(scope='module')
def single_machine() -> dict:
    """The rows of every setting and cell, simulated in this process: {(setting, cell):
    {seed: row}}."""
    params = CampaignParams(horizon=HORIZON)
    rows = {}
    for cell in CELLS:
        result = run_settings_chunk(cell, {s: list(range(SIMS)) for s in SETTINGS}, params)
        for setting, part in result.items():
            rows[setting, cell] = {row['seed']: row for row in part}
    return rows


def stored(out: Path) -> dict:
    return {(s, c): load_finished(runs_file(out, s, c)) for s in SETTINGS for c in CELLS}


def finished(out: Path) -> int:
    return sum(len(v) for v in stored(out).values())


def spawn(args: list[str], log: Path) -> subprocess.Popen:
    """A process in a session of its own (killed with its children by its group)."""
    return subprocess.Popen(args, cwd=ROOT, stdout=log.open('w'), stderr=subprocess.STDOUT,
                            start_new_session=True, env=dict(os.environ))


def kill_group(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f'timed out waiting for {what}')
        time.sleep(0.05)


class Cluster:
    """A ``dask scheduler`` on 127.0.0.1 and ``dask worker`` processes of one thread."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.procs = tmp, []
        self.file = tmp / f'scheduler_{len(list(tmp.glob("scheduler_*.json")))}.json'
        self.scheduler = spawn([DASK, 'scheduler', '--host', '127.0.0.1', '--port', '0',
                                '--no-dashboard', '--scheduler-file', str(self.file)],
                               tmp / f'{self.file.stem}.log')
        self.procs.append(self.scheduler)
        wait_for(self.file.exists, 60, 'the scheduler file')
        wait_for(lambda: 'address' in self.file.read_text(), 10, 'its address')
        self.address = json.loads(self.file.read_text())['address']

    def worker(self, name: str) -> subprocess.Popen:
        proc = spawn([DASK, 'worker', '--scheduler-file', str(self.file), '--nworkers', '1',
                      '--nthreads', '1', '--no-dashboard', '--name', name],
                     self.tmp / f'{name}.log')
        self.procs.append(proc)
        return proc

    def workers_ready(self, count: int) -> None:
        from distributed import Client
        with Client(self.address, timeout='30s') as client:
            client.wait_for_workers(count, timeout=120)

    def busy(self, name: str) -> bool:
        """Whether the worker ``name`` is running a batch now."""
        from distributed import Client
        with Client(self.address, timeout='30s') as client:
            names = {a: w['name'] for a, w in client.scheduler_info()['workers'].items()}
            return any(names.get(a) == name and keys
                       for a, keys in client.processing().items())

    def close(self) -> None:
        for proc in self.procs:
            kill_group(proc)


def campaign(out: Path, *extra: str, log: str = 'c.log') -> subprocess.Popen:
    out.mkdir(parents=True, exist_ok=True)
    return spawn([sys.executable, '-m', 'derg_ros.campaign', *ARGS, '--out', str(out),
                  *extra], out.parent / log)


def test_a_killed_worker_and_a_killed_scheduler_lose_no_run_and_change_none(
        tmp_path, single_machine):
    """A campaign through ``--scheduler`` on two workers. One worker is killed (with its
    nanny) once the first batches are stored: the other finishes its batches. Then the
    scheduler is killed: the client says so and exits 3, keeping every stored run. A new
    scheduler and worker resume it, and every row equals the single-machine run's."""
    out = tmp_path / 'c'
    cluster = Cluster(tmp_path)
    try:
        doomed = cluster.worker('w1')
        cluster.worker('w2')
        cluster.workers_ready(2)
        run = campaign(out, '--scheduler', cluster.address)
        wait_for(lambda: finished(out) > 0, 300, 'the first stored runs')
        wait_for(lambda: cluster.busy('w1'), 60, 'a batch on w1')
        before = finished(out)
        assert before < len(SETTINGS) * len(CELLS) * SIMS, 'finished before the kill'
        kill_group(doomed)                          # mid-batch: w2 runs it again
        wait_for(lambda: finished(out) > before or run.poll() is not None, 300,
                 'a batch after the worker was killed')
        assert run.poll() is None, 'the campaign ended before the scheduler was killed'
        log = tmp_path / 'scheduler_0.log'          # a loaded scheduler notices late
        wait_for(lambda: 'Remove worker' in log.read_text(), 120, 'the scheduler removing w1')
        kill_group(cluster.scheduler)               # while w2 runs the rest
        kept = stored(out)
        assert run.wait(timeout=120) == 3
        text = (tmp_path / 'c.log').read_text()
        assert 'the Dask scheduler went away' in text, text
        assert 'the same command resumes' in text, text
        assert sum(len(v) for v in kept.values()) < len(SETTINGS) * len(CELLS) * SIMS
        sched_log = (tmp_path / 'scheduler_0.log').read_text()
        assert 'Remove worker' in sched_log and 'w1' in sched_log, sched_log
        for key, rows in kept.items():             # nothing stored was lost
            assert stored(out)[key].keys() >= rows.keys()
        cluster.close()
        cluster = Cluster(tmp_path)                 # a new scheduler and worker resume it
        cluster.worker('w3')
        cluster.workers_ready(1)
        resume = campaign(out, '--scheduler', cluster.address, log='resume.log')
        assert resume.wait(timeout=600) == 0, (tmp_path / 'resume.log').read_text()
    finally:
        cluster.close()
    assert stored(out) == single_machine
    sessions = json.loads((out / 'params.json').read_text())['sessions']
    assert [s['scheduler'] for s in sessions][-1] == cluster.address


def test_the_embedded_local_cluster_gives_the_same_rows_and_resumes_after_a_kill(
        tmp_path, single_machine):
    """Without ``--scheduler`` the campaign runs on a LocalCluster of ``--jobs`` workers.
    The client (and so its cluster) is killed once runs are stored; the same command
    resumes it, and the rows equal the single-machine run's."""
    out = tmp_path / 'l'
    run = campaign(out, '--jobs', '2', log='l.log')
    try:
        wait_for(lambda: finished(out) > 0 or run.poll() is not None, 300, 'stored runs')
        kept = stored(out)
    finally:
        kill_group(run)
    assert sum(len(v) for v in kept.values()) < len(SETTINGS) * len(CELLS) * SIMS
    resume = campaign(out, '--jobs', '2', log='resume.log')
    assert resume.wait(timeout=600) == 0, (tmp_path / 'resume.log').read_text()
    assert stored(out) == single_machine
    for key, rows in kept.items():
        assert {s: stored(out)[key][s] for s in rows} == rows


def _fails_on_odd(k: int) -> int:
    if k % 2:
        raise ValueError(f'batch {k} fails')
    return k


def test_a_failing_batch_is_reported_and_the_others_still_finish():
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # workers lack test/
    got = []
    failures = run_batches(_fails_on_odd, [(k,) for k in range(5)], scheduler=None, jobs=1,
                           on_result=lambda batch, result: got.append(result))
    assert sorted(got) == [0, 2, 4]
    assert sorted(b for b, _ in failures.failed) == [(1,), (3,)]
    assert all('fails' in error for _, error in failures.failed)


def test_the_local_cluster_hands_each_worker_one_batch_at_a_time():
    """worker-saturation 1.0: a second batch waits at the scheduler, not behind a long one
    on a worker that another worker could have taken it from (Dask / pool 1.27 -> 1.06)."""
    from derg_ros.campaign.engine import open_cluster
    client, cluster = open_cluster(scheduler=None, jobs=1)
    try:
        assert client.run_on_scheduler(
            lambda dask_scheduler: dask_scheduler.WORKER_SATURATION) == 1.0
    finally:
        client.close()
        cluster.close()


@pytest.mark.parametrize('dashboard', [None, '127.0.0.1:0'])
def test_the_local_cluster_profiles_its_workers_only_for_a_dashboard(dashboard):
    """Without --dashboard the workers run without distributed's 100 Hz stack sampler
    (about 2 % of their CPU); with one, its Profile page has samples to show."""
    import dask

    from derg_ros.campaign.engine import open_cluster
    client, cluster = open_cluster(scheduler=None, jobs=1, dashboard=dashboard)
    try:
        got = client.run(lambda: dask.config.get('distributed.worker.profile.enabled'))
        assert list(got.values()) == [dashboard is not None]
    finally:
        client.close()
        cluster.close()
