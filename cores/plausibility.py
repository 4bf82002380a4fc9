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


TRAVEL_M = 2e-4      # integrated travel over the window that counts as a displacement having to move


class StuckDetector:
    def __init__(self, window: int = 20, motion_mps: float = 0.01, travel_m: float = TRAVEL_M,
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
            else:       # summed left to right from 0.0, as the compiled twin does (sum() changed in 3.12)
                total = 0.0
                for v in h:
                    total += v
                moved = abs(total) * self.period_s > self.travel_m
            if moved:
                stuck = sig
                self._latched[sig] = True
        if stuck is not None:
            self.rejected += 1
        return stuck


def rate_text(field: str, d: float, dt_s: float, limit: float) -> str:
    """Why RateCheck rejected a sample (the compiled twin words it with this function too)."""
    return f"{field} changed by {d:.6g} in {dt_s * 1e3:.3g} ms (at most {limit:.6g})"


class RateCheck:
    """Cross-sample plausibility: each signal may change between two accepted samples by at most what
    the plant can do, `rate * elapsed + slack_quanta * quantum` (rates per second and quanta from the DBC's
    PlausibleRate attribute, `Codec.sample_rate_limits`). Pure: the caller passes the elapsed time.

    A frame with random payload that happens to pass CRC, counter and range (about 1 in 4096 for an 8-bit
    CRC and a 4-bit counter) almost always jumps far from the previous sample and is rejected here.
    Re-anchoring: a rejected sample is kept as a candidate; when the next sample agrees with the candidate
    but not with the reference, the reference itself was the odd one out (e.g. the first sample after a
    silence was bad) and the new sample is accepted. So one bad sample costs one sample, and a bad
    reference costs one good sample, never a lock-out.
    """

    def __init__(self, limits: dict[str, tuple[float, float]], period_s: float = 1e-3, slack_quanta: float = 4.0):
        self.limits = tuple((f, rate, slack_quanta * q) for f, (rate, q) in limits.items())
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        """Forget the reference (after a silence the first sample is taken as it is)."""
        self._ref = None
        self._cand = None
        self.rejected = 0

    def _jump(self, a, b, dt_s: float) -> str | None:
        for f, rate, slack in self.limits:
            d = abs(getattr(b, f) - getattr(a, f))
            limit = rate * dt_s + slack
            if d > limit:
                return rate_text(f, d, dt_s, limit)
        return None

    def check(self, s, elapsed_s: float) -> str | None:
        """None if `s` is plausible after the last accepted sample `elapsed_s` ago, else why not."""
        dt = max(elapsed_s, self.period_s)
        if self._ref is None:
            self._ref, self._cand = s, None
            return None
        why = self._jump(self._ref, s, dt)
        if why is None or (self._cand is not None and self._jump(self._cand, s, self.period_s) is None):
            self._ref, self._cand = s, None
            return None
        self._cand = s
        self.rejected += 1
        return why


class RejectionDigest:
    """Rejected frames aggregated for the log: counts per reason over an interval plus the first
    `sample_max` raw frames of it. `add()` is O(1) and allocation-free beyond the bounded sample, so a
    flood of junk never floods the log queue (the loop writes one record per interval, `take()`).
    Pure: the caller passes the time."""

    def __init__(self, interval_ns: int = 1_000_000_000, sample_max: int = 8):
        self.interval_ns, self.sample_max = interval_ns, sample_max
        self.counts: dict[str, int] = {}
        self.sample: list[dict] = []
        self.start_ns: int | None = None
        self.total = 0

    def add(self, reason: str, now_ns: int, frame_id=None, data=None, text: str = "") -> None:
        if self.start_ns is None:
            self.start_ns = now_ns
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.total += 1
        if len(self.sample) < self.sample_max:
            self.sample.append({"reason": reason, "arbitration_id": frame_id if type(frame_id) is int else None,
                                "data": bytes(data).hex() if isinstance(data, (bytes, bytearray)) else None,
                                "text": text[:200]})

    def take(self, now_ns: int, force: bool = False) -> dict | None:
        """The digest record of the interval when it is over (or `force`), else None; then starts anew."""
        if self.start_ns is None or (not force and now_ns - self.start_ns < self.interval_ns):
            return None
        n = sum(self.counts.values())
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        rec = {"level": "warning", "kind": "rejected_frames", "code": "digest",
               "message": f"{n} frames rejected in {(now_ns - self.start_ns) / 1e9:.2f} s: {parts}",
               "counters": dict(self.counts), "interval_s": (now_ns - self.start_ns) / 1e9,
               "sample": self.sample}
        self.counts, self.sample, self.start_ns = {}, [], None
        return rec
