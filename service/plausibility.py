"""Sample-level plausibility beyond one frame: a stuck-sensor detector. Pure, no clock.

A frame-level check (the codec) cannot see a sensor that keeps sending the same valid value. Here a
signal is judged stuck when it has not changed for `window` consecutive samples although physics says
it must have:
- the damper force, while the piston velocity changed by more than `motion_mps` over the window
  (F_d contains c0 v_def: 810 Ns/m x 0.01 m/s = 8 N, many force quanta);
- a displacement (piston z_def, body z_s), while its own velocity signal integrates to more than
  `travel_m` over the window.
Velocities themselves are not judged (a constant velocity is possible). A car at rest is never flagged.
The first `window` samples of a stuck period are indistinguishable from good ones and do pass; from
then on every sample is rejected until the value moves again.
"""
from __future__ import annotations

from collections import deque

# (signal, kind, velocity that drives it)
RULES = (("f_d_n", "force", "v_def_mps"), ("z_def_m", "displacement", "v_def_mps"),
         ("z_s_m", "displacement", "dz_s_mps"))


class StuckDetector:
    def __init__(self, window: int = 20, motion_mps: float = 0.01, travel_m: float = 2e-4,
                 period_s: float = 1e-3):
        if window < 2:
            raise ValueError("stuck-sensor window must be >= 2 samples")
        self.window, self.motion_mps, self.travel_m, self.period_s = window, motion_mps, travel_m, period_s
        self.reset()

    def reset(self) -> None:
        self._last = {sig: None for sig, _, _ in RULES}
        self._same = {sig: 0 for sig, _, _ in RULES}
        self._latched = {sig: False for sig, _, _ in RULES}      # judged stuck: until the value moves
        self._v = {"v_def_mps": deque(maxlen=self.window), "dz_s_mps": deque(maxlen=self.window)}
        self.rejected = 0

    def check(self, s) -> str | None:
        """None if the sample is plausible, else the name of the stuck signal."""
        for name, hist in self._v.items():
            hist.append(getattr(s, name))
        full = len(self._v["v_def_mps"]) == self.window
        stuck = None
        for sig, kind, vel in RULES:
            x = getattr(s, sig)
            if x == self._last[sig]:
                self._same[sig] += 1
            else:
                self._same[sig] = 0
                self._last[sig] = x
                self._latched[sig] = False
            if self._latched[sig]:
                stuck = stuck or sig
                continue
            if stuck is not None or not full or self._same[sig] < self.window:
                continue
            h = self._v[vel]
            if kind == "force":
                moved = max(h) - min(h) > self.motion_mps
            else:
                moved = abs(sum(h)) * self.period_s > self.travel_m
            if moved:
                stuck = sig
                self._latched[sig] = True
        if stuck is not None:
            self.rejected += 1
        return stuck
