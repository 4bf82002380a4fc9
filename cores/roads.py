"""Road profiles: the paper's bump (eq. 43), a sine, and seeded ISO 8608 random roads.

Contract: every road is a pure function of time, `road.at(t_s) -> (z_r_m, dz_r_mps)`, deterministic for a
given construction (random roads take a seed). Time starts at 0 at the beginning of the run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KMH = 1.0 / 3.6

# ISO 8608 displacement PSD at n0 = 0.1 cycles/m, m^3, geometric mean of each class.
ISO8608_GD_N0 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}
ISO8608_N0 = 0.1


class Road:
    name = "road"

    def at(self, t_s: float) -> tuple[float, float]:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": self.name}


@dataclass
class FlatRoad(Road):
    name = "flat"

    def at(self, t_s: float) -> tuple[float, float]:
        return 0.0, 0.0


@dataclass
class BumpRoad(Road):
    """Paper eq. 43: z_r = h/2 (1 - cos(2 pi V t / l)) for start <= t <= start + l/V, else 0."""

    height_m: float = 0.1
    length_m: float = 5.0
    speed_mps: float = 45.0 * KMH
    start_s: float = 0.0
    name = "bump"

    def at(self, t_s: float) -> tuple[float, float]:
        tau = t_s - self.start_s
        dur = self.length_m / self.speed_mps
        if tau < 0.0 or tau > dur:
            return 0.0, 0.0
        w = 2.0 * math.pi * self.speed_mps / self.length_m
        return 0.5 * self.height_m * (1.0 - math.cos(w * tau)), 0.5 * self.height_m * w * math.sin(w * tau)

    def describe(self) -> dict:
        return {"kind": self.name, "height_m": self.height_m, "length_m": self.length_m,
                "speed_mps": self.speed_mps, "start_s": self.start_s}


@dataclass
class SineRoad(Road):
    amplitude_m: float = 0.01
    frequency_hz: float = 1.5
    phase_rad: float = 0.0
    name = "sine"

    def at(self, t_s: float) -> tuple[float, float]:
        w = 2.0 * math.pi * self.frequency_hz
        a = w * t_s + self.phase_rad
        return self.amplitude_m * math.sin(a), self.amplitude_m * w * math.cos(a)

    def describe(self) -> dict:
        return {"kind": self.name, "amplitude_m": self.amplitude_m,
                "frequency_hz": self.frequency_hz, "phase_rad": self.phase_rad}


class IsoRoad(Road):
    """ISO 8608 random road, seeded, driven at a constant speed.

    Displacement PSD G_d(n) = G_d(n0) (n/n0)^-2 on [n_min, n_max] cycles/m. The profile is a sum of
    harmonics of one long period (`period_samples` x `table_dt_s`, 131 s by default: 1640 m at 45 km/h)
    with amplitudes sqrt(2 G_d(n_k) dn) and uniform random phases from `seed`: thousands of components,
    synthesised at once by an inverse FFT onto a time grid of `table_dt_s` (0.5 ms: the RK4 stage times of
    a 1 ms step), so a lookup costs a list index. Times on the grid get the exact sum; between grid points
    the profile is interpolated linearly. The road repeats after one period.
    """

    name = "iso8608"

    def __init__(self, road_class: str = "C", speed_mps: float = 45.0 * KMH, seed: int = 1,
                 n_min: float = 0.011, n_max: float = 2.83, table_dt_s: float = 5e-4,
                 period_samples: int = 1 << 18, fade_in_s: float = 0.5):
        cls = str(road_class).upper()
        if cls not in ISO8608_GD_N0:
            raise ValueError(f"ISO 8608 class must be one of {', '.join(ISO8608_GD_N0)}, not {road_class!r}")
        if not (0 < n_min < n_max) or speed_mps <= 0:
            raise ValueError("need 0 < n_min < n_max and speed_mps > 0")
        self.road_class, self.speed_mps, self.seed = cls, float(speed_mps), int(seed)
        self.n_min, self.n_max = float(n_min), float(n_max)
        self.table_dt_s, self.fade_in_s = float(table_dt_s), float(fade_in_s)
        N = int(period_samples)
        self.period_s = N * self.table_dt_s
        k = np.arange(1, N // 2)
        f = k / self.period_s                       # temporal frequencies, Hz
        n = f / self.speed_mps                      # spatial frequencies, cycles/m
        keep = (n >= self.n_min) & (n <= self.n_max)
        k, f, n = k[keep], f[keep], n[keep]
        if k.size == 0:
            raise ValueError("no harmonic falls in [n_min, n_max]: lengthen period_samples or change the speed")
        dn = 1.0 / (self.period_s * self.speed_mps)
        gd = ISO8608_GD_N0[cls] * (n / ISO8608_N0) ** -2
        self._k = k
        self._amp = np.sqrt(2.0 * gd * dn)
        self._w = 2.0 * np.pi * f
        self._phase = np.random.default_rng(self.seed).uniform(0.0, 2.0 * np.pi, k.size)
        self.n_terms = int(k.size)
        # irfft: x[m] = (1/N) sum_k X_k e^{i 2 pi k m / N} over the full spectrum = sum_k A_k cos(...)
        # with X_k = (N/2) A_k e^{i phi}; sin(w t + phi) = cos(w t + phi - pi/2)
        spec = np.zeros(N // 2 + 1, dtype=complex)
        spec[k] = 0.5 * N * self._amp * np.exp(1j * (self._phase - 0.5 * np.pi))
        z = np.fft.irfft(spec, N)
        spec[k] = 0.5 * N * self._amp * self._w * np.exp(1j * self._phase)
        dz = np.fft.irfft(spec, N)
        self._z0 = float(z[0])
        self._N = N
        self._z = (z - self._z0).tolist()         # unfaded; list indexing returns Python floats cheaply
        self._dz = dz.tolist()

    def eval_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact profile (z_r, dz_r) at the times t by direct summation (slow: for tests and checks)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        z = np.empty_like(t)
        dz = np.empty_like(t)
        for i in range(0, t.size, 256):
            arg = np.outer(t[i:i + 256], self._w) + self._phase
            z[i:i + 256] = np.sin(arg) @ self._amp
            dz[i:i + 256] = np.cos(arg) @ (self._amp * self._w)
        return self._finish(t, z, dz)

    def _finish(self, t, z, dz):
        z = z - self._z0                        # start at z_r(0) = 0
        if self.fade_in_s > 0:
            # C1 fade-in so that the car does not start with a step in road height or slope
            u = np.clip(t / self.fade_in_s, 0.0, 1.0)
            f = u * u * (3.0 - 2.0 * u)
            df = np.where(u < 1.0, 6.0 * u * (1.0 - u) / self.fade_in_s, 0.0)
            dz = f * dz + df * z
            z = f * z
        return z, dz

    def at(self, t_s: float) -> tuple[float, float]:
        if t_s <= 0.0:
            return 0.0, 0.0
        x = t_s / self.table_dt_s
        i = int(x)
        frac = x - i
        if frac > 1.0 - 1e-9:
            i, frac = i + 1, 0.0
        elif frac < 1e-9:
            frac = 0.0
        N, zt, dzt = self._N, self._z, self._dz
        j = i % N
        z, dz = zt[j], dzt[j]
        if frac != 0.0:
            j1 = (j + 1) % N
            z += frac * (zt[j1] - z)
            dz += frac * (dzt[j1] - dz)
        if t_s < self.fade_in_s:               # the same C1 fade-in as _finish, on one point
            u = t_s / self.fade_in_s
            f = u * u * (3.0 - 2.0 * u)
            dz = f * dz + 6.0 * u * (1.0 - u) / self.fade_in_s * z
            z = f * z
        return z, dz

    def describe(self) -> dict:
        return {"kind": self.name, "class": self.road_class, "speed_mps": self.speed_mps, "seed": self.seed,
                "n_min": self.n_min, "n_max": self.n_max, "n_terms": self.n_terms, "period_s": self.period_s}


def road_from_dict(d: dict) -> Road:
    """Build a road from a scenario's [road] table. Raises ValueError naming the bad key."""
    d = dict(d)
    kind = str(d.pop("kind", "bump")).lower()
    builders = {
        "flat": (FlatRoad, set()),
        "bump": (BumpRoad, {"height_m", "length_m", "speed_mps", "start_s"}),
        "sine": (SineRoad, {"amplitude_m", "frequency_hz", "phase_rad"}),
        "iso8608": (IsoRoad, {"road_class", "speed_mps", "seed", "n_min", "n_max"}),
    }
    if kind == "iso":
        kind = "iso8608"
    if "class" in d:
        d["road_class"] = d.pop("class")
    if "speed_kmh" in d:
        d["speed_mps"] = float(d.pop("speed_kmh")) * KMH
    if kind not in builders:
        raise ValueError(f"road.kind must be one of {', '.join(builders)}, not {kind!r}")
    cls, allowed = builders[kind]
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"road.{unknown[0]} is not a parameter of a {kind} road (known: {', '.join(sorted(allowed)) or 'none'})")
    try:
        return cls(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"road ({kind}): {exc}") from None
