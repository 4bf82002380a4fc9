"""The actuator between a current command and the damper force, and when each command takes effect.

Pure, no clock, no I/O; SI units, times in plant seconds.

`Actuator`: two first-order lags in series, exact over a held command (no integration error):
- the coil current i_c follows the command with `coil_tau_s` (the coil's L/R as the current driver
  leaves it; this is what the current sensor reads, `i_meas_a`);
- the field-dependent part of the force follows i_c with `mr_tau_s` (magnetic circuit eddy currents and
  the fluid's chain formation): the damper force uses that effective current i_f, y_I * i_f * tanh(..).
Both zero: the ideal actuator of the paper (i_f = i_c = command).

Defaults (`DATASHEET_COIL_TAU_S`, `DATASHEET_MR_TAU_S`) come from the LORD RD-8040-1 MR damper product
bulletin (LORD Corporation): response time "< 15 msec" (amplifier and power supply dependent), the time
to reach 90 % of the maximum level during a 0 to 1 A step input at 51 mm/s. Two equal lags of 3.8 ms
reach 90 % after 3.89 tau = 14.8 ms (`rise_time_90_s`). The bulletin gives only the total; splitting it
equally between coil and fluid is our assumption.

`CommandSchedule`: commands tagged with the plant time at which each takes effect (its arrival at the
plant in realtime, plus any transport delay; t_k + `command_delay_s` for the command answering sample k
in mrd-sim and lockstep). `segments(t0, dt)` hands the plant the piecewise-constant command over one
period, split at those instants, and says when each command was applied (for the plant's log).
"""
from __future__ import annotations

import bisect
import math

DATASHEET_COIL_TAU_S = 3.8e-3
DATASHEET_MR_TAU_S = 3.8e-3
DATASHEET_SOURCE = "LORD RD-8040-1 product bulletin: response time < 15 ms (0 to 1 A step, 90 %)"

# two commands closer than this to a period boundary are taken as on it (float plant time)
_EPS_S = 1e-9


def rise_time_90_s(coil_tau_s: float, mr_tau_s: float) -> float:
    """Time for the effective current to reach 90 % of a step (bisection on the exact response)."""
    if coil_tau_s == 0.0 and mr_tau_s == 0.0:
        return 0.0
    a = Actuator(coil_tau_s, mr_tau_s)
    lo, hi = 0.0, 50.0 * (coil_tau_s + mr_tau_s)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if a.effective_at(1.0, mid) < 0.9:
            lo = mid
        else:
            hi = mid
    return hi


class Actuator:
    """Coil current lag and MR force-response lag in series; states `i_c` (coil), `i_f` (effective).

    `effective_at(i_cmd, tau)` and `coil_at(i_cmd, tau)` give the currents tau seconds into a span with
    the command held, from the states at the span's start; `settle(i_cmd, span)` moves the states to its
    end. With both time constants 0 every call returns `i_cmd` exactly (bit-for-bit the ideal actuator).
    """

    __slots__ = ("coil_tau_s", "mr_tau_s", "i_c", "i_f")

    def __init__(self, coil_tau_s: float = 0.0, mr_tau_s: float = 0.0, i0_a: float = 0.0):
        if not (coil_tau_s >= 0.0 and mr_tau_s >= 0.0):
            raise ValueError("actuator time constants must be >= 0")
        self.coil_tau_s, self.mr_tau_s = float(coil_tau_s), float(mr_tau_s)
        self.i_c = self.i_f = float(i0_a)

    @property
    def ideal(self) -> bool:
        return self.coil_tau_s == 0.0 and self.mr_tau_s == 0.0

    def coil_at(self, i_cmd: float, tau: float) -> float:
        t1 = self.coil_tau_s
        if t1 == 0.0:
            return i_cmd
        return i_cmd + (self.i_c - i_cmd) * math.exp(-tau / t1)

    def effective_at(self, i_cmd: float, tau: float) -> float:
        t1, t2 = self.coil_tau_s, self.mr_tau_s
        if t2 == 0.0:
            return self.coil_at(i_cmd, tau)
        u0, w0 = self.i_c - i_cmd, self.i_f - i_cmd
        e2 = math.exp(-tau / t2)
        if t1 == 0.0:
            return i_cmd + w0 * e2
        if abs(t1 - t2) < 1e-12 * t2:
            return i_cmd + w0 * e2 + u0 * (tau / t2) * e2
        # di_f/dt = (i_c - i_f)/t2 with i_c - i_cmd = u0 exp(-t/t1)
        return i_cmd + w0 * e2 + u0 * t1 / (t1 - t2) * (math.exp(-tau / t1) - e2)

    at = effective_at                    # what the force model asks for

    def settle(self, i_cmd: float, span: float) -> None:
        if self.ideal:
            self.i_c = self.i_f = i_cmd
            return
        i_f = self.effective_at(i_cmd, span)
        self.i_c = self.coil_at(i_cmd, span)
        self.i_f = i_f


class CommandSchedule:
    """Pending commands by the plant time they take effect; the current held between them.

    `push(t_apply_s, current_a, tag)` keeps the list ordered by time (a command pushed later with the
    same time wins). `segments(t0_s, dt_s)` pops every command due before t0 + dt and returns
    (segments, applied): segments [(offset_s, current_a), ...] start at offset 0 with the held current
    (a command due at or before t0 replaces it) and are strictly increasing; applied is
    [(t_applied_s, current_a, tag), ...], the plant time each popped command took effect (t0 for one
    that was due before the period: it could not act earlier) and the tag it was pushed with."""

    __slots__ = ("held_a", "_t", "_i", "_tag")

    def __init__(self, held_a: float = 0.0):
        self.held_a = float(held_a)
        self._t: list[float] = []
        self._i: list[float] = []
        self._tag: list = []

    def __len__(self) -> int:
        return len(self._t)

    def push(self, t_apply_s: float, current_a: float, tag=None) -> None:
        j = bisect.bisect_right(self._t, t_apply_s)
        self._t.insert(j, t_apply_s)
        self._i.insert(j, float(current_a))
        self._tag.insert(j, tag)

    def next_due_s(self) -> float | None:
        return self._t[0] if self._t else None

    def segments(self, t0_s: float, dt_s: float) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
        segs = [(0.0, self.held_a)]
        applied = []
        t_end = dt_s - _EPS_S
        ts, cs = self._t, self._i
        n = 0
        while n < len(ts):
            off = ts[n] - t0_s
            if off >= t_end:
                break
            if off <= _EPS_S:
                off = 0.0
            i = cs[n]
            applied.append((t0_s + off, i, self._tag[n]))
            if off == segs[-1][0]:
                segs[-1] = (off, i)
            else:
                segs.append((off, i))
            n += 1
        if n:
            del ts[:n]
            del cs[:n]
            del self._tag[:n]
        self.held_a = segs[-1][1]
        return segs, applied
