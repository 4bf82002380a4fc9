"""Deterministic elementary functions for the replayed controller core: same bits on every machine.

Why: `mrd-replay` compares a log bit for bit. Anything on the core's step path that is not plain IEEE-754
binary64 arithmetic can give different last bits on another machine. numpy's LAPACK (OpenBLAS picks its
kernel per CPU at run time) did, and so can libm: glibc selects FMA variants of exp, expm1, acos and cos
at run time on x86-64, and musl, macOS and Windows have their own. CPython's `+ - * /`, `math.sqrt`,
`math.floor`, `math.ldexp`, `math.fabs` and `math.copysign` are exactly rounded (or exact) everywhere and
CPython never fuses a multiply and an add, so functions built only from them are reproducible. That is
all this module uses; the core (estimator, control law, excitation) calls these instead of `math.exp`,
`math.tanh`, `math.acos`, `math.cos` and `numpy.linalg`.

Accuracy: `exp` and `expm1` within about 1 ulp (Cody-Waite reduction to |r| <= ln2/2, Taylor series to
degree 13, truncation below 1e-17 relative); `tanh` within a few ulp. `tests/test_detmath.py` checks them
against libm over their ranges and pins a set of exact bit patterns, so a change of algorithm is seen.
"""
from __future__ import annotations

import math

_LN2_HI = 6.93147180369123816490e-01     # ln 2 with its low 32 bits zero: k * _LN2_HI is exact for |k| < 2^20
_LN2_LO = 1.90821492927058770002e-10     # ln 2 - _LN2_HI
_INV_LN2 = 1.44269504088896338700e+00
_EXP_MAX = 709.782712893383973096        # above: exp overflows
_EXP_MIN = -745.133219101941108420       # below: exp underflows to 0
# 1/k! for k = 2..13 (the Taylor series of expm1(r)/r - 1 = r/2! + r^2/3! + ...)
_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13 = (1.0 / math.factorial(k) for k in range(2, 14))
_TANH_ONE = 19.1                          # tanh(x) rounds to 1.0 for x >= 19.06


def _reduce(x: float) -> tuple[float, int]:
    """x = k ln2 + r with |r| <= ln2/2 (plus rounding); k an int."""
    k = math.floor(x * _INV_LN2 + 0.5)
    return (x - k * _LN2_HI) - k * _LN2_LO, int(k)


def _expm1_reduced(r: float) -> float:
    """expm1(r) for |r| <= 0.35: r (1 + r/2! + r^2/3! + ... + r^12/13!), Horner, relative error < 1e-16."""
    p = _C12 + r * _C13
    p = _C11 + r * p
    p = _C10 + r * p
    p = _C9 + r * p
    p = _C8 + r * p
    p = _C7 + r * p
    p = _C6 + r * p
    p = _C5 + r * p
    p = _C4 + r * p
    p = _C3 + r * p
    p = _C2 + r * p
    return r + (r * r) * p


def exp(x: float) -> float:
    """e**x, reproducible bit for bit on every IEEE-754 machine. NaN in, NaN out."""
    if not x <= _EXP_MAX:
        return x if x != x else math.inf
    if x < _EXP_MIN:
        return 0.0
    r, k = _reduce(x)
    return math.ldexp(1.0 + _expm1_reduced(r), k)


def expm1(x: float) -> float:
    """e**x - 1, accurate near 0, reproducible bit for bit."""
    if not x <= _EXP_MAX:
        return x if x != x else math.inf
    if x < -40.0:
        return -1.0
    r, k = _reduce(x)
    if k == 0:
        return _expm1_reduced(r)
    return math.ldexp(1.0 + _expm1_reduced(r), k) - 1.0


def tanh(x: float) -> float:
    """Hyperbolic tangent, reproducible bit for bit: expm1(2|x|) / (expm1(2|x|) + 2) with the sign of x."""
    a = math.fabs(x)
    if not a < _TANH_ONE:
        return x if x != x else math.copysign(1.0, x)
    if a == 0.0:
        return x                         # keeps the sign of zero
    e = expm1(a + a)
    return math.copysign(e / (e + 2.0), x)
