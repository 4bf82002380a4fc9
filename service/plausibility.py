"""Sample-level plausibility beyond one frame: a stuck-sensor detector. Pure, no clock.

A frame-level check (the codec) cannot see a sensor that keeps sending the same valid value. Here a
signal is judged stuck when its value has not changed for `window` consecutive samples while the piston
velocity has changed over that time by more than `motion_mps`: a moving damper cannot keep an identical
force, displacement or body reading. A car at rest (everything constant) is not flagged. The first
`window` samples of a stuck period are indistinguishable from good ones and do pass; from then on every
sample is rejected until the value moves again.
"""
from __future__ import annotations

WATCHED = ("z_def_m", "f_d_n", "z_s_m", "dz_s_mps")


class StuckDetector:
    def __init__(self, window: int = 20, motion_mps: float = 0.01):
        if window < 2:
            raise ValueError("stuck-sensor window must be >= 2 samples")
        self.window, self.motion_mps = window, motion_mps
        self.reset()

    def reset(self) -> None:
        self._last = {k: None for k in WATCHED}
        self._same = {k: 0 for k in WATCHED}
        self._v = []                      # recent piston velocities (bounded ring)
        self.rejected = 0

    def check(self, s) -> str | None:
        """None if the sample is plausible, else the name of the stuck signal."""
        v = s.v_def_mps
        hist = self._v
        hist.append(v)
        if len(hist) > self.window:
            del hist[0]
        moving = len(hist) == self.window and (max(hist) - min(hist)) > self.motion_mps
        stuck = None
        for k in WATCHED:
            x = getattr(s, k)
            if x == self._last[k]:
                self._same[k] += 1
            else:
                self._same[k] = 0
                self._last[k] = x
            if stuck is None and moving and self._same[k] >= self.window:
                stuck = k
        if stuck is not None:
            self.rejected += 1
        return stuck
