"""The rig's report: load each controller run's logs, compute the figures every tool reports, print a
terminal table and write `report.html` with PNG figures after the paper's Figs. 2, 4-8.

Input layout (written by `mrd-rig`): `logs/<run-id>/<controller>/` holding `plant.mcap` (`/plant/truth`,
one message per 1 ms sample), `controller.mcap` (`/controller/step`, one per answered sample),
`controller-summary.json` and `plant-summary.json` (the processes' exit summaries).

Contracts:
- `load_run` never raises for a missing, empty, truncated or damaged file: it reads what is readable and
  says what was not in `RunData.missing` (one line each). Time base: plant time `t_s` of each sample.
- Controller steps are aligned to plant samples by sample index (see `align_steps`); estimates are held
  from one step to the next, NaN before the first step.
- `run_metrics`, `format_table` and the figure functions are pure apart from the PNG they are asked to
  write; SI units throughout, latencies in microseconds as the summaries give them.
- Matplotlib runs with the Agg backend (no display needed); importing this module selects nothing
  globally, the figures are drawn on `matplotlib.figure.Figure` objects.
"""
from __future__ import annotations

import html
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from mrd import cli, logschemas
from mrd.params import CONTROL_PERIOD_S, G_MPS2, PAPER, QuarterCarParams, with_overrides
from tools.sim import Series, metrics

PLANT_LOG = "plant.mcap"
CONTROLLER_LOG = "controller.mcap"
CONTROLLER_SUMMARY = "controller-summary.json"
PLANT_SUMMARY = "plant-summary.json"
TOPIC_TRUTH = "/plant/truth"
TOPIC_STEP = "/controller/step"
COUNTER_MODULUS = 16                       # the DBC's 4-bit sample alive counter
CONTROLLER_ORDER = ("adaptive", "adaptive-ce", "frozen", "gradient", "passive", "skyhook")
CASE1_AMPLITUDE_M, CASE1_OMEGA_RAD_S = 0.1, 6.0   # paper Case 1 motion z_def = 0.1 sin 6t
FIG2_CURRENTS_A = (0.0, 0.5, 1.0, 1.5, 2.0)
PERCENTILE_KEYS = ("p50_us", "p99_us", "p999_us", "max_us")
TABLE_WIDTH = 100


# ------------------------------------------------------------------------------------------------ data

@dataclass
class RunData:
    """One controller run, plant truth and controller steps on the plant's sample grid.

    All per-sample arrays have length n (the readable plant samples, sorted by sample index); SI units.
    `theta_hat` (n, 3) is [y_I, c0, k0], `W_hat` (n, 4) is [W1_1, W1_2, W1_3, W2]: the estimate of the
    last controller step that answered a sample <= this one (NaN before the first step, and W_hat
    NaN throughout for baselines). `latency_ns` has one entry per controller step (NaN when not logged).
    `missing` says, one line each, what could not be read; empty when everything was there.
    """

    controller: str
    sample: np.ndarray
    t_s: np.ndarray
    z_s_m: np.ndarray
    ddz_s_mps2: np.ndarray
    z_def_m: np.ndarray
    v_def_mps: np.ndarray
    f_mr_n: np.ndarray
    tyre_load_n: np.ndarray
    z_r_m: np.ndarray
    current_applied_a: np.ndarray
    current_cmd_a: np.ndarray
    theta_hat: np.ndarray
    W_hat: np.ndarray
    latency_ns: np.ndarray = field(default_factory=lambda: np.empty(0))
    steps: int = 0
    controller_summary: dict | None = None
    plant_summary: dict | None = None
    missing: list[str] = field(default_factory=list)
    source: str = ""
    dz_s_mps: np.ndarray | None = None        # body velocity (for s1)
    theta_true: np.ndarray | None = None      # (n, 3) true damper parameters per sample (they may drift)

    @property
    def n(self) -> int:
        return len(self.t_s)

    @property
    def has_damper_estimates(self) -> bool:
        return bool(np.isfinite(self.theta_hat).all(axis=1).any()) if self.n else False

    @property
    def has_control_estimates(self) -> bool:
        return bool(np.isfinite(self.W_hat).all(axis=1).any()) if self.n else False

    def final_theta_hat(self) -> tuple[float, float, float] | None:
        """The last finite damper estimate (from the steps, else the controller summary), or None."""
        return _last_finite(self.theta_hat, 3, self.controller_summary, "theta_hat")

    def final_W_hat(self) -> tuple[float, ...] | None:
        """The last finite control estimate, or None (baselines have none)."""
        return _last_finite(self.W_hat, 4, self.controller_summary, "W_hat")

    def estimate_moved(self) -> bool:
        """True when the damper estimate ever left its first logged value (adaptation was not frozen)."""
        ok = np.isfinite(self.theta_hat).all(axis=1)
        if ok.sum() < 2:
            return False
        th = self.theta_hat[ok]
        return bool(np.any(np.abs(th - th[0]) > 1e-9 * (1.0 + np.abs(th[0]))))

    def series(self) -> Series:
        """The same run as an `tools.sim.Series` (f_d_n is the true damper force, current the applied one)."""
        return Series(self.t_s, self.z_s_m, self.ddz_s_mps2, self.z_def_m, self.v_def_mps, self.f_mr_n,
                      self.tyre_load_n, self.z_r_m, self.current_applied_a, self.theta_hat, self.W_hat,
                      theta_true=self.theta_true, dz_s_mps=self.dz_s_mps)

    @classmethod
    def from_series(cls, controller: str, s: Series, current_cmd_a: np.ndarray | None = None,
                    controller_summary: dict | None = None, plant_summary: dict | None = None) -> "RunData":
        """RunData from an offline `Series` (one row per sample, sample index = row)."""
        n = len(s.t_s)
        cmd = np.asarray(current_cmd_a, float) if current_cmd_a is not None else np.asarray(s.current_a, float)
        return cls(controller, np.arange(n), *(np.asarray(a, float) for a in (
            s.t_s, s.z_s_m, s.ddz_s_mps2, s.z_def_m, s.v_def_mps, s.f_d_n, s.tyre_load_n, s.z_r_m, s.current_a)),
            cmd, np.asarray(s.theta, float), np.asarray(s.W, float), steps=n,
            controller_summary=controller_summary, plant_summary=plant_summary, source="tools.sim",
            dz_s_mps=None if s.dz_s_mps is None else np.asarray(s.dz_s_mps, float),
            theta_true=None if s.theta_true is None else np.asarray(s.theta_true, float))

    @classmethod
    def from_sim(cls, result) -> "RunData":
        """RunData from an `tools.sim.SimResult`: the offline run laid out as a rig run would be.

        Summaries are absent (no bus, no timing); the commanded current is the one the core sent.
        """
        s = result.series
        cmd = np.asarray(result.commands, float) if len(result.commands) == len(s.t_s) else None
        return cls.from_series(result.controller, s, cmd)


def _last_finite(a: np.ndarray, width: int, summary: dict | None, key: str):
    if a.ndim == 2 and len(a):
        ok = np.isfinite(a).all(axis=1)
        if ok.any():
            return tuple(float(v) for v in a[np.flatnonzero(ok)[-1]])
    fe = (summary or {}).get("final_estimates") or {}
    v = fe.get(key)
    if isinstance(v, list) and len(v) == width and all(isinstance(x, (int, float)) for x in v):
        return tuple(float(x) for x in v)
    return None


def _f(v) -> float:
    """A logged number; None (the writer's NaN/inf) and anything non-numeric become NaN."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _vec(v, n: int) -> list[float]:
    if isinstance(v, list) and len(v) == n:
        return [_f(x) for x in v]
    return [math.nan] * n


def _read_topic(path: Path, topic: str, what: str, missing: list[str]) -> list[tuple[int, dict]]:
    """(log_time_ns, message) of `topic` in file order; notes in `missing` what was absent or cut."""
    from mrd.mcaplog import LogError, LogReadReport, iter_log

    if not path.exists():
        missing.append(f"{what}: {path.name} is missing")
        return []
    rep = LogReadReport()
    out: list[tuple[int, dict]] = []
    try:
        for _, t_ns, msg in iter_log(path, [topic], report=rep):
            if isinstance(msg, dict):
                out.append((t_ns, msg))
    except LogError as e:
        missing.append(f"{what}: {e}")
        return out
    if rep.truncated:
        missing.append(f"{what}: {path.name} is truncated ({rep.error}); read {len(out)} {topic} messages")
    if not out:
        missing.append(f"{what}: {path.name} has no {topic} messages")
    return out


def _read_json(path: Path, what: str, missing: list[str]) -> dict | None:
    if not path.exists():
        missing.append(f"{what}: {path.name} is missing")
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        missing.append(f"{what}: {path.name} is unreadable ({type(e).__name__}: {e})")
        return None
    if not isinstance(d, dict):
        missing.append(f"{what}: {path.name} is not a JSON object")
        return None
    return d


def align_steps(counters: Iterable[int], log_time_ns: Iterable[int] | None = None,
                samples: Iterable | None = None, period_s: float = CONTROL_PERIOD_S) -> np.ndarray:
    """Sample index answered by each controller step, in step order.

    Exact when the steps carry a `sample` field (pass it as `samples`; None entries fall back). Otherwise
    the 4-bit alive counter is unwrapped: the first step answers sample `counter`, each next one
    `(counter - previous) mod 16` samples later (1..15; 0 means 16). When `log_time_ns` is given (real-time
    runs, where one sample is one period of wall time), a gap longer than the counter can tell is counted
    in whole counter turns from the elapsed time. Limits: a lockstep gap of more than 15 unanswered samples
    and an injected counter jump (which shifts the counter for good) each offset the later steps by a few
    samples, i.e. a few ms on the time axis; the final estimates do not depend on the alignment.
    """
    c = [int(v) for v in counters]
    n = len(c)
    out = np.empty(n, dtype=np.int64)
    t = list(log_time_ns) if log_time_ns is not None else None
    smp = list(samples) if samples is not None else [None] * n
    period_ns = period_s * 1e9
    prev = None
    for i in range(n):
        s = smp[i]
        if isinstance(s, int) and not isinstance(s, bool) and s >= 0:
            out[i] = s
        elif prev is None:
            out[i] = c[i] % COUNTER_MODULUS
        else:
            d = (c[i] - c[prev]) % COUNTER_MODULUS or COUNTER_MODULUS
            if t is not None:
                elapsed = (t[i] - t[prev]) / period_ns
                turns = max(0, int(round((elapsed - d) / COUNTER_MODULUS)))
                d += COUNTER_MODULUS * turns
            out[i] = out[prev] + d
        prev = i
    return out


def _hold(step_samples: np.ndarray, values: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """For each plant sample, the row of `values` of the last step with step_sample <= sample (NaN before)."""
    width = values.shape[1]
    res = np.full((len(samples), width), np.nan)
    if len(step_samples) == 0 or len(samples) == 0:
        return res
    order = np.argsort(step_samples, kind="stable")
    ss, vv = step_samples[order], values[order]
    idx = np.searchsorted(ss, samples, side="right") - 1
    ok = idx >= 0
    res[ok] = vv[idx[ok]]
    return res


def load_run(controller_dir: Path) -> RunData:
    """Read one controller run folder (see the module docstring); never raises for bad or absent files.

    The controller name is the folder name. Plant rows are sorted by their `sample` field (row order when
    absent); a realtime run's steps are aligned with help from their log times (see `align_steps`).
    """
    d = Path(controller_dir)
    missing: list[str] = []
    if not d.is_dir():
        missing.append(f"run folder {d} does not exist")
    truth = _read_topic(d / PLANT_LOG, TOPIC_TRUTH, "plant truth", missing)
    steps = [(t, logschemas.migrate_step(m)) for t, m in
             _read_topic(d / CONTROLLER_LOG, TOPIC_STEP, "controller steps", missing)]
    csum = _read_json(d / CONTROLLER_SUMMARY, "controller summary", missing)
    psum = _read_json(d / PLANT_SUMMARY, "plant summary", missing)

    rows = [m for _, m in truth]
    sample = np.array([m["sample"] if isinstance(m.get("sample"), int) else i for i, m in enumerate(rows)],
                      dtype=np.int64)
    order = np.argsort(sample, kind="stable")
    rows = [rows[i] for i in order]
    sample = sample[order]
    x = np.array([_vec(m.get("x"), 4) for m in rows]).reshape(-1, 4)

    def col(key: str) -> np.ndarray:
        return np.array([_f(m.get(key)) for m in rows], dtype=float)

    realtime = (psum or {}).get("mode") == "realtime"
    smsgs = [m for _, m in steps]
    step_sample = align_steps([m.get("counter", 0) if isinstance(m.get("counter"), int) else 0 for m in smsgs],
                              [t for t, _ in steps] if realtime else None,
                              [m.get("sample") for m in smsgs])
    theta = np.array([_vec(m.get("theta_hat"), 3) for m in smsgs]).reshape(-1, 3)
    W = np.array([_vec(m.get("W_hat"), 4) for m in smsgs]).reshape(-1, 4)
    lat = np.array([_f((m.get("timing") or {}).get("latency_ns")) if isinstance(m.get("timing"), dict)
                    else math.nan for m in smsgs], dtype=float)
    return RunData(
        controller=d.name, sample=sample, t_s=col("t_s"), z_s_m=x[:, 0].copy(), ddz_s_mps2=col("ddz_s_mps2"),
        z_def_m=col("z_def_m"), v_def_mps=col("v_def_mps"), f_mr_n=col("f_mr_n"), tyre_load_n=col("tyre_load_n"),
        z_r_m=col("z_r_m"), current_applied_a=col("current_applied_a"), current_cmd_a=col("current_cmd_a"),
        theta_hat=_hold(step_sample, theta, sample), W_hat=_hold(step_sample, W, sample),
        latency_ns=lat, steps=len(smsgs), controller_summary=csum, plant_summary=psum, missing=missing,
        source=str(d), dz_s_mps=x[:, 1].copy(),
        theta_true=(np.array([_vec(m.get("damper_theta"), 3) for m in rows]).reshape(-1, 3)
                    if rows and all("damper_theta" in m for m in rows) else None))


def controller_sort_key(name: str) -> tuple[int, str]:
    """The paper's order first (adaptive, gradient, passive, skyhook), any other name after, by name."""
    return (CONTROLLER_ORDER.index(name) if name in CONTROLLER_ORDER else len(CONTROLLER_ORDER), name)


def load_runs(run_dir: Path) -> dict[str, RunData]:
    """Every controller subfolder of `run_dir` that holds a log or a summary, in `controller_sort_key` order."""
    names = (PLANT_LOG, CONTROLLER_LOG, CONTROLLER_SUMMARY, PLANT_SUMMARY)
    dirs = [p for p in Path(run_dir).iterdir() if p.is_dir() and any((p / f).exists() for f in names)]
    return {p.name: load_run(p) for p in sorted(dirs, key=lambda p: controller_sort_key(p.name))}


# ------------------------------------------------------------------------------------------------ metrics

def percentiles_us(summary: dict | None, key: str) -> dict[str, float | None]:
    """{p50_us, p99_us, p999_us, max_us} of `summary[key]`; None for any figure not given."""
    h = (summary or {}).get(key) or {}
    return {k: (float(h[k]) if isinstance(h.get(k), (int, float)) else None) for k in PERCENTILE_KEYS}


def latency_percentiles_us(latency_ns: np.ndarray) -> dict[str, float | None]:
    """p50/p99/p99.9/max in us of the finite entries of `latency_ns` (None each when there are none)."""
    v = np.asarray(latency_ns, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return dict.fromkeys(PERCENTILE_KEYS)
    p = np.percentile(v, [50, 99, 99.9]) / 1e3
    return {"p50_us": round(float(p[0]), 1), "p99_us": round(float(p[1]), 1), "p999_us": round(float(p[2]), 1),
            "max_us": round(float(v.max()) / 1e3, 1)}


def run_metrics(run: RunData, params: QuarterCarParams = PAPER) -> dict:
    """The keys of `tools.sim.metrics` (computed by it) plus, from the summaries:

    latency_us: controller sample-complete -> command-sent {p50_us, p99_us, p999_us, max_us} (from the
        logged step timing when the summary is absent); round_trip_us: the plant's sample -> command round
        trip, same keys; late_share: commands after the next sample was due / samples (None if unknown);
        faults_seen: {rejection reason: count, ..., "safe_entries": n} as the controller counted them
        (None without a controller summary); faults_injected: {kind: count} from the plant (None if unknown).
    A run without plant samples gives NaN for the plant figures. `params` must be the plant's parameters
    (the truth the estimates are compared with).
    """
    if run.n:
        s = run.series()
    else:
        nan1, nan3, nan4 = np.full(1, np.nan), np.full((1, 3), np.nan), np.full((1, 4), np.nan)
        s = Series(*([nan1] * 9), nan3, nan4)
    th = run.final_theta_hat() or (math.nan,) * 3
    Th = run.final_W_hat() or ()
    m = metrics(s, params, theta=th, W=Th)
    csum, psum = run.controller_summary, run.plant_summary
    lat = percentiles_us(csum, "latency_us")
    if all(v is None for v in lat.values()):
        lat = latency_percentiles_us(run.latency_ns)
    m["latency_us"] = lat
    m["round_trip_us"] = percentiles_us(psum, "round_trip_us")
    ls = (psum or {}).get("late_share")
    m["late_share"] = float(ls) if isinstance(ls, (int, float)) else None
    if csum is None:
        m["faults_seen"] = None
    else:
        rej = csum.get("rejections") or {}
        seen = {str(k): int(v) for k, v in rej.items() if isinstance(v, (int, float)) and v}
        seen["safe_entries"] = int((csum.get("counters") or {}).get("safe_entries") or 0)
        m["faults_seen"] = seen
    fi = (psum or {}).get("faults_injected")
    m["faults_injected"] = ({str(k): v for k, v in fi.items() if isinstance(v, (int, float))}
                            if isinstance(fi, dict) else None)
    return m


# ------------------------------------------------------------------------------------------------ table

def _num(v, fmt: str, width: int) -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        return "n/a".rjust(width)
    return format(v, fmt).rjust(width)


def _err_pct(est: dict | None, truth: dict | None, key: str) -> float:
    try:
        e, t = float(est[key]), float(truth[key])
        return 100.0 * (e - t) / t
    except (TypeError, KeyError, ValueError, ZeroDivisionError):
        return math.nan


def _pct(v: float, width: int) -> str:
    if not math.isfinite(v):
        return "n/a".rjust(width)
    a = abs(v)
    s = (f"{v:+.3f}" if round(a, 3) < 10 else f"{v:+.2f}" if round(a, 2) < 100 else f"{v:+.1f}"
         if round(a, 1) < 1e4 else f"{v:+.0e}")
    return s.rjust(width)


def faults_seen_text(seen: dict | None) -> str:
    """'rejected/safe' counts, e.g. '23/1'; 'n/a' when unknown."""
    if not isinstance(seen, dict):
        return "n/a"
    safe = int(seen.get("safe_entries", 0))
    rej = sum(int(v) for k, v in seen.items() if k != "safe_entries")
    return f"{rej}/{safe}"


_COLS = (  # header line 1, line 2, width
    ("controller", "", 11), ("peak|z_s|", "m", 9), ("RMS acc", "m/s^2", 7), ("tyre", "ratio", 5),
    ("travel", "ratio", 6), ("y_I err", "%", 7), ("c0 err", "%", 7), ("k0 err", "%", 7), ("W2_hat", "", 7),
    ("lat p50", "us", 7), ("lat p99", "us", 7), ("faults", "rej/safe", 8),
)


def format_table(results: dict[str, dict], params: QuarterCarParams = PAPER) -> str:
    """The terminal table, one row per controller (in `results` order), at most 100 columns wide.

    Columns: peak |z_s| (m), RMS body acceleration (m/s^2), max tyre-load ratio |F_t + F_b| / ((m_s + m_us) g)
    (road holding needs < 1), max travel ratio |z_def| / z_max (needs <= 1), damper estimate errors against
    truth (%), final W2_hat, controller latency p50/p99 (us), faults seen (rejected frames / safe-state
    entries). A result holding "error" prints that instead of figures; unknown figures print n/a.
    """
    head1 = " ".join(h.rjust(w) if i else h.ljust(w) for i, (h, _, w) in enumerate(_COLS))
    head2 = " ".join(h.rjust(w) if i else h.ljust(w) for i, (_, h, w) in enumerate(_COLS))
    lines = [head1.rstrip(), head2.rstrip(), "-" * len(head1)]
    truth_W2 = params.control_truth()[3]
    for name, m in results.items():
        label = name[:11].ljust(11)
        if not isinstance(m, dict) or ("error" in m and "peak_body_displacement_m" not in m):
            err = m.get("error") if isinstance(m, dict) else m
            lines.append(f"{label} error: {err}"[:TABLE_WIDTH])
            continue
        de, dt = m.get("damper_estimate"), m.get("damper_truth")
        ce = m.get("control_estimate") or []
        lat = m.get("latency_us") or {}
        w = [w for _, _, w in _COLS]
        cells = [label,
                 _num(m.get("peak_body_displacement_m"), ".4f", w[1]),
                 _num(m.get("rms_body_acceleration_mps2"), ".3f", w[2]),
                 _num(m.get("max_tyre_load_ratio"), ".3f", w[3]),
                 _num(m.get("max_travel_ratio"), ".3f", w[4]),
                 *(_pct(_err_pct(de, dt, k), w[5]) for k in ("y_I", "c0", "k0")),
                 _num(ce[3] if len(ce) == 4 else None, ".4f", w[8]),
                 _num(lat.get("p50_us"), ".1f", w[9]),
                 _num(lat.get("p99_us"), ".1f", w[10]),
                 faults_seen_text(m.get("faults_seen")).rjust(w[11])]
        lines.append(" ".join(cells).rstrip())
    d = params.damper
    lines.append(f"truth: y_I {d.y_I:g} N/A, c0 {d.c0:g} Ns/m, k0 {d.k0:g} N/m, W2 {truth_W2:.4f}; "
                 "tyre and travel need < 1")
    return "\n".join(lines)


def format_regulation_table(results: dict[str, dict]) -> str:
    """What the law regulates and what adaptation buys, one row per controller: RMS s1 (m/s), RMS and peak
    |z_s| (m), max tyre-load and travel ratios, and the damper estimate's tracking of the (possibly
    drifting) truth after `tools.sim.TRACK_AFTER_S`: max error (%) and lag (s) for y_I and c0."""
    cols = (("controller", 11), ("RMS s1", 8), ("RMS z_s", 8), ("peak z_s", 8), ("tyre", 6), ("travel", 6),
            ("y_I max%", 8), ("y_I lag", 7), ("c0 max%", 8), ("c0 lag", 7))
    units = ("", "m/s", "m", "m", "ratio", "ratio", "after", "s", "after", "s")
    lines = [" ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(cols)).rstrip(),
             " ".join(u.rjust(w) if i else u.ljust(w) for i, ((_, w), u) in enumerate(zip(cols, units))).rstrip()]
    lines.append("-" * len(lines[0]))
    for name, m in results.items():
        if not isinstance(m, dict) or "peak_body_displacement_m" not in m:
            continue
        tk = m.get("damper_tracking") or {}
        mx, lag = tk.get("max_err_pct") or {}, tk.get("lag_s") or {}
        w = [w for _, w in cols]
        cells = [name[:11].ljust(11), _num(m.get("rms_s1_mps"), ".4f", w[1]),
                 _num(m.get("rms_body_displacement_m"), ".4f", w[2]),
                 _num(m.get("peak_body_displacement_m"), ".4f", w[3]), _num(m.get("max_tyre_load_ratio"), ".3f", w[4]),
                 _num(m.get("max_travel_ratio"), ".3f", w[5]), _num(mx.get("y_I"), ".2f", w[6]),
                 _num(lag.get("y_I"), ".2f", w[7]), _num(mx.get("c0"), ".2f", w[8]), _num(lag.get("c0"), ".2f", w[9])]
        lines.append(" ".join(cells).rstrip())
    lines.append("s1 = Lambda z_s + dz_s/dt; tracking after 10 s against the truth at each instant; "
                 "lag: delay that best aligns estimate and truth (n/a: truth constant)")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ figures

@dataclass
class FigureResult:
    """One figure: `path` is None when it was skipped, and `note` then says why."""

    name: str
    title: str
    caption: str
    path: Path | None = None
    note: str = ""


COLORS = {"adaptive": "tab:blue", "gradient": "tab:orange", "passive": "tab:green", "skyhook": "tab:red",
          "adaptive-ce": "tab:purple", "frozen": "tab:gray"}
_EXTRA_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "gold", "black")


def color_of(name: str, names: list[str]) -> str:
    """A fixed colour per controller, the same in every figure."""
    if name in COLORS:
        return COLORS[name]
    others = [n for n in names if n not in COLORS]
    return _EXTRA_COLORS[others.index(name) % len(_EXTRA_COLORS)] if name in others else "black"


def _figure(nrows: int = 1, ncols: int = 1, height: float = 4.0, sharex: bool = False):
    from matplotlib.figure import Figure

    # 150 dpi: 1350 px wide PNGs, shown at the page width (<= 1200 px), so 10 pt text stays crisp and
    # legible on a laptop screen, and the same files are fit for a paper
    fig = Figure(figsize=(9.0, height), dpi=150, layout="constrained")
    axs = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axs


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def case1_motion(n: int = 629) -> tuple[np.ndarray, np.ndarray]:
    """One period of the paper's Case 1 piston motion: z = 0.1 sin 6t, v = 0.6 cos 6t (m, m/s)."""
    t = np.linspace(0.0, 2 * math.pi / CASE1_OMEGA_RAD_S, n)
    return (CASE1_AMPLITUDE_M * np.sin(CASE1_OMEGA_RAD_S * t),
            CASE1_AMPLITUDE_M * CASE1_OMEGA_RAD_S * np.cos(CASE1_OMEGA_RAD_S * t))


def model_force_n(params: QuarterCarParams, current_a: float, z: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The hyperbolic model force (N) along a motion, evaluated by `cores.plant.damper_force`."""
    from cores.plant import damper_force

    return np.array([damper_force(params, current_a, float(zi), float(vi)) for zi, vi in zip(z, v)])


def fig_force_velocity_model(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Paper Fig. 2: force-velocity loops of the hyperbolic model at 0, 0.5, 1, 1.5, 2 A (needs no run)."""
    res = FigureResult("fig2_force_velocity_model", "Hyperbolic damper model (after paper Fig. 2)",
                       "Force-velocity loops of the hyperbolic MR-damper model F = y_I I tanh(c1 v + k1 z) + "
                       "c0 v + k0 z with the true parameters, for the paper's Case 1 motion z = 0.1 sin 6t "
                       "(v = 0.6 cos 6t), at coil currents " + ", ".join(f"{i:g}" for i in FIG2_CURRENTS_A)
                       + " A. The loops open with current: the hysteresis the model describes. Paper: Fig. 2.")
    z, v = case1_motion()
    fig, axs = _figure()
    ax = axs[0, 0]
    for i in FIG2_CURRENTS_A:
        ax.plot(v, model_force_n(params, i, z, v), label=f"I = {i:g} A")
    ax.set_xlabel("piston velocity v_def (m/s)")
    ax.set_ylabel("damper force F_mr (N)")
    ax.set_title(res.title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    res.path = _save(fig, path)
    return res


def fig_force_velocity_estimate(runs: dict[str, RunData], path: Path,
                                params: QuarterCarParams = PAPER) -> FigureResult:
    """Paper Fig. 4: the model with each run's final damper estimate against the true model (Case 1, 2 A)."""
    cur = params.i_max
    res = FigureResult("fig4_force_velocity_estimate", "Estimated vs nominal damper model (after paper Fig. 4)",
                       f"Force-velocity curve of the hyperbolic model for the Case 1 motion z = 0.1 sin 6t at "
                       f"I = {cur:g} A: with the true parameters (black) and with each run's final damper "
                       "estimate [y_I, c0, k0] (c1, k1 known). Runs whose estimate never left its initial value "
                       "(adaptation frozen for lack of excitation) are left out. Paper: Fig. 4 (estimated vs "
                       "nominal velocity-force characteristic, gradient vs proposed estimator).")
    use = {n: r.final_theta_hat() for n, r in runs.items() if r.estimate_moved() and r.final_theta_hat()}
    frozen = [n for n, r in runs.items() if r.has_damper_estimates and not r.estimate_moved()]
    notes = []
    if frozen:
        notes.append("estimate never moved (left out): " + ", ".join(frozen))
    if not use:
        res.note = "skipped: no run has a damper estimate that moved" + (f" ({notes[0]})" if notes else "")
        return res
    z, v = case1_motion()
    fig, axs = _figure(height=4.5)
    ax = axs[0, 0]
    ax.plot(v, model_force_n(params, cur, z, v), color="black", lw=3, alpha=0.5, label="nominal (true parameters)")
    names = list(runs)
    d = params.damper
    for n, th in use.items():
        p = with_overrides(params, damper_y_I=th[0], damper_c0=th[1], damper_k0=th[2])
        errs = ", ".join(f"{k} {100 * (e - t) / t:+.2f}%" for k, e, t in zip(("y_I", "c0", "k0"), th, d.theta()))
        ax.plot(v, model_force_n(p, cur, z, v), color=color_of(n, names), lw=1.2, ls="--", label=f"{n}: {errs}")
    ax.set_xlabel("piston velocity v_def (m/s)")
    ax.set_ylabel("damper force F_mr (N)")
    ax.set_title(res.title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    res.path = _save(fig, path)
    res.note = "; ".join(notes)
    return res


def _time_plot(runs: dict[str, RunData], path: Path, res: FigureResult, y: Callable[[RunData], np.ndarray],
               ylabel: str, limits: tuple[float, str] | None = None,
               extra: Callable | None = None) -> FigureResult:
    have = {n: r for n, r in runs.items() if r.n and np.isfinite(y(r)).any()}
    if not have:
        res.note = "skipped: no run has plant data"
        return res
    fig, axs = _figure()
    ax = axs[0, 0]
    names = list(runs)
    if extra is not None:
        extra(ax, have)
    for n, r in have.items():
        ax.plot(r.t_s, y(r), color=color_of(n, names), lw=1.2, label=n)
    if limits is not None:
        lim, text = limits
        for s in (1, -1):
            ax.axhline(s * lim, color="black", ls="--", lw=1, label=text if s == 1 else None)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(res.title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    res.path = _save(fig, path)
    return res


def fig_body_displacement(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Paper Fig. 5: body displacement z_s over time, every controller in one plot (road height in grey)."""
    res = FigureResult("fig5_body_displacement", "Body displacement (after paper Fig. 5)",
                       "Body (sprung-mass) displacement z_s over plant time for every controller run, with the "
                       "road height z_r in grey. Paper: Fig. 5 (vertical displacement, adaptive vs gradient "
                       "vs passive).")

    def road(ax, have):
        r = next(iter(have.values()))
        if np.isfinite(r.z_r_m).any() and np.nanmax(np.abs(r.z_r_m)) > 0:
            ax.plot(r.t_s, r.z_r_m, color="grey", lw=1, alpha=0.6, label="road z_r")

    return _time_plot(runs, path, res, lambda r: r.z_s_m, "body displacement z_s (m)", extra=road)


def fig_tyre_load(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Paper Fig. 7: dynamic tyre load F_t + F_b over time with the road-holding limit (m_s + m_us) g."""
    lim = (params.m_s + params.m_us) * G_MPS2
    res = FigureResult("fig7_tyre_load", "Dynamic tyre load (after paper Fig. 7)",
                       f"Dynamic tyre load F_t + F_b over plant time; the dashed lines are the road-holding "
                       f"limit +-(m_s + m_us) g = +-{lim:.0f} N (paper eq. 20: the wheel keeps contact while "
                       "|F_t + F_b| stays below it). Paper: Fig. 7.")
    return _time_plot(runs, path, res, lambda r: r.tyre_load_n, "dynamic tyre load F_t + F_b (N)",
                      (lim, "road-holding limit (m_s+m_us) g"))


def fig_suspension_travel(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Paper Fig. 8: suspension travel z_def over time with +-z_max."""
    res = FigureResult("fig8_suspension_travel", "Suspension travel (after paper Fig. 8)",
                       f"Suspension deflection z_def = z_s - z_us over plant time; the dashed lines are the "
                       f"allowed travel +-z_max = +-{params.z_max:g} m (paper eq. 21). Paper: Fig. 8 "
                       "(suspension space).")
    return _time_plot(runs, path, res, lambda r: r.z_def_m, "suspension travel z_def (m)",
                      (params.z_max, "travel limit z_max"))


def _drifting_truth(runs: dict[str, RunData]) -> RunData | None:
    """A run whose logged true damper parameters move by more than 0.1 % (the drift scenario), or None."""
    for r in runs.values():
        tt = r.theta_true
        if tt is not None and len(tt) and np.isfinite(tt).all() and np.any(np.ptp(tt, axis=0) > 1e-3 * np.abs(tt[0])):
            return r
    return None


def fig_damper_estimates(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Damper estimate over time, each entry divided by its true value (1 = truth), one subplot per entry."""
    res = FigureResult("damper_estimates", "Damper estimate relative to truth",
                       "Damper estimate theta_hat = [y_I, c0, k0] over plant time, each entry divided by its "
                       "true value (1 = truth, dashed). Baselines run the same estimator. The paper shows the "
                       "Case 1 result only through Fig. 4; SPEC section 3 gives the reference convergence.")
    have = {n: r for n, r in runs.items() if r.has_damper_estimates}
    if not have:
        res.note = "skipped: no run has damper estimates"
        return res
    truth = params.damper.theta()
    drift = _drifting_truth(have)
    if drift is not None:
        res.title = "Damper estimate and the drifting truth"
        res.caption = ("Damper estimate theta_hat = [y_I, c0, k0] over plant time for each controller (solid) "
                       "against the plant's true, drifting parameters (dashed black, from the plant log). "
                       "adaptive-ce feeds this estimate into the law; the other controllers run the same "
                       "estimator beside their law. The table above gives the tracking error after 10 s and "
                       "the lag.")
    fig, axs = _figure(3, 1, height=7.0, sharex=True)
    names = list(runs)
    units = ("N/A", "Ns/m", "N/m")
    for j, (lab, t) in enumerate(zip(("y_I", "c0", "k0"), truth)):
        ax = axs[j, 0]
        for n, r in have.items():
            ax.plot(r.t_s, r.theta_hat[:, j] / (1.0 if drift is not None else t), color=color_of(n, names),
                    lw=1.2, label=n)
        if drift is not None:
            ax.plot(drift.t_s, drift.theta_true[:, j], color="black", ls="--", lw=1.2, label="truth")
            ax.set_ylabel(f"{lab} ({units[j]})")
        else:
            ax.axhline(1.0, color="black", ls="--", lw=1)
            ax.set_ylabel(f"{lab}_hat / {lab}")
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_title(res.title)
    axs[0, 0].legend(fontsize=9)
    axs[-1, 0].set_xlabel("time t (s)")
    res.path = _save(fig, path)
    return res


def fig_control_estimates(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Control-law estimate W_hat over time against the true W, one subplot per entry."""
    res = FigureResult("control_estimates", "Control-law estimate vs truth (after paper Fig. 6)",
                       "Control-law estimate W_hat = [W1_1, W1_2, W1_3, W2] over plant time (solid) against "
                       "the true W (dashed). The baselines (passive, skyhook) have none. SPEC section 4: "
                       "with the paper's gains W_hat is not expected to reach the truth within a run; the "
                       "figure shows what happened. Paper: Fig. 6.")
    have = {n: r for n, r in runs.items() if r.has_control_estimates}
    if not have:
        res.note = "skipped: no run has control-law estimates (baselines only)"
        return res
    truth = params.control_truth()
    drift = _drifting_truth(runs)
    fig, axs = _figure(2, 2, height=6.0, sharex=True)
    names = list(runs)
    labels = ("W1_1 (N/m/kg)", "W1_2 (Ns/m/kg)", "W1_3 (N/m^3/kg)", "W2 (N/A/kg)")
    if drift is not None:
        th = drift.theta_true
        W_t = np.stack([-(params.k_s + th[:, 2]) / params.m_s, -(params.b_e + th[:, 1]) / params.m_s,
                        np.full(len(th), truth[2]), -th[:, 0] / params.m_s], axis=1)
    for j, (lab, t) in enumerate(zip(labels, truth)):
        ax = axs[j // 2, j % 2]
        for n, r in have.items():
            ax.plot(r.t_s, r.W_hat[:, j], color=color_of(n, names), lw=1.2, label=n)
        if drift is not None:
            ax.plot(drift.t_s, W_t[:, j], color="black", ls="--", lw=1, label="truth (drifting)")
        else:
            ax.axhline(t, color="black", ls="--", lw=1, label=f"truth {t:.4g}")
        ax.set_title(lab, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8.5)
    for ax in axs[-1]:
        ax.set_xlabel("time t (s)")
    fig.suptitle(res.title)
    res.path = _save(fig, path)
    return res


def fig_coil_current(runs: dict[str, RunData], path: Path, params: QuarterCarParams = PAPER) -> FigureResult:
    """Coil current over time: applied (solid) and commanded (thin), one subplot per controller."""
    res = FigureResult("coil_current", "Coil current",
                       f"Coil current over plant time, one panel per controller: the current applied to the "
                       f"damper (solid) and the last command the plant received (thin black), within 0..{params.i_max:g}"
                       " A. Saturation for most of a bump is expected (SPEC section 4). No paper counterpart.")
    have = {n: r for n, r in runs.items() if r.n and np.isfinite(r.current_applied_a).any()}
    if not have:
        res.note = "skipped: no run has plant data"
        return res
    fig, axs = _figure(len(have), 1, height=max(2.5, 1.6 * len(have) + 0.8), sharex=True)
    names = list(runs)
    for ax, (n, r) in zip(axs[:, 0], have.items()):
        ax.plot(r.t_s, r.current_applied_a, color=color_of(n, names), lw=1.2, label=f"{n}: applied")
        ax.plot(r.t_s, r.current_cmd_a, color="black", lw=0.6, alpha=0.7, label="commanded")
        ax.set_ylim(-0.1, params.i_max + 0.1)
        ax.set_ylabel("I (A)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8.5, loc="upper right")
    axs[0, 0].set_title(res.title)
    axs[-1, 0].set_xlabel("time t (s)")
    res.path = _save(fig, path)
    return res


#: (PNG file name, figure function), in report order
FIGURES: tuple[tuple[str, Callable[..., FigureResult]], ...] = (
    ("fig2_force_velocity_model.png", fig_force_velocity_model),
    ("fig4_force_velocity_estimate.png", fig_force_velocity_estimate),
    ("fig5_body_displacement.png", fig_body_displacement),
    ("fig7_tyre_load.png", fig_tyre_load),
    ("fig8_suspension_travel.png", fig_suspension_travel),
    ("damper_estimates.png", fig_damper_estimates),
    ("control_estimates.png", fig_control_estimates),
    ("coil_current.png", fig_coil_current),
)


def make_figures(runs: dict[str, RunData], out_dir: Path, params: QuarterCarParams = PAPER) -> list[FigureResult]:
    """Every figure of FIGURES into `out_dir`; a figure that fails is reported as skipped, not raised."""
    out = []
    for fname, f in FIGURES:
        try:
            out.append(f(runs, Path(out_dir) / fname, params))
        except Exception as e:  # noqa: BLE001 - one bad figure must not lose the report
            out.append(FigureResult(f.__name__, f.__name__, "", None, f"failed: {type(e).__name__}: {e}"))
    return out


# ------------------------------------------------------------------------------------------------ html

# The page fits a 1280 px laptop screen without horizontal scrolling (tests/test_report_browser.py checks
# it in headless Chromium): the results table takes the page width, its headers and the long cells wrap,
# and a narrower window scrolls the table inside its own box rather than cutting columns off.
_CSS = """body{font-family:sans-serif;max-width:1200px;margin:1.5em auto;padding:0 1em;color:#222}
.tablebox{max-width:100%;overflow-x:auto}
table{border-collapse:collapse;font-size:0.85em;width:100%}
td,th{border:1px solid #bbb;padding:0.2em 0.4em;text-align:right}
th{background:#eee;vertical-align:bottom;font-weight:600}td.wrap{min-width:6em}
td:first-child,th:first-child{text-align:left}pre{background:#f6f6f6;padding:0.5em;
overflow-x:auto;font-size:0.85em}figure{margin:1.5em 0}figcaption{font-size:0.95em;color:#444;max-width:60em}
img{max-width:100%;max-height:92vh;height:auto;border:1px solid #ddd}.note{color:#a05000}"""


def _cell(v, fmt: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return format(v, fmt)
    return str(v)


def _counts(d: dict | None) -> str:
    if not isinstance(d, dict):
        return "n/a"
    nz = {k: v for k, v in d.items() if v}
    return ", ".join(f"{k} {v}" for k, v in nz.items()) or "none"


def _html_table(results: dict[str, dict], params: QuarterCarParams) -> str:
    head = ("controller", "peak |z_s| (m)", "RMS body acc. (m/s^2)", "max tyre-load ratio", "max travel ratio",
            "y_I err (%)", "c0 err (%)", "k0 err (%)", "W_hat (final)", "latency p50 / p99 / p99.9 / max (us)",
            "round trip p50 / p99 (us)", "late share", "faults seen", "faults injected")
    rows = ["<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for name, m in results.items():
        if not isinstance(m, dict) or ("error" in m and "peak_body_displacement_m" not in m):
            err = m.get("error") if isinstance(m, dict) else m
            rows.append(f"<tr><td>{html.escape(name)}</td><td colspan='{len(head) - 1}'>error: "
                        f"{html.escape(str(err))}</td></tr>")
            continue
        de, dt = m.get("damper_estimate"), m.get("damper_truth")
        lat, rtt = m.get("latency_us") or {}, m.get("round_trip_us") or {}
        ce = m.get("control_estimate") or []
        cells = [name, _cell(m.get("peak_body_displacement_m")), _cell(m.get("rms_body_acceleration_mps2")),
                 _cell(m.get("max_tyre_load_ratio"), ".3f"), _cell(m.get("max_travel_ratio"), ".3f"),
                 *(_cell(_err_pct(de, dt, k), "+.3f") for k in ("y_I", "c0", "k0")),
                 ", ".join(f"{v:.4g}" for v in ce) if ce else "none",
                 " / ".join(_cell(lat.get(k), ".1f") for k in PERCENTILE_KEYS),
                 " / ".join(_cell(rtt.get(k), ".1f") for k in ("p50_us", "p99_us")),
                 _cell(m.get("late_share"), ".2%") if isinstance(m.get("late_share"), (int, float)) else "n/a",
                 _counts(m.get("faults_seen")), _counts(m.get("faults_injected"))]
        wrap = {8, 12, 13}  # W_hat and the two fault counts: long lists, given room to wrap in
        rows.append("<tr>" + "".join(f"<td class='wrap'>{html.escape(c)}</td>" if i in wrap else
                                     f"<td>{html.escape(c)}</td>" for i, c in enumerate(cells)) + "</tr>")
    t = params.control_truth()
    d = params.damper
    foot = (f"Truth: y_I {d.y_I:g} N/A, c0 {d.c0:g} Ns/m, k0 {d.k0:g} N/m; W = ["
            + ", ".join(f"{v:.4g}" for v in t) + "]. Tyre-load ratio |F_t + F_b| / ((m_s + m_us) g) must stay "
            "below 1 (road holding), travel ratio |z_def| / z_max at most 1. Faults seen: frame rejections by "
            "reason and safe-state entries, as the controller counted them.")
    return "<div class='tablebox'><table>\n" + "\n".join(rows) + "\n</table></div>\n<p>" + html.escape(foot) + "</p>"


def write_report(run_dir: Path, results: dict[str, dict], runs: dict[str, RunData], scenario_name: str,
                 notes: Iterable[str] = (), params: QuarterCarParams = PAPER) -> Path:
    """Write the figures (PNG) and `report.html` into `run_dir`; return the path of report.html.

    The HTML is self-contained apart from the PNGs beside it (inline CSS, no scripts, no network): the
    metrics table (from `results`, one row per controller, as `run_metrics` returns them), the terminal
    table, the scenario, `notes` (e.g. the transport and its latency floor), what each run is missing,
    and every figure with a caption naming the paper figure it corresponds to (skipped ones with a note).
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    figs = make_figures(runs, run_dir, params)
    esc = html.escape
    parts = [f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>MR-damper rig report: "
             f"{esc(scenario_name)}</title><style>{_CSS}</style></head><body>",
             f"<h1>MR-damper rig report</h1><p>Scenario: <b>{esc(scenario_name)}</b>. Run folder: "
             f"<code>{esc(str(run_dir))}</code>. Controllers: {esc(', '.join(results) or 'none')}.</p>"]
    if notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{esc(str(n))}</li>" for n in notes) + "</ul>")
    parts.append("<h2>Results</h2>" + _html_table(results, params))
    parts.append("<h3>Regulation and tracking</h3><pre>" + esc(format_regulation_table(results)) + "</pre>")
    parts.append("<details><summary>terminal table</summary><pre>" + esc(format_table(results, params))
                 + "</pre></details>")
    gaps = [(n, r.missing) for n, r in runs.items() if r.missing]
    if gaps:
        parts.append("<h2>Missing data</h2><ul>" + "".join(
            f"<li><b>{esc(n)}</b>: {esc('; '.join(m))}</li>" for n, m in gaps) + "</ul>")
    parts.append("<h2>Figures</h2>")
    for f in figs:
        if f.path is None:
            parts.append(f"<p class='note'><b>{esc(f.title)}</b>: {esc(f.note)}</p>")
            continue
        note = f" <span class='note'>{esc(f.note)}</span>" if f.note else ""
        parts.append(f"<figure><img src='{esc(f.path.name)}' alt='{esc(f.title)}'>"
                     f"<figcaption><b>{esc(f.title)}.</b> {esc(f.caption)}{note}</figcaption></figure>")
    parts.append("</body></html>\n")
    out = run_dir / "report.html"
    out.write_text("\n".join(parts), encoding="utf-8")
    return out


# ------------------------------------------------------------------------------------------------ cli

def main(argv: list[str] | None = None) -> int:
    """python -m tools.report logs/<run-id>: reload a rig run folder, print the table, rewrite report.html."""
    p = cli.ArgumentParser(prog="python -m tools.report", description="Rebuild the rig report of a run folder.")
    p.add_argument("run_dir", help="logs/<run-id> folder with one subfolder per controller run")
    p.add_argument("--scenario", default=None, help="scenario name for the report (default: the folder name)")
    args = p.parse_args(argv)
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        print(f"tools.report: error: {run_dir} is not a folder", file=sys.stderr)
        return 2
    runs = load_runs(run_dir)
    if not runs:
        print(f"tools.report: error: no controller run folders in {run_dir}", file=sys.stderr)
        return 2
    results = {n: run_metrics(r) for n, r in runs.items()}
    for n, r in runs.items():
        for m in r.missing:
            print(f"tools.report: {n}: {m}", file=sys.stderr)
    print(format_table(results))
    print(format_regulation_table(results))
    print(f"report: {write_report(run_dir, results, runs, args.scenario or run_dir.name)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
