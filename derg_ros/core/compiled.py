"""How the core's equations are compiled: one numba decorator and the flattening of
leading axes.

Every equation of the core is written once, as a ``@kernel`` function on one agent (scalars
and short vectors; no broadcasting). The public functions of :mod:`derg_ros.core.model`,
:mod:`derg_ros.core.control`, :mod:`derg_ros.core.safety_margin`,
:mod:`derg_ros.core.world` (the clearances), :mod:`derg_ros.core.navigation`,
:mod:`derg_ros.core.governor`, :mod:`derg_ros.radio.channel` (the offline delivery),
:mod:`derg_ros.radio.receiver` (the receiver's rules) and
:mod:`derg_ros.sim.simulator` (the pair distances) take arrays with any leading axes (agents,
worlds), flatten them to rows with :func:`rows`, loop over the rows in compiled code and
give the result back in the caller's shape. :mod:`derg_ros.sim.closed_loop` sequences the same
kernels into one compiled call per simulator step. A rule that numpy callers and compiled
loops both apply to scalars is one :func:`elementwise` ufunc.

Compiled code is cached on disk (``cache=True``): next to the sources, or, when the
package folder is read-only (a colcon install owned by root), in numba's per-user cache
folder (``~/.cache/numba``, or ``NUMBA_CACHE_DIR`` when set). The cache beside the sources is
dropped whole when any source changed (:func:`derg_ros.drop_stale_numba_caches`): numba
itself checks only the file that defines each function.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numba.core.dispatcher import Dispatcher

IN_MEMORY_WARNING = ('derg_ros: numba cannot cache compiled code here (no writable '
                     '__pycache__ beside the sources and no writable NUMBA_CACHE_DIR or '
                     '~/.cache/numba): every process compiles its kernels in memory at '
                     'start-up')
"""Printed once a process when no cache folder can be written (a read-only install)."""
_in_memory: list[bool] = []


def _cached(decorate: Callable[..., Any], **options: Any) -> Callable[[Any], Any]:
    """``decorate(cache=True, **options)``, or, where numba finds no folder to cache in
    (it raises when the function is decorated), the same without the cache, said once on
    stderr: a read-only install still runs, compiling in memory."""
    def wrap(f: Any) -> Any:
        try:
            return decorate(cache=True, **options)(f)
        except RuntimeError as exc:
            if 'cannot cache' not in str(exc):
                raise
            if not _in_memory:
                _in_memory.append(True)
                print(IN_MEMORY_WARNING, file=sys.stderr)
            return decorate(cache=False, **options)(f)
    return wrap


kernel = _cached(numba.njit, error_model='numpy')
"""The decorator of every compiled function: nopython, cached, numpy's float semantics
(a division by zero gives inf or nan as in the numpy code, never an exception)."""

loop_kernel = _cached(numba.njit, error_model='numpy', nogil=True)
""":data:`kernel` that releases the GIL while it runs: a compiled loop that sleeps (derg_agent's
tick loop), during which the node's other threads run Python."""

inline_kernel = _cached(numba.njit, error_model='numpy', inline='always')
""":data:`kernel`, inlined into its compiled callers by numba (no call and no reference
counting of the arrays it is handed: the steps a fused tick is made of)."""


def elementwise(*signatures: str):
    """The decorator of a scalar rule that serves arrays too: compiled as a numpy ufunc
    (numpy's broadcasting over any shapes) that compiled code calls on scalars, so that one
    definition serves the numpy callers and the compiled loops. ``signatures`` as numba
    writes them (``'float64(float64, float64)'``)."""
    return _cached(lambda **options: numba.vectorize(list(signatures), **options))


PACKAGES = ('derg_ros', 'derg_msgs_py')
"""The packages whose compiled functions :func:`compiled_signatures` counts."""


def compiled_signatures() -> dict[str, int]:
    """How many type signatures each compiled function of the loaded :data:`PACKAGES`
    modules holds now ('module.function' -> count). A count that grows between two calls
    is a compilation (or a load from numba's cache) in between: what a node's tick must
    never do once the node is ready."""
    out, seen = {}, set()
    for name, module in sorted(sys.modules.items()):
        if module is None or name.split('.')[0] not in PACKAGES:
            continue
        for attr, obj in list(vars(module).items()):
            if isinstance(obj, Dispatcher) and id(obj) not in seen:
                seen.add(id(obj))
                out[f'{name}.{attr}'] = len(obj.overloads)
    return out


def uncached_functions() -> int:
    """How many compiled functions of the loaded :data:`PACKAGES` modules have no copy in
    numba's cache for their current source (a first start, an edited source or a new
    install): each will be compiled at its first call, about
    :data:`COMPILE_SECONDS_EACH`. Reads numba's cache index (``FunctionCache``); 0 where
    that cannot be read."""
    missing, seen = 0, set()
    for name, module in list(sys.modules.items()):
        if module is None or name.split('.')[0] not in PACKAGES:
            continue
        for obj in list(vars(module).values()):
            if isinstance(obj, Dispatcher) and id(obj) not in seen:
                seen.add(id(obj))
                try:
                    index = obj._cache._cache_file._load_index()   # noqa: SLF001
                except (AttributeError, OSError):   # no cache (in memory) or unreadable
                    continue
                missing += not index
    return missing


COMPILE_SECONDS_EACH = 0.25
"""[s] What numba takes to compile one of the core's functions on this project's 2-core
machine (derg_agent's first start: 74 functions in 18.7 s); for the start-up message."""


def lead_of(*arrays: np.ndarray, widths: tuple[int, ...]) -> tuple[int, ...]:
    """The common leading shape of ``arrays``, each (..., width) (width 0: a scalar per
    row, (...)); the broadcast of them when they differ."""
    shapes = [(a.shape if isinstance(a, np.ndarray) else np.shape(a))[:-1] if w   # np.shape:
              else (a.shape if isinstance(a, np.ndarray) else np.shape(a))         # 1 us
              for a, w in zip(arrays, widths)]
    first = shapes[0]
    if shapes.count(first) == len(shapes):
        return first
    return np.broadcast_shapes(*shapes)


def writable(a: np.ndarray) -> np.ndarray:
    """``a`` itself, or a copy where it is read-only: numba types a read-only array apart,
    so a kernel called with both (a shared packed world, a freshly packed one) would be
    compiled twice, the second time in flight. For small arrays (a world's rows)."""
    return a if a.flags.writeable else a.copy()


def rows(a: np.ndarray, lead: tuple[int, ...], width: int | tuple[int, ...] = ()
         ) -> np.ndarray:
    """``a`` broadcast to (*lead, *width) as a writable C-contiguous float64 array
    (rows, *width): a view, without a copy, when it already is one. (Always writable:
    numba types a read-only array apart, so a read-only input, a message's buffer, would
    compile every kernel a second time.)"""
    tail = (width,) if isinstance(width, int) else width
    a = np.asarray(a, dtype=np.float64)
    if a.shape != lead + tail:
        a = np.broadcast_to(a, lead + tail)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    else:                           # a decoded buffer: numba types it apart (a compile)
        a = writable(a)
    return a.reshape((-1,) + tail)
