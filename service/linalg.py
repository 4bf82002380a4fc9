"""Tiny dense linear algebra on Python floats for the 1 kHz hot path.

numpy's per-call overhead (several microseconds) dominates for 3x3 and 4x4 systems, so the estimator and
the control law use these scalar routines instead. Symmetric matrices are stored as full row lists.
"""
from __future__ import annotations

import math

_TWO_PI_3 = 2.0 * math.pi / 3.0


def cholesky_solve(a: list[list[float]], b: list[float]) -> list[float] | None:
    """Solve a x = b for symmetric positive definite a (n <= ~6). None if a is not positive definite."""
    n = len(b)
    lo = [[0.0] * n for _ in range(n)]
    for i in range(n):
        ri = lo[i]
        ai = a[i]
        for j in range(i + 1):
            rj = lo[j]
            s = ai[j]
            for k in range(j):
                s -= ri[k] * rj[k]
            if i == j:
                if not s > 0.0:          # also catches NaN
                    return None
                ri[i] = math.sqrt(s)
            else:
                ri[j] = s / rj[j]
    y = [0.0] * n
    for i in range(n):
        s = b[i]
        ri = lo[i]
        for k in range(i):
            s -= ri[k] * y[k]
        y[i] = s / ri[i]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= lo[k][i] * x[k]
        x[i] = s / lo[i][i]
    return x


def sym3_min_eig(a: list[list[float]]) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix (closed form, Smith 1961)."""
    a11, a12, a13 = a[0]
    a22, a23 = a[1][1], a[1][2]
    a33 = a[2][2]
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    if p1 == 0.0:
        return min(a11, a22, a33)
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p2 = b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    p3 = p * p * p
    if not p3 > 1e-300:             # (near-)multiple of the identity, or underflow
        return q
    det = (b11 * (b22 * b33 - a23 * a23) - a12 * (a12 * b33 - a23 * a13) + a13 * (a12 * a23 - b22 * a13))
    r = det / (2.0 * p3)
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    return q + 2.0 * p * math.cos(phi + _TWO_PI_3)


def chol_solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """Unrolled solve of a symmetric positive definite 3x3 system; None if not positive definite."""
    if not a00 > 0.0:
        return None
    l00 = math.sqrt(a00)
    l10 = a01 / l00
    l20 = a02 / l00
    d = a11 - l10 * l10
    if not d > 0.0:
        return None
    l11 = math.sqrt(d)
    l21 = (a12 - l20 * l10) / l11
    d = a22 - l20 * l20 - l21 * l21
    if not d > 0.0:
        return None
    l22 = math.sqrt(d)
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return x0, x1, x2


def chol_solve4(a00, a01, a02, a03, a11, a12, a13, a22, a23, a33, b0, b1, b2, b3):
    """Unrolled solve of a symmetric positive definite 4x4 system; None if not positive definite."""
    if not a00 > 0.0:
        return None
    l00 = math.sqrt(a00)
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    d = a11 - l10 * l10
    if not d > 0.0:
        return None
    l11 = math.sqrt(d)
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    d = a22 - l20 * l20 - l21 * l21
    if not d > 0.0:
        return None
    l22 = math.sqrt(d)
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    d = a33 - l30 * l30 - l31 * l31 - l32 * l32
    if not d > 0.0:
        return None
    l33 = math.sqrt(d)
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    y3 = (b3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return x0, x1, x2, x3
