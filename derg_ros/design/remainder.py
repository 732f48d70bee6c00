"""A verified bound on the nonlinear remainder of the flown closed loop over a box of state
errors, and on its motor voltages there.

The loop is the core's own PSC (12)-(15), motor map (6) and rigid body (3)-(4)
(:func:`closed_loop_intervals`), run by numba-free Python on
:class:`~derg_ros.design.interval_dual.IntervalDual` numbers in a child process
(``NUMBA_DISABLE_JIT=1``: the same source lines, not a transcription). For the held
reference v = 0 and the box B = {|e_j| <= beta_j} of errors about hover it gives:

- [J](B): an interval for every entry of the Jacobian df/dx at every point of B;
- [U](B): an interval for every motor's commanded voltage on B (the clamp of (6) is
  decided on all of B, or the evaluation fails);
- [f](0): the right-hand side at hover, an interval around 0 (rounding).

By the mean-value theorem along the segment from 0 to e (inside the convex B),
f(e) = f(0) + Jbar(e) e with Jbar(e) in the convex hull of [J](B); so for any matrix A,
r(e) = f(e) - f(0) - A e = Delta(e) e with |Delta_ij(e)| <= C_ij = max |[J](B)_ij - A_ij|
(:func:`remainder_bound`). B is cut into sub-boxes along ``split`` coordinates, each
evaluated on its own, which narrows the intervals.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from dataclasses import asdict, dataclass

import numpy as np

from derg_ros.core.params import ControlGains, VehicleParams

SPLIT = (3, 4, 2, 8)
"""The state coordinates (roll, pitch, z, z velocity) whose halves are evaluated on their
own by default: 16 sub-boxes."""


@dataclass(frozen=True)
class LoopIntervals:
    """What :func:`closed_loop_intervals` proves about the box, in the state's units
    (model.py's layout)."""

    jacobian_low: np.ndarray
    """(12, 12) lower end of every df_i/dx_j on the box."""
    jacobian_high: np.ndarray
    """(12, 12) upper end."""
    voltage_low: np.ndarray
    """(4,) lowest commanded voltage of each motor on the box [V]."""
    voltage_high: np.ndarray
    """(4,) highest [V]."""
    rest: np.ndarray
    """(12,) the largest |f_i| at hover (the rounding of the equilibrium)."""


def _plain(params: VehicleParams | ControlGains) -> dict:
    """A vehicle's or the gains' fields as JSON (arrays as lists)."""
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray | tuple | list) else v)
            for k, v in asdict(params).items()}


def _evaluate(vehicle: VehicleParams, gains: ControlGains, lows: list[float],
              highs: list[float]) -> dict:
    """One box, in the JIT-free child: the core's closed loop on interval duals."""
    from derg_ros.core.control import (
        PSC_OUT,
        PSC_OUT_VOLTAGES,
        PSC_WORK,
        Controller,
        pre_stabilizing_control_into,
    )
    from derg_ros.core.model import (
        applied_wrench_into,
        derivative_under_wrench_into,
        vehicle_vector,
    )
    from derg_ros.design.interval_dual import IntervalDual

    ctrl = Controller(vehicle, gains)
    constants = vehicle_vector(vehicle)
    x = np.empty(12, dtype=object)
    x[:] = IntervalDual.box(lows, highs)
    psc, work = np.empty(PSC_OUT, dtype=object), np.empty(PSC_WORK, dtype=object)
    pre_stabilizing_control_into(x, np.zeros(4), ctrl.constants, ctrl.mixer_inverse, psc,
                                 work)
    voltages = psc[PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
    wrench, rhs = np.empty(4, dtype=object), np.empty(12, dtype=object)
    applied_wrench_into(voltages, constants, ctrl.mixer, wrench)
    derivative_under_wrench_into(x, wrench, np.zeros(3), constants, rhs)
    lift = [r if isinstance(r, IntervalDual) else IntervalDual(r) for r in rhs]
    return {'jacobian': [d.grad_bounds(12) for d in lift],
            'voltages': [IntervalDual(u).bounds() if not isinstance(u, IntervalDual)
                         else u.bounds() for u in voltages],
            'values': [d.bounds() for d in lift]}


def _worker() -> None:
    """The child's entry: a JSON request on stdin, one JSON answer per box on stdout."""
    request = json.load(sys.stdin)
    from derg_ros.design.interval_dual import UndecidedError

    vehicle = VehicleParams(**{k: (np.array(v) if isinstance(v, list) else v)
                               for k, v in request['vehicle'].items()})
    gains = ControlGains(**{k: (np.array(v) if isinstance(v, list) else v)
                            for k, v in request['gains'].items()})
    out = []
    for lows, highs in request['boxes']:
        try:
            out.append(_evaluate(vehicle, gains, lows, highs))
        except (UndecidedError, ZeroDivisionError, ValueError) as exc:
            out.append({'undecided': f'{type(exc).__name__}: {exc}'})
    json.dump(out, sys.stdout)


def sub_boxes(half_widths: np.ndarray, split: tuple[int, ...]
              ) -> list[tuple[list[float], list[float]]]:
    """The box |e_j| <= beta_j cut in half along each coordinate of ``split``: 2^len
    sub-boxes (lows, highs) that cover it."""
    halves = []
    for j in range(12):
        b = float(half_widths[j])
        halves.append([(-b, 0.0), (0.0, b)] if j in split else [(-b, b)])
    return [([lo for lo, _ in pick], [hi for _, hi in pick])
            for pick in itertools.product(*halves)]


def _child(vehicle: VehicleParams, gains: ControlGains, boxes: list) -> list[dict]:
    env = dict(os.environ, NUMBA_DISABLE_JIT='1')
    done = subprocess.run(
        [sys.executable, '-c', 'from derg_ros.design.remainder import _worker; _worker()'],
        input=json.dumps({'vehicle': _plain(vehicle), 'gains': _plain(gains),
                          'boxes': boxes}),
        capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise RuntimeError(f'the interval evaluation failed: {done.stderr.strip()[-400:]}')
    return json.loads(done.stdout)


def closed_loop_intervals(vehicle: VehicleParams, gains: ControlGains,
                          half_widths: np.ndarray, *, split: tuple[int, ...] = SPLIT
                          ) -> LoopIntervals | str:
    """The intervals of :class:`LoopIntervals` over the box |e_j| <= ``half_widths``
    (12,) about hover at v = 0, for ``vehicle`` and ``gains``; or, when a
    branch of the loop is not the same on the whole box (a motor at its clamp somewhere,
    T^d through zero), the reason as a string."""
    boxes = sub_boxes(np.asarray(half_widths, dtype=float), split)
    answers = _child(vehicle, gains, boxes + [([0.0] * 12, [0.0] * 12)])
    for answer in answers:
        if 'undecided' in answer:
            return answer['undecided']
    *parts, rest = answers
    jac = np.array([p['jacobian'] for p in parts])            # (boxes, 12, 12, 2)
    volts = np.array([p['voltages'] for p in parts])          # (boxes, 4, 2)
    values = np.array(rest['values'])
    return LoopIntervals(jac[..., 0].min(axis=0), jac[..., 1].max(axis=0),
                         volts[..., 0].min(axis=0), volts[..., 1].max(axis=0),
                         np.abs(values).max(axis=1))


def remainder_bound(intervals: LoopIntervals, a: np.ndarray) -> np.ndarray:
    """C (12, 12) with |Delta_ij| <= C_ij for r(e) = f(e) - f(0) - A e = Delta(e) e on the
    box (module docstring), rounded up by one unit in the last place."""
    c = np.maximum(np.abs(intervals.jacobian_low - a), np.abs(intervals.jacobian_high - a))
    return np.nextafter(c, np.inf)
