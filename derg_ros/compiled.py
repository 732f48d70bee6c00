"""How the core's equations are compiled: one numba decorator and the flattening of
leading axes.

Every equation of the core is written once, as a ``@kernel`` function on one agent (scalars
and short vectors; no broadcasting). The public functions of :mod:`derg_ros.model`,
:mod:`derg_ros.control`, :mod:`derg_ros.safety_margin`, :mod:`derg_ros.world` (the
clearances), :mod:`derg_ros.navigation`, :mod:`derg_ros.governor`, :mod:`derg_ros.radio`
(the offline delivery), :mod:`derg_ros.receiver` (the receiver's rules) and
:mod:`derg_ros.simulator` (the pair distances) take arrays with any leading axes (agents,
worlds), flatten them to rows with :func:`rows`, loop over the rows in compiled code and
give the result back in the caller's shape. :mod:`derg_ros.closed_loop` sequences the same
kernels into one compiled call per simulator step. A rule that numpy callers and compiled
loops both apply to scalars is one :func:`elementwise` ufunc.

Compiled code is cached on disk (``cache=True``): next to the sources, or, when the
package folder is read-only (a colcon install owned by root), in numba's per-user cache
folder (``~/.cache/numba``, or ``NUMBA_CACHE_DIR`` when set).
"""

from __future__ import annotations

import numba
import numpy as np

kernel = numba.njit(cache=True, error_model='numpy')
"""The decorator of every compiled function: nopython, cached, numpy's float semantics
(a division by zero gives inf or nan as in the numpy code, never an exception)."""


def elementwise(*signatures: str):
    """The decorator of a scalar rule that serves arrays too: compiled as a numpy ufunc
    (numpy's broadcasting over any shapes) that compiled code calls on scalars, so that one
    definition serves the numpy callers and the compiled loops. ``signatures`` as numba
    writes them (``'float64(float64, float64)'``)."""
    return numba.vectorize(list(signatures), cache=True)


def lead_of(*arrays: np.ndarray, widths: tuple[int, ...]) -> tuple[int, ...]:
    """The common leading shape of ``arrays``, each (..., width) (width 0: a scalar per
    row, (...)); the broadcast of them when they differ."""
    shapes = [np.shape(a)[:np.ndim(a) - (1 if w else 0)] for a, w in zip(arrays, widths)]
    first = shapes[0]
    if all(s == first for s in shapes[1:]):
        return first
    return np.broadcast_shapes(*shapes)


def rows(a: np.ndarray, lead: tuple[int, ...], width: int | tuple[int, ...] = ()
         ) -> np.ndarray:
    """``a`` broadcast to (*lead, *width) as a C-contiguous float64 array
    (rows, *width): a view, without a copy, when it already is one."""
    tail = (width,) if isinstance(width, int) else width
    a = np.asarray(a, dtype=np.float64)
    if a.shape != lead + tail:
        a = np.broadcast_to(a, lead + tail)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return a.reshape((-1,) + tail)
