"""Verified first-order derivatives over a box: a number that carries an interval of
values and an interval of each partial derivative (forward-mode differentiation on
mpmath's interval arithmetic, which rounds every endpoint outward).

The core's kernels are written on scalars (:mod:`derg_ros.core.compiled`), so with numba's
JIT off (``NUMBA_DISABLE_JIT=1``) they run unchanged on object arrays of
:class:`IntervalDual`: ``np.sin(d)`` calls ``d.sin()``, and ``min``, ``max``, ``np.sign``
and ``np.abs`` compare. A comparison that the intervals cannot decide raises
:class:`UndecidedError` instead of guessing a branch, so a result is a bound on every point of
the box, through the very code that is flown (:mod:`derg_ros.design.remainder`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from mpmath import iv


class UndecidedError(ArithmeticError):
    """A comparison whose answer differs between points of the box (a branch of the
    kernel, a motor clamp or a sign that is not the same everywhere in it)."""


def _interval(value: object) -> iv.mpf:
    return value if isinstance(value, iv.mpf) else iv.mpf(value)


def _sum(a: list | None, b: list | None) -> list | None:
    if a is None:
        return b
    if b is None:
        return a
    return [x + y for x, y in zip(a, b, strict=True)]


def _scaled(grad: list | None, factor: iv.mpf) -> list | None:
    return None if grad is None else [g * factor for g in grad]


class IntervalDual:
    """An interval ``value`` and the intervals ``grad`` of its partial derivatives in the
    box's coordinates (None: a constant)."""

    __slots__ = ('grad', 'value')

    def __init__(self, value: object, grad: Sequence | None = None) -> None:
        self.value = _interval(value)
        self.grad = None if grad is None else [_interval(g) for g in grad]

    @classmethod
    def box(cls, lows: Sequence[float], highs: Sequence[float]) -> list[IntervalDual]:
        """The coordinates of the box [lows, highs] (one variable each, with unit
        derivative in its own direction)."""
        n = len(lows)
        return [cls(iv.mpf([lo, hi]), [1 if k == j else 0 for k in range(n)])
                for j, (lo, hi) in enumerate(zip(lows, highs, strict=True))]

    @staticmethod
    def _of(other: object) -> IntervalDual:
        return other if isinstance(other, IntervalDual) else IntervalDual(other)

    def __add__(self, other: object) -> IntervalDual:
        o = self._of(other)
        return IntervalDual(self.value + o.value, _sum(self.grad, o.grad))

    __radd__ = __add__

    def __neg__(self) -> IntervalDual:
        return IntervalDual(-self.value, _scaled(self.grad, iv.mpf(-1)))

    def __pos__(self) -> IntervalDual:
        return self

    def __sub__(self, other: object) -> IntervalDual:
        return self + (-self._of(other))

    def __rsub__(self, other: object) -> IntervalDual:
        return (-self) + other

    def __mul__(self, other: object) -> IntervalDual:
        o = self._of(other)
        return IntervalDual(self.value * o.value,
                            _sum(_scaled(self.grad, o.value), _scaled(o.grad, self.value)))

    __rmul__ = __mul__

    def reciprocal(self) -> IntervalDual:
        """1 / self (mpmath raises on an interval that holds 0)."""
        inverse = 1 / self.value
        return IntervalDual(inverse, _scaled(self.grad, -(inverse * inverse)))

    def __truediv__(self, other: object) -> IntervalDual:
        return self * self._of(other).reciprocal()

    def __rtruediv__(self, other: object) -> IntervalDual:
        return self._of(other) * self.reciprocal()

    def _chain(self, f: Callable, df: Callable) -> IntervalDual:
        return IntervalDual(f(self.value), _scaled(self.grad, df(self.value)))

    def sin(self) -> IntervalDual:
        return self._chain(iv.sin, iv.cos)

    def cos(self) -> IntervalDual:
        return self._chain(iv.cos, lambda x: -iv.sin(x))

    def sqrt(self) -> IntervalDual:
        root = iv.sqrt(self.value)
        return IntervalDual(root, _scaled(self.grad, 1 / (2 * root)))

    def _compare(self, other: object, op: Callable) -> bool:
        answer = op(self.value, self._of(other).value)
        if answer is None:
            raise UndecidedError(f'{self.value} against {self._of(other).value}')
        return bool(answer)

    def __lt__(self, other: object) -> bool:
        return self._compare(other, lambda a, b: a < b)

    def __le__(self, other: object) -> bool:
        return self._compare(other, lambda a, b: a <= b)

    def __gt__(self, other: object) -> bool:
        return self._compare(other, lambda a, b: a > b)

    def __ge__(self, other: object) -> bool:
        return self._compare(other, lambda a, b: a >= b)

    def __abs__(self) -> IntervalDual:
        return self if self >= 0 else -self

    def bounds(self) -> tuple[float, float]:
        """The value's interval as floats (exact: mpmath's endpoints at 53 bits)."""
        return float(self.value.a), float(self.value.b)

    def grad_bounds(self, n: int) -> list[tuple[float, float]]:
        """Each partial derivative's interval as floats, n of them (0 for a constant)."""
        if self.grad is None:
            return [(0.0, 0.0)] * n
        return [(float(g.a), float(g.b)) for g in self.grad]
