"""Bounded buffers for reading a long log in one pass: a decoded stream thinned to one row a
period (:class:`Series`), a topic's arrival gaps in a histogram (:class:`Gaps`), a topic's
messages batched for decoding (:class:`TopicBatches`), the skipped messages' counts, and
giving the heap's free pages back."""

from __future__ import annotations

import ctypes
import ctypes.util

import numpy as np

BATCH = 1024
"""Messages of one topic decoded at once."""


class SkipCounter(dict):
    """Messages of the log that were skipped, per '<stream>: <cause>'."""

    def skip(self, stream: str, cause: str) -> None:
        """Count one skipped message."""
        key = f'{stream}: {cause}'
        self[key] = self.get(key, 0) + 1


SERIES_PIECES = 32
"""Batches a :class:`Series` keeps apart before it joins them into one array."""


class Series:
    """Bounded accumulation of one decoded stream: stamps (K,) and rows (K, D), at most
    one row a ``period`` bucket (the first or the last of each, ``keep``)."""

    def __init__(self, width: int, period: float, keep: str) -> None:
        self.width, self.period, self.keep = width, period, keep
        self.stamps: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.last_bucket = -np.inf

    def add(self, stamps: np.ndarray, rows: np.ndarray) -> None:
        """Rows in arrival order; thinned to one a bucket where ``period`` > 0."""
        if not len(stamps):
            return
        if self.period > 0:
            bucket = np.floor(stamps / self.period)
            if self.keep == 'first':
                new = np.concatenate([[bucket[0] != self.last_bucket], bucket[1:] != bucket[:-1]])
            else:                      # the last of each bucket seen in this batch
                new = np.concatenate([bucket[1:] != bucket[:-1], [True]])
            self.last_bucket = bucket[-1]
            stamps, rows = stamps[new], rows[new]
        self.stamps.append(stamps)
        self.rows.append(rows)
        if len(self.stamps) >= SERIES_PIECES:          # few large arrays, not many small
            self.arrays()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (K,), rows (K, D)), in arrival order; the series keeps them as one
        array each from then on (no second copy)."""
        if not self.stamps:
            return np.zeros(0), np.zeros((0, self.width))
        if len(self.stamps) > 1:
            self.stamps = [np.concatenate(self.stamps)]
            self.rows = [np.concatenate(self.rows).reshape(-1, self.width)]
        return self.stamps[0], self.rows[0].reshape(-1, self.width)


class Gaps:
    """Arrival figures of one topic in bounded memory: count, span, and the gaps between
    arrivals in a histogram of log-spaced bins (1 % wide, 1 us to 1000 s)."""

    EDGES = np.logspace(-6, 3, 9 * 230 + 1)

    def __init__(self) -> None:
        self.count = 0
        self.first = self.last = None
        self.histogram = np.zeros(len(self.EDGES) + 1, dtype=np.int64)
        self.largest = 0.0

    def add_values(self, values: np.ndarray) -> None:
        """Count values [s] (gaps, or ages) into the histogram."""
        if len(values):
            self.largest = max(self.largest, float(values.max()))
            self.histogram += np.bincount(np.searchsorted(self.EDGES, values),
                                          minlength=len(self.histogram))

    def add_arrivals(self, log_times_ns: np.ndarray) -> None:
        """Arrival times [ns] of the next messages, in order."""
        t = np.sort(log_times_ns)
        if self.last is None:
            self.first = int(t[0])
        else:
            t = np.concatenate([[self.last], t])
        self.count += len(log_times_ns)
        self.last = int(t[-1])
        self.add_values(np.diff(t) * 1e-9)

    def quantile(self, q: float) -> float:
        """The value [s] below which a share q of those counted lie (a bin's upper edge)."""
        total = self.histogram.sum()
        if not total:
            return 0.0
        j = int(np.searchsorted(np.cumsum(self.histogram), q * total))
        return float(min(self.EDGES[min(j, len(self.EDGES) - 1)], self.largest))

    def figures(self) -> dict[str, float]:
        """Messages, rate [Hz] over the topic's own span, and the p50 / p99 / max gap
        between arrivals [ms] (graph.json's ``arrival``)."""
        span = (self.last - self.first) * 1e-9 if self.count > 1 else 0.0
        return {'messages': self.count,
                'rate_hz': (self.count - 1) / span if span > 0 else 0.0,
                'gap_p50_ms': self.quantile(0.5) * 1e3, 'gap_p99_ms': self.quantile(0.99) * 1e3,
                'gap_max_ms': self.largest * 1e3}


TRIM_EVERY = 64
"""Chunks of the log read between two :func:`return_free_memory` calls."""


def return_free_memory() -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    elsewhere). The batches' many short-lived payloads and arrays leave the heap
    fragmented: on a 600 s Fig. 13 log the process held 120 MB more than it used
    (benchmarks/bench_summary.py)."""
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            _MALLOC_TRIM = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6').malloc_trim
        except (OSError, AttributeError):          # not glibc: nothing to give back
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM = None


class TopicBatches:
    """One topic's messages waiting for their batch: arrival times [ns] (counted into
    :class:`Gaps`) and, where the topic is decoded, the payloads, handed to ``flush(receive
    times [s], payloads)`` once :data:`BATCH` messages (or more: a chunk's) wait."""

    def __init__(self, flush=None) -> None:
        self.times: list[int] = []
        self.data: list[bytes] = []
        self.gaps = Gaps()
        self.flush_to = flush

    def extend(self, log_times_ns: list[int], datas: list[bytes]) -> None:
        """The next messages of the topic, in arrival order."""
        self.times.extend(log_times_ns)
        if self.flush_to is not None:
            self.data.extend(datas)
        if len(self.times) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.times:
            return
        times = np.array(self.times, dtype=np.int64)
        self.gaps.add_arrivals(times)
        if self.flush_to is not None:
            self.flush_to(times * 1e-9, self.data)
        self.times, self.data = [], []
