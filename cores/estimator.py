"""Online damper-parameter estimator (paper section 2.2, docs/model.md). Pure: time step passed in, no I/O.

Regression F_d = Phi theta with Phi = [I tanh(c1 v + k1 z), v, z], theta = [y_I, c0, k0].

Filtered law (default, the paper's): M, N filtered by dM/dt = -l M + Phi^T Phi, dN/dt = -l N + Phi^T F_d,
discretised with the exact zero-order-hold decay over the step's true dt; theta_hat follows
d theta/dt = -Gamma (M theta - N), taken as an implicit step (I + T Gamma M) theta+ = theta + T Gamma N,
which is stable for any gain and time step. The gradient law d theta/dt = Gamma Phi^T (F_d - Phi theta)
is the selectable alternative, also implicit (the exact Sherman-Morrison form of the rank-one step).

Excitation is per direction and scale-aware (`mrd.cores.regressor`): parameter i's own rate
r_i = Gamma_i M_ii in 1/s. A direction below `freeze_rate_per_s` is frozen: its estimate holds while the
excited ones adapt (M and N keep filtering), so at I = 0 (the y_I column is zero) c0 and k0 are still
identified. The logged figure is the slowest rate lambda_min(Gamma^1/2 M Gamma^1/2) of the adapting
directions, refreshed every `excitation_every` steps.
Estimates are projected into [theta_min, theta_max].

Reproducibility: IEEE-754 arithmetic, `math.sqrt` and `mrd.cores.detmath` only (no libm transcendental, no
numpy), so the same inputs give the same bits on every machine.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from mrd.params import PAPER
from mrd.cores.linalg import chol_solve3
from mrd.cores.regressor import ZohDecay, accumulate3, hyperbolic, slowest_rate

LAWS = ("filtered", "gradient")


@dataclass(frozen=True)
class EstimatorConfig:
    c1: float = PAPER.damper.c1
    k1: float = PAPER.damper.k1
    forget_pole: float = 1.0                                # 1/s, forgetting pole l of M, N (eq. 12)
    gamma: tuple[float, float, float] = (30 * 0.065, 30 * 0.53, 30 * 6.4)
    theta0: tuple[float, float, float] = (0.0, 0.0, 0.001)
    law: str = "filtered"
    freeze_rate_per_s: float = 1e-3         # a direction adapting slower than this (time constant 1000 s) holds
    excitation_every: int = 10              # steps between evaluations of the per-direction rates
    theta_min: tuple[float, float, float] = (0.0, 0.0, 0.0)
    theta_max: tuple[float, float, float] = (1e4, 1e5, 1e5)
    adapt: bool = True                      # False: theta_hat held at theta0 (M, N still filter)

    def __post_init__(self):
        if self.law not in LAWS:
            raise ValueError(f"estimator law must be one of {LAWS}, not {self.law!r}")
        if self.forget_pole <= 0 or any(g <= 0 for g in self.gamma):
            raise ValueError("estimator l and gamma must be > 0")
        if self.excitation_every < 1:
            raise ValueError("estimator excitation_every must be >= 1")


class EstimatorOutput(NamedTuple):
    theta: tuple[float, float, float]   # [y_I, c0, k0]
    excitation: float                   # slowest rate of the adapting directions, 1/s (0 when all frozen)
    frozen: tuple[bool, bool, bool]     # per direction: own rate Gamma_i M_ii below freeze_rate_per_s


class DamperEstimator:
    def __init__(self, cfg: EstimatorConfig = EstimatorConfig()):
        self.cfg = cfg
        self._ginv = [1.0 / g for g in cfg.gamma]
        self._decay = ZohDecay(cfg.forget_pole)
        self.reset()

    def reset(self) -> None:
        # M stored as its 6 unique entries (symmetric), N as 3 floats
        self._m = (0.0,) * 6         # m00 m01 m02 m11 m12 m22
        self._n = (0.0, 0.0, 0.0)
        self.theta = tuple(self.cfg.theta0)
        self.excitation = 0.0
        self.frozen = (True, True, True)
        self._w = (0.0, 0.0, 0.0)     # 1.0 where the direction adapts
        self._steps = 0

    @property
    def M(self) -> list[list[float]]:
        m00, m01, m02, m11, m12, m22 = self._m
        return [[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]]

    @property
    def N(self) -> list[float]:
        return list(self._n)

    def decay_only(self, dt_s: float) -> EstimatorOutput:
        """A gap: M and N forget over dt_s, the sample is not accumulated and nothing adapts."""
        a, _ = self._decay.at(dt_s)
        self._m = tuple(a * v for v in self._m)
        self._n = tuple(a * v for v in self._n)
        return EstimatorOutput(self.theta, self.excitation, self.frozen)

    def step(self, dt_s: float, z_def_m: float, v_def_mps: float, f_d_n: float, current_a: float,
             phi2: float | None = None) -> EstimatorOutput:
        """One estimator update from one valid sample, dt_s after the previous one. `phi2` is
        tanh(c1 v + k1 z) when the caller already has it. Non-finite inputs must be filtered by the caller."""
        cfg = self.cfg
        if phi2 is None:
            phi2 = hyperbolic(cfg.c1, cfg.k1, z_def_m, v_def_mps)
        p0 = current_a * phi2
        p1 = v_def_mps
        p2 = z_def_m
        a, b = self._decay.at(dt_s)
        self._m, self._n = accumulate3(self._m, self._n, a, b, p0, p1, p2, f_d_n)
        m00, m01, m02, m11, m12, m22 = self._m
        n0, n1, n2 = self._n
        self._steps += 1
        g0, g1, g2 = cfg.gamma
        rmin = cfg.freeze_rate_per_s
        if cfg.adapt:
            f0, f1, f2 = not g0 * m00 >= rmin, not g1 * m11 >= rmin, not g2 * m22 >= rmin
            self.frozen = (f0, f1, f2)
            self._w = (0.0 if f0 else 1.0, 0.0 if f1 else 1.0, 0.0 if f2 else 1.0)
        if self._steps % cfg.excitation_every == 1 or cfg.excitation_every == 1:
            w0, w1, w2 = self._w
            self.excitation = slowest_rate(self.M, cfg.gamma, self._w)
        w0, w1, w2 = self._w
        if w0 + w1 + w2 > 0.0:
            t0, t1, t2 = self.theta
            if cfg.law == "filtered":
                # (Gamma^-1 + T M) theta+ = Gamma^-1 theta + T N on the adapting directions; frozen ones hold
                # and enter the others' equations with their held value
                g0, g1, g2 = self._ginv
                T = dt_s
                u0, u1, u2 = 1.0 - w0, 1.0 - w1, 1.0 - w2
                r0 = n0 - u1 * m01 * t1 - u2 * m02 * t2
                r1 = n1 - u0 * m01 * t0 - u2 * m12 * t2
                r2 = n2 - u0 * m02 * t0 - u1 * m12 * t1
                new = chol_solve3(g0 + T * w0 * m00, T * w0 * w1 * m01, T * w0 * w2 * m02, g1 + T * w1 * m11,
                                  T * w1 * w2 * m12, g2 + T * w2 * m22,
                                  g0 * t0 + T * w0 * r0, g1 * t1 + T * w1 * r1, g2 * t2 + T * w2 * r2)
            else:
                g0, g1, g2 = cfg.gamma
                g0, g1, g2 = g0 * w0, g1 * w1, g2 * w2
                err = f_d_n - (p0 * t0 + p1 * t1 + p2 * t2)
                k = dt_s * err / (1.0 + dt_s * (g0 * p0 * p0 + g1 * p1 * p1 + g2 * p2 * p2))
                new = (t0 + k * g0 * p0, t1 + k * g1 * p1, t2 + k * g2 * p2)
            if new is not None and math.isfinite(new[0] + new[1] + new[2]):
                lo, hi = cfg.theta_min, cfg.theta_max
                self.theta = (min(max(new[0], lo[0]), hi[0]), min(max(new[1], lo[1]), hi[1]),
                              min(max(new[2], lo[2]), hi[2]))
        return EstimatorOutput(self.theta, self.excitation, self.frozen)

