"""Where a campaign's batches run: tasks on a Dask distributed cluster.

``derg_campaign`` and ``derg_faults`` cut their runs into batches (one call of the batched
simulator each) and hand them to :func:`run_batches`. It submits every batch as a task to
a ``dask.distributed`` scheduler, either one at ``--scheduler ADDRESS`` (a cluster of
``dask worker`` processes on any number of hosts) or, without an address, an embedded
``LocalCluster`` of ``--jobs`` single-threaded worker processes on this machine. Each
batch's rows come back to the client as soon as it finishes, and the caller appends them to
its JSONL store, so a killed client, scheduler or worker loses no finished run:

- a worker that dies takes its running batches with it; the scheduler runs them again on
  another worker (``distributed.scheduler.allowed-failures`` times, then the batch fails
  and the rest of the campaign goes on);
- a client or scheduler that dies stops the campaign; the rows finished until then are in
  the store, and the same command resumes it.

Dask was chosen over Ray for a batch of pure Python functions on CPUs: a scheduler and its
workers are two commands (``dask scheduler``, ``dask worker ADDRESS``) of one pip-installed
package with no daemon or object store to manage, the client API is
``concurrent.futures``' (submit, as_completed), tasks that a dead worker held are rerun by
the scheduler, and the same code runs on one machine through ``LocalCluster``.

Every worker must run the same code as the client: a task returns the worker's
:func:`~derg_ros.config.provenance.code_fingerprint` with its rows, and rows of other code are
refused (:class:`WorkerCodeMismatchError`).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from derg_ros.config.provenance import code_fingerprint

WORKER_SATURATION = 1.0
"""``distributed.scheduler.worker-saturation`` of the local cluster: tasks handed to a
worker per thread at once. Start an external scheduler with
``DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0`` for the same."""


class WorkerCodeMismatchError(RuntimeError):
    """A worker runs other code than the client (another commit or edited sources)."""


class SchedulerLostError(RuntimeError):
    """The client lost its scheduler mid-campaign (the finished rows are stored)."""


@dataclass
class BatchFailures:
    """Batches that failed on every try (an exception in the batch, or workers that kept
    dying under it): (the batch, what went wrong)."""

    failed: list[tuple[Any, str]] = field(default_factory=list)


def _run_batch(fn: Callable[..., Any], args: tuple) -> tuple[str, Any]:
    """On a worker: ``fn(*args)`` and the code fingerprint of the worker."""
    return code_fingerprint(), fn(*args)


def open_cluster(*, scheduler: str | None, jobs: int, dashboard: str | None = None):
    """A ``distributed.Client`` of the scheduler at ``scheduler``, or of a new
    ``LocalCluster`` with ``jobs`` worker processes of one thread each (``dashboard``: its
    dashboard's address, e.g. ``':8787'``; None: no dashboard, and no worker profiler).
    Returns (client, cluster), cluster None for an external scheduler."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout='30s'), None
        except OSError as exc:
            raise SchedulerLostError(f'no Dask scheduler answered at {scheduler}: {exc}') from None
    import dask

    # one batch at a time on each worker, the rest queued at the scheduler in priority
    # order (distributed's default 1.1 rounds up to 2 a worker: with a few long batches, a
    # worker could end idle while another still had one waiting)
    # distributed's statistical profiler samples each worker's stacks 100 times a second
    # for the dashboard's Profile page: about 2 % of the workers' CPU in our batches
    # (docs/scaling_out.md), so it runs only when a dashboard is asked for
    with dask.config.set({'distributed.scheduler.worker-saturation': WORKER_SATURATION,
                          'distributed.worker.profile.enabled': dashboard is not None}):
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=dashboard, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_batches(fn: Callable[..., Any], batches: Sequence[tuple], *, scheduler: str | None,
                jobs: int, on_result: Callable[[tuple, Any], None],
                dashboard: str | None = None,
                on_start: Callable[[str], None] | None = None) -> BatchFailures:
    """Run ``fn(*batch)`` for every batch on a Dask cluster (:func:`open_cluster`) and
    call ``on_result(batch, result)`` in the client as each one finishes, in the order
    they finish. The batches are prioritised in the order given. ``on_start`` gets a line
    that says where they run. Returns the batches that failed; raises
    :class:`SchedulerLostError` when the scheduler goes away and :class:`WorkerCodeMismatchError`
    when a worker runs other code."""
    from distributed import as_completed

    own = code_fingerprint()
    failures = BatchFailures()
    # a lost scheduler is reported once, by SchedulerLostError, not by the client's own
    # traceback of its reconnection attempts
    logging.getLogger('distributed.client').setLevel(logging.CRITICAL)
    client, cluster = open_cluster(scheduler=scheduler, jobs=jobs, dashboard=dashboard)
    try:
        if on_start is not None:
            workers = len(client.scheduler_info(n_workers=-1)['workers'])
            where = (f'Dask scheduler {scheduler}' if cluster is None
                     else f'a local Dask cluster of {jobs} worker processes')
            board = f'; dashboard {client.dashboard_link}' if dashboard else ''
            on_start(f'{len(batches)} batches on {where} ({workers} workers now){board}')
        token = uuid.uuid4().hex[:8]
        futures = {client.submit(_run_batch, fn, batch, pure=False,
                                 key=f'{fn.__name__}-{token}-{k}',
                                 priority=len(batches) - k): batch
                   for k, batch in enumerate(batches)}
        for future in as_completed(futures):
            batch = futures.pop(future)
            if future.status == 'error':
                failures.failed.append((batch, repr(future.exception())))
                future.release()
                continue
            try:
                theirs, result = future.result()
            except Exception as exc:            # cancelled: the scheduler went away
                raise SchedulerLostError(f'the Dask scheduler went away ({exc!r})') from None
            future.release()        # the result is the client's now: the worker drops it
            if theirs != own:
                raise WorkerCodeMismatchError(
                    f'a worker runs other code (fingerprint {theirs[:12]}, this client '
                    f'{own[:12]}): start the workers from the same commit and environment')
            on_result(batch, result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return failures


def run_campaign_batches(fn: Callable[..., Any], batches: Sequence[tuple], *, total: int,
                         desc: str, progress: bool, store: Callable[[tuple, Any], int],
                         scheduler: str | None, jobs: int, dashboard: str | None
                         ) -> tuple[BatchFailures, float]:
    """:func:`run_batches` behind the campaigns' tqdm bar of ``total`` runs: ``store``
    keeps one batch's result and returns its number of runs. Returns the failures and the
    wall time [s]."""
    from tqdm import tqdm

    start = time.perf_counter()
    bar = tqdm(total=total, unit='run', disable=not progress, desc=desc)
    failures = BatchFailures()
    if batches:
        failures = run_batches(fn, batches, scheduler=scheduler, jobs=jobs,
                               on_result=lambda b, r: bar.update(store(b, r)),
                               dashboard=dashboard, on_start=bar.write if progress else None)
    bar.close()
    return failures, time.perf_counter() - start


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--dashboard``, shared by ``derg_campaign`` and ``derg_faults``."""
    parser.add_argument('--scheduler', metavar='ADDRESS', default=None,
                        help='run the batches on the Dask scheduler at ADDRESS (e.g. '
                             'tcp://10.0.0.1:8786) and its workers, instead of a local '
                             'cluster of --jobs workers')
    parser.add_argument('--dashboard', metavar='ADDRESS', nargs='?', const=':8787',
                        default=None,
                        help="serve the local cluster's Dask dashboard at ADDRESS (default "
                             "':8787'; an external scheduler serves its own) and print its "
                             "link")


def campaign_stopped(prog: str, exc: Exception) -> int:
    """The message and exit status (3) of a campaign the cluster stopped."""
    print(f'{prog}: {exc}; the finished runs are stored, and the same command resumes '
          'the campaign', file=sys.stderr)
    return 3


def report_failed_batches(prog: str, failed: list[dict]) -> int:
    """Say which batches failed on every try (exit status 1), or nothing (0)."""
    for batch in failed:
        print(f'{prog}: a batch failed: {batch}', file=sys.stderr)
    if failed:
        print(f'{prog}: {len(failed)} batches failed; their runs are not stored, and the '
              'same command runs them again', file=sys.stderr)
    return 1 if failed else 0
