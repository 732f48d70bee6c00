"""derg_campaign on a ``concurrent.futures`` process pool instead of Dask: the baseline of
benchmarks/bench_dask.py with ``--baseline pool``.

Run: .venv/bin/python benchmarks/pool_campaign.py [derg_campaign's arguments]

The campaign is this checkout's, kernel, batches and store alike; only
:func:`derg_ros.campaign.engine.run_batches` is replaced, by the engine the campaign had
before Dask (commit db1a4e4): ``ProcessPoolExecutor(max_workers=jobs)`` of forked workers,
every batch submitted at once in the campaign's order, the rows stored as each batch
finishes. So ``bench_dask.py --baseline pool`` times the two engines on the same code,
where a baseline commit would time an older kernel too. Not a product path: no
``--scheduler``, no worker failures handled, no code fingerprints.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from derg_ros.campaign import engine  # noqa: E402  (this checkout's, not the venv's)


def pool_run_batches(fn: Callable[..., Any], batches: Sequence[tuple], *,
                     scheduler: str | None, jobs: int,
                     on_result: Callable[[tuple, Any], None], dashboard: str | None = None,
                     on_start: Callable[[str], None] | None = None) -> engine.BatchFailures:
    """:func:`engine.run_batches`' contract on a process pool of ``jobs`` workers."""
    if scheduler is not None:
        raise SystemExit('pool_campaign.py: the process pool has no --scheduler')
    if on_start is not None:
        on_start(f'{len(batches)} batches on a process pool of {jobs} workers')
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(fn, *batch): batch for batch in batches}
        for future in as_completed(futures):
            on_result(futures.pop(future), future.result())
    return engine.BatchFailures()


if __name__ == '__main__':
    engine.run_batches = pool_run_batches
    from derg_ros.campaign.cli import main

    sys.argv[0] = 'derg_campaign'
    sys.exit(main())
