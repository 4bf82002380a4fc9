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
    """ISO 8608 random road as a seeded sum of sinusoids, driven at a constant speed.

    G_d(n) = G_d(n0) (n/n0)^-2 over spatial frequencies [n_min, n_max] (cycles/m), split into
    `n_terms` equal bands; amplitude of band i is sqrt(2 G_d(n_i) dn), phases uniform from `seed`.
    A sum of hundreds of sines is too slow to evaluate per sub-step in Python, so the profile is
    tabulated with numpy on a time grid (`table_dt_s`, 0.5 ms: the RK4 stage times of a 1 ms step) in
    blocks and interpolated linearly between grid points; times on the grid get the exact sum.
    """

    name = "iso8608"
    _BLOCK = 8192

    def __init__(self, road_class: str = "C", speed_mps: float = 45.0 * KMH, seed: int = 1,
                 n_min: float = 0.011, n_max: float = 2.83, n_terms: int = 200,
                 table_dt_s: float = 5e-4, fade_in_s: float = 0.5):
        cls = road_class.upper()
        if cls not in ISO8608_GD_N0:
            raise ValueError(f"ISO 8608 class must be one of {', '.join(ISO8608_GD_N0)}, not {road_class!r}")
        self.road_class, self.speed_mps, self.seed = cls, float(speed_mps), int(seed)
        self.n_min, self.n_max, self.n_terms = n_min, n_max, n_terms
        self.table_dt_s, self.fade_in_s = table_dt_s, fade_in_s
        rng = np.random.default_rng(self.seed)
        edges = np.linspace(n_min, n_max, n_terms + 1)
        n = 0.5 * (edges[1:] + edges[:-1])
        dn = edges[1] - edges[0]
        gd = ISO8608_GD_N0[cls] * (n / ISO8608_N0) ** -2
        self._amp = np.sqrt(2.0 * gd * dn)
        self._w = 2.0 * np.pi * n * self.speed_mps          # rad/s at the vehicle speed
        self._phase = rng.uniform(0.0, 2.0 * np.pi, n_terms)
        self._z0 = float(np.sin(self._phase) @ self._amp)
        self._blocks: dict[int, tuple[list, list]] = {}

    def _block(self, b: int) -> tuple[list, list]:
        blk = self._blocks.get(b)
        if blk is None:
            n = self._BLOCK + 1
            t0 = b * self._BLOCK * self.table_dt_s
            # e^{i(w t + phase)} on the uniform grid by repeated rotation: a complex product per point
            # instead of a sin and a cos (several times cheaper; rounding drift over a block ~1e-12)
            rot = np.empty((n, self._w.size), dtype=complex)
            rot[0] = np.exp(1j * (self._w * t0 + self._phase))
            rot[1:] = np.exp(1j * self._w * self.table_dt_s)
            np.cumprod(rot, axis=0, out=rot)
            t = t0 + np.arange(n) * self.table_dt_s
            z, dz = self._finish(t, rot.imag @ self._amp, rot.real @ (self._amp * self._w))
            blk = (z.tolist(), dz.tolist())      # list indexing returns Python floats, cheaply
            if len(self._blocks) > 64:          # bounded memory on long runs
                self._blocks.pop(next(iter(self._blocks)))
            self._blocks[b] = blk
        return blk

    def eval_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact profile (z_r, dz_r) at the times t (vectorised), with a smooth fade-in from 0."""
        t = np.asarray(t, dtype=float)
        arg = np.outer(t, self._w) + self._phase
        return self._finish(t, np.sin(arg) @ self._amp, np.cos(arg) @ (self._amp * self._w))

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
        b, j = divmod(i, self._BLOCK)
        z, dz = self._block(b)
        if frac == 0.0:
            return z[j], dz[j]
        return z[j] + frac * (z[j + 1] - z[j]), dz[j] + frac * (dz[j + 1] - dz[j])

    def describe(self) -> dict:
        return {"kind": self.name, "class": self.road_class, "speed_mps": self.speed_mps,
                "seed": self.seed, "n_min": self.n_min, "n_max": self.n_max, "n_terms": self.n_terms}


def road_from_dict(d: dict) -> Road:
    """Build a road from a scenario's [road] table. Raises ValueError naming the bad key."""
    d = dict(d)
    kind = str(d.pop("kind", "bump")).lower()
    builders = {
        "flat": (FlatRoad, set()),
        "bump": (BumpRoad, {"height_m", "length_m", "speed_mps", "start_s"}),
        "sine": (SineRoad, {"amplitude_m", "frequency_hz", "phase_rad"}),
        "iso8608": (IsoRoad, {"road_class", "speed_mps", "seed", "n_min", "n_max", "n_terms"}),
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
