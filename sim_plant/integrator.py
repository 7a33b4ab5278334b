"""Fixed-step integration with sub-steps (classic RK4 on plain float lists)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

Deriv = Callable[[float, Sequence[float]], list[float]]


def rk4_gain(z: complex) -> float:
    """|R(z)|, the classic RK4 step's amplification of a mode exp(lambda t) at z = lambda h: below 1 the step
    damps the mode, at or above 1 a damped mode grows (or never decays)."""
    return abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_max_step(lam: complex) -> float:
    """The longest step (s) at which RK4 still damps the mode ``lam`` (Re lam < 0), to 0.1 %."""
    lo, hi = 0.0, 4.0 / abs(lam)  # RK4's stability region lies within |z| < 3
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        if rk4_gain(lam * mid) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def rk4_step(f: Deriv, t: float, x: Sequence[float], h: float) -> list[float]:
    k1 = f(t, x)
    half = 0.5 * h
    x2 = [xi + half * ki for xi, ki in zip(x, k1, strict=True)]
    k2 = f(t + half, x2)
    x3 = [xi + half * ki for xi, ki in zip(x, k2, strict=True)]
    k3 = f(t + half, x3)
    x4 = [xi + h * ki for xi, ki in zip(x, k3, strict=True)]
    k4 = f(t + h, x4)
    h6 = h / 6.0
    return [xi + h6 * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]


def integrate(
    f: Deriv, t0_ns: int, t1_ns: int, x: Sequence[float], max_step_ns: int, euler_below_ns: int = 0
) -> list[float]:
    """x(t1) from x(t0) in equal sub-steps no longer than ``max_step_ns``.

    A span shorter than ``euler_below_ns`` is one Euler step: the sliver between a tick and a command
    delivered microseconds into it, for a model slow enough (|h lambda| << 1) that the error there,
    h^2/2 |x''|, is far below the RK4 error of the tick's main step. It saves a full RK4 step per tick
    whenever a command changes every tick.
    """
    span = t1_ns - t0_ns
    if span <= 0:
        return list(x)
    if span < euler_below_ns:
        h = span * 1e-9
        return [xi + h * ki for xi, ki in zip(x, f(t0_ns * 1e-9, x), strict=True)]
    n = max(1, math.ceil(span / max_step_ns))
    h = span * 1e-9 / n
    t = t0_ns * 1e-9
    xs = list(x)
    for i in range(n):
        xs = rk4_step(f, t + i * h, xs, h)
    return xs
