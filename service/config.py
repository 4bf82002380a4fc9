"""The controller daemon's one declared configuration schema, and its mapping onto the pure core.

`SCHEMA` lists every parameter of `mrd-controller` (type, default, unit, range, description). The same
schema serves `mrd-sim --set` and `mrd-replay --set`, so a what-if run names keys exactly as the daemon
does. `core_config(cfg)` builds the core's frozen dataclasses from a loaded `Config`.
"""
from __future__ import annotations

from mrd.config import Check, Config, Param, Schema
from mrd.params import PAPER
from mrd.daemon_shell.runs import daemon_checks, daemon_params
from mrd.wire import limits
from mrd.wire.rawrx import receive_param
from mrd.cores.baselines import INVERSES, BaselineConfig
from mrd.cores.control_law import AdaptiveConfig
from mrd.cores.lqr_design import DEFAULT_WEIGHTS
from mrd.cores.controller import CONTROLLERS, BodyConstants, CoreConfig
from mrd.cores.estimator import EstimatorConfig

_A = AdaptiveConfig()
_E = EstimatorConfig()
_B = BaselineConfig()
LQR_NAMES = ("z_s", "dz_s", "z_us", "dz_us")
# F* = -K [z_s, dz_s, z_us, dz_us] at mrd.cores.lqr_design.DEFAULT_WEIGHTS (tests/test_baselines.py re-derives it)
LQR_DEFAULT_GAINS = (5942.482157733667, -717.6009726891593, 19742.084327982833, -1885.1438809300817)
_C = CoreConfig()
_BODY = BodyConstants()


def _vec(prefix: str, names: tuple[str, ...], values, unit, desc, **kw) -> list[Param]:
    return [Param(f"{prefix}_{n}", float, float(v), unit, f"{desc} ({n})", **kw) for n, v in zip(names, values)]


W_NAMES = ("w1_1", "w1_2", "w1_3", "w2")
THETA_NAMES = ("y_I", "c0", "k0")

PARAMS = [
    Param("controller.vehicle", str, "quarter", "", "the vehicle: quarter (the paper's quarter car, the classical "
          "frames of dbc/mr_damper.dbc) or full (four corners on CAN FD, dbc/mr_damper_fd.dbc: the bus is opened "
          "with fd=true: docs/fullcar.md)",
          choices=("quarter", "full")),
    Param("controller.car", str, "unit-index", "", "the full car's geometry and nominal dampers, which its "
          "controller needs (controller.vehicle = full; the plant's scenario names its car, and mrd-rig passes it "
          "on): unit-index (the paper's corners, dynamic indices 1) or bmw-320i (a published BMW 320i, "
          "docs/fullcar.md)", choices=("unit-index", "bmw-320i")),
    Param("controller.law", str, "adaptive", "", "control law: adaptive (paper, kappa > 0), adaptive-ce (the paper's "
          "law fed by the damper estimator: certainty equivalence), frozen (the paper's law with W_hat held at "
          "W_hat(0)), gradient (kappa = 0 and the gradient estimator), passive (fixed current), skyhook (on-off), "
          "or a baseline of cores/baselines.py: skyhook-continuous, groundhook, hybrid, add, sh-add, lqr",
          choices=CONTROLLERS),
    Param("controller.dither_a", float, _C.dither_a, "A", "amplitude of a square-wave current dither added to the "
          "command for persistent excitation (0: none)", min=0.0, max=PAPER.i_max),
    Param("controller.dither_hz", float, _C.dither_hz, "Hz", "frequency of the current dither", min=1e-3, max=500.0),
    *_vec("ce.theta0", THETA_NAMES, _C.ce_theta0, "", "adaptive-ce and the force laws' estimated inverse (baselines.inverse = estimated): the damper estimator's start "
          "(the nominal damper)",
          min=-1e9, max=1e9),
    Param("passive.current_a", float, 0.0, "A", "coil current of the passive law (passive at a fixed current)",
          min=0.0, max=PAPER.i_max),
    # adaptive law, docs/model.md
    Param("adaptive.K", float, _A.K, "1/s", "feedback gain K of eq. 26", min=1e-6, max=1e6),
    Param("adaptive.Lambda", float, _A.Lambda, "1/s", "sliding-surface slope Lambda, s1 = Lambda z_s + dz_s", min=1e-6, max=1e6),
    Param("adaptive.k_filter_s", float, _A.k_filter_s, "s", "time constant k of the eq. 27 filters", min=1e-6, max=10.0),
    Param("adaptive.l", float, _A.forget_pole, "1/s", "forgetting pole l of M1, N1 (eq. 29)", min=1e-6, max=1e4),
    Param("adaptive.kappa", float, _A.kappa, "", "weight kappa of the estimation-error term (eq. 31); 0 = gradient law",
          min=0.0, max=1e4),
    *_vec("adaptive.gamma", W_NAMES, _A.gamma1, "", "adaptation gain Gamma1 diagonal", min=1e-12, max=1e12),
    *_vec("adaptive.theta0", W_NAMES, _A.W0, "", "initial estimate W_hat(0)", min=-1e6, max=1e6),
    *_vec("adaptive.min", W_NAMES, _A.W_min, "", "projection lower bound", min=-1e9, max=1e9),
    *_vec("adaptive.max", W_NAMES[:3], _A.W_max[:3], "", "projection upper bound", min=-1e9, max=1e9),
    Param("adaptive.max_w2", float, _A.W_max[3], "m/(s^2 A)", "upper bound of W2_hat (-epsilon): W2 = -y_I/m_s < 0",
          min=-1e6, max=-1e-9),
    Param("adaptive.authority_min", float, _A.authority_min, "", "below |W2_hat phi2| the damper has no authority: "
          "command the minimum", min=0.0, max=1e3),
    Param("adaptive.excitation_every", int, _A.excitation_every, "steps", "period of the logged excitation's "
          "evaluation", min=1, max=100000),
    Param("adaptive.freeze_rate_per_s", float, _A.freeze_rate_per_s, "1/s", "the kappa term of a direction whose own "
          "rate kappa Gamma1_i M1_ii is below this holds (scale-aware excitation)", min=0.0, max=1e9),
    # baselines (cores/baselines.py): force laws go through the damper-model inverse
    Param("baselines.inverse", str, _B.inverse, "", "damper parameters of the force inverse: nominal, or estimated "
          "(the online estimator's y_I, c0, k0)", choices=INVERSES),
    Param("baselines.c_sky_nspm", float, _B.c_sky_nspm, "N s/m", "skyhook damping (skyhook-continuous, hybrid)",
          min=0.0, max=1e6),
    Param("baselines.c_ground_nspm", float, _B.c_ground_nspm, "N s/m", "groundhook damping (hybrid)", min=0.0, max=1e6),
    Param("baselines.hybrid_alpha", float, _B.hybrid_alpha, "", "skyhook share of the hybrid law", min=0.0, max=1.0),
    Param("baselines.sh_add_alpha_rad_s", float, _B.sh_add_alpha_rad_s, "rad/s", "SH-ADD crossover frequency alpha",
          min=1e-3, max=1e4),
    Param("baselines.accel_filter_hz", float, _B.accel_filter_hz, "Hz", "low-pass of the differentiated body velocity "
          "(ADD, SH-ADD)", min=0.1, max=400.0),
    *[Param(f"baselines.lqr_k_{n}", float, v, "", f"clipped-optimal LQR gain on {n} (mrd-lqr-design "
            f"prints them for other weights; defaults: weights {DEFAULT_WEIGHTS})", min=-1e9, max=1e9)
      for n, v in zip(LQR_NAMES, LQR_DEFAULT_GAINS)],
    # estimator, docs/model.md
    Param("estimator.law", str, _E.law, "", "damper estimator: filtered (paper eq. 12-14) or gradient",
          choices=("filtered", "gradient")),
    Param("estimator.l", float, _E.forget_pole, "1/s", "forgetting pole l of M, N (eq. 12)", min=1e-6, max=1e4),
    *_vec("estimator.gamma", THETA_NAMES, _E.gamma, "", "adaptation gain Gamma diagonal", min=1e-12, max=1e12),
    *_vec("estimator.theta0", THETA_NAMES, _E.theta0, "", "initial estimate theta_hat(0)", min=-1e9, max=1e9),
    *_vec("estimator.min", THETA_NAMES, _E.theta_min, "", "projection lower bound", min=-1e9, max=1e9),
    *_vec("estimator.max", THETA_NAMES, _E.theta_max, "", "projection upper bound", min=-1e9, max=1e9),
    Param("estimator.freeze_rate_per_s", float, _E.freeze_rate_per_s, "1/s", "a direction whose own rate "
          "Gamma_i M_ii is below this holds its estimate (scale-aware excitation; y_I at I = 0)", min=0.0, max=1e9),
    Param("estimator.excitation_every", int, _E.excitation_every, "steps", "period of the logged excitation's "
          "evaluation", min=1, max=100000),
    Param("estimator.adapt", bool, _E.adapt, "", "false: the damper estimate holds its start (M, N still filter)"),
    # known model constants
    Param("model.c1", float, PAPER.damper.c1, "s/m", "hyperbolic model slope c1 (known)", min=0.0, max=1e4),
    Param("model.k1", float, PAPER.damper.k1, "1/m", "hyperbolic model slope k1 (known)", min=0.0, max=1e4),
    Param("model.m_s", float, _BODY.m_s, "kg", "sprung mass (known; adaptive-ce)", min=1e-3, max=1e6),
    Param("model.k_s", float, _BODY.k_s, "N/m", "suspension spring (known; adaptive-ce)", min=0.0, max=1e9),
    Param("model.b_e", float, _BODY.b_e, "Ns/m", "passive damper in parallel (known; adaptive-ce)", min=0.0, max=1e9),
    Param("model.k_sn", float, _BODY.k_sn, "N/m^3", "cubic spring term (known; adaptive-ce)", min=0.0, max=1e9),
    # actuator limits
    Param("limits.i_min_a", float, _A.i_min_a, "A", "minimum coil current command", min=0.0, max=10.0),
    Param("limits.i_max_a", float, _A.i_max_a, "A", "maximum coil current command", min=0.0, max=10.0),
    Param("limits.rate_a_per_s", float, _A.rate_limit_a_per_s, "A/s", "command rate limit", min=1e-3, max=1e9),
    # timing and safety, docs/daemon.md
    Param("timing.period_ms", float, 1.0, "ms", "control period: the time one step of the sample counter "
          "stands for (the core's dt is the counter step since the previous stepped sample times this)",
          min=0.1, max=100.0),
    Param("timing.gap_reset_ms", float, _C.gap_reset_s * 1e3, "ms", "a gap between stepped samples longer than this "
          "(or the safe state) restarts the filters from the next sample", min=0.1, max=1e6),
    Param("timing.status_rate_hz", float, 50.0, "Hz", "ControllerStatus frame rate (at least the DBC's cycle "
          "rate of ControllerStatus, at most 100 Hz)", min=1.0, max=100.0),
    Param("timing.housekeeping_hold_us", float, 250.0, "us", "after a sample's first frame, housekeeping (safe-state "
          "timer, fallback and status frames, sd_notify, GC) waits up to this long for its second frame, since the "
          "command waits for that frame too (docs/timing.md); at most half the period (a hold starts at most once in "
          "twice its length). 0: housekeeping in every loop turn (the behaviour of logs from before this key)", min=0.0, max=100000.0),
    Param("timing.spin_us", float, 0.0, "us", "spin window: while samples flow, poll the socket (a zero "
          "timeout) instead of sleeping from this long before the next sample is due (the last sample's first "
          "frame plus the period) until this long after, and, while housekeeping waits for a sample's second "
          "frame (timing.housekeeping_hold_us > 0), until this long after the first. It cuts the wake-up of an "
          "idle core from the round trip at the cost of a busy core for about this long, plus until the second "
          "frame, in every period (150 us: about 12 % of a core; docs/timing.md, \"The second half's path, and "
          "the spin window\"): for a core of its own (realtime.cpu, isolated); at most half the period; 0: off, "
          "the default, for cores that are shared", min=0.0, max=100000.0),
    Param("safety.sample_timeout_ms", float, 5.0, "ms", "no valid sample for this long: safe state", min=1.0, max=10000.0),
    Param("safety.max_sample_age_ms", float, 0.0, "ms", "a sample whose first frame reached the interface longer "
          "ago than this when it is complete is stale: rejected and counted, no step. 0: no check. About 3 periods "
          "suits a realtime plant (newer samples are queued behind a stale one; mrd-rig sets 3 in realtime); keep 0 "
          "with a lockstep plant, which waits for every answer", min=0.0, max=10000.0),
    Param("safety.fallback_current_a", float, 0.0, "A", "current sent on the safe-state timer", min=0.0, max=10.0),
    Param("safety.max_counter_delta", int, 3, "frames", "largest accepted alive-counter step (lost frames in between)",
          min=1, max=14),
    Param("safety.stuck_window", int, 20, "samples", "a sensor value unchanged this long while the piston moves is "
          "stuck: the samples are rejected", min=2, max=100000),
    Param("safety.stuck_motion_mps", float, 0.01, "m/s", "piston-velocity change over the window that counts as "
          "moving (stuck-sensor check)", min=0.0, max=10.0),
    *daemon_params("controller", fifo_priority=50),
    receive_param(),
    Param("log.record", str, "compact", "", "per-step log record: full (/controller/sample and /controller/step) or "
          "compact (one /controller/step_compact in flat arrays, which the readers, replay and the report expand "
          "into the same two; docs/timing.md)", choices=("full", "compact")),
    # test hooks: keep at 0 in service
    Param("debug.stall_after_s", float, 0.0, "s", "TEST ONLY: after this long in the loop, stall the loop once "
          "for debug.stall_s (no frames, no WATCHDOG=1) to check a watchdog; 0: never", min=0.0, max=86400.0),
    Param("debug.stall_s", float, 0.0, "s", "TEST ONLY: length of the one stall of debug.stall_after_s",
          min=0.0, max=3600.0),
]

def _at_most_half_period(why: str, advice: str):
    """A Check function: the value (us) at most half of timing.period_ms; `why` says what breaks beyond."""
    def check(value_us: float, period_ms: float) -> str | None:
        if value_us > period_ms * 1e3 / 2:
            return (f"is more than half the period (timing.period_ms = {period_ms:g} ms): {why}; set at most "
                    f"{period_ms * 1e3 / 2:g} us{advice}")
        return None
    return check


# a hold starts at most once per 2 * hold (service/daemon.py start_hold): half a period holds every sample
_hold_within_period = _at_most_half_period("a hold starts at most once in twice its length, so the samples would "
                                           "not all get one", " (default 250), or 0")
# the spin window is twice spin_us around the due time: longer than the period, the loop would hardly sleep
_spin_within_period = _at_most_half_period("the window around each sample's due time (twice this long) would be "
                                           "longer than the period, and the loop would poll its core nearly all "
                                           "the time", ", or 0 (off)")


# bounds the DBC sets (checked at load, exit 2): currents the wire carries, the status cycle, timeouts
CHECKS = [
    *(limits.within_signal(k, "CurrentCommand", "CurrentRequest") for k in (
        "limits.i_min_a", "limits.i_max_a", "safety.fallback_current_a", "passive.current_a")),
    limits.rate_not_slower_than_cycle("timing.status_rate_hz", "ControllerStatus", 100.0),
    limits.timeout_covers_cycles("safety.sample_timeout_ms", "DamperSensors"),
    *daemon_checks(),
    Check(("timing.housekeeping_hold_us", "timing.period_ms"), _hold_within_period),
    Check(("timing.spin_us", "timing.period_ms"), _spin_within_period),
]

SCHEMA = Schema(PARAMS, name="controller", checks=CHECKS)


# Keys renamed since logs were first written: replay maps an old log's configuration onto today's schema
# (openpilot's migration idea, one small rule each).
RENAMED_KEYS = {"controller.passive_current_a": "passive.current_a"}
# Keys added since logs were first written, with the value that behaves as the daemon did before the key:
# a log whose configuration lacks one replays with that value.
ADDED_KEYS = {"timing.housekeeping_hold_us": 0.0, "timing.spin_us": 0.0}


def migrate_logged_config(d: dict) -> dict:
    """A logged (nested) configuration with renamed keys moved to their current names and added keys set to
    the value that reproduces the logged daemon (`ADDED_KEYS`)."""
    import copy

    d = copy.deepcopy(d)
    for old, new in RENAMED_KEYS.items():
        o_sec, o_key = old.split(".", 1)
        n_sec, n_key = new.split(".", 1)
        sec = d.get(o_sec)
        if isinstance(sec, dict) and o_key in sec:
            d.setdefault(n_sec, {})[n_key] = sec.pop(o_key)
            if not sec:
                d.pop(o_sec)
    for key, value in ADDED_KEYS.items():
        sec, name = key.split(".", 1)
        table = d.get(sec)
        if table is None:
            d[sec] = {name: value}
        elif isinstance(table, dict) and name not in table:     # not a table: the schema says so on load
            table[name] = value
    return d


def core_config(cfg: Config) -> CoreConfig:
    """The pure core's configuration from a loaded controller Config. Raises ValueError (bad combination)."""
    g = lambda prefix, names: tuple(cfg[f"{prefix}_{n}"] for n in names)  # noqa: E731
    adaptive = AdaptiveConfig(
        K=cfg["adaptive.K"], Lambda=cfg["adaptive.Lambda"], k_filter_s=cfg["adaptive.k_filter_s"], forget_pole=cfg["adaptive.l"],
        kappa=cfg["adaptive.kappa"], gamma1=g("adaptive.gamma", W_NAMES), W0=g("adaptive.theta0", W_NAMES),
        W_min=g("adaptive.min", W_NAMES), W_max=g("adaptive.max", W_NAMES[:3]) + (cfg["adaptive.max_w2"],),
        c1=cfg["model.c1"], k1=cfg["model.k1"], i_min_a=cfg["limits.i_min_a"], i_max_a=cfg["limits.i_max_a"],
        rate_limit_a_per_s=cfg["limits.rate_a_per_s"], authority_min=cfg["adaptive.authority_min"],
        excitation_every=cfg["adaptive.excitation_every"], freeze_rate_per_s=cfg["adaptive.freeze_rate_per_s"])
    estimator = EstimatorConfig(
        c1=cfg["model.c1"], k1=cfg["model.k1"], forget_pole=cfg["estimator.l"], gamma=g("estimator.gamma", THETA_NAMES),
        theta0=g("estimator.theta0", THETA_NAMES), law=cfg["estimator.law"], freeze_rate_per_s=cfg["estimator.freeze_rate_per_s"],
        excitation_every=cfg["estimator.excitation_every"], adapt=cfg["estimator.adapt"],
        theta_min=g("estimator.min", THETA_NAMES), theta_max=g("estimator.max", THETA_NAMES))
    base = BaselineConfig(
        i_min_a=cfg["limits.i_min_a"], i_max_a=cfg["limits.i_max_a"], Lambda=cfg["adaptive.Lambda"], c1=cfg["model.c1"],
        k1=cfg["model.k1"], inverse=cfg["baselines.inverse"], c_sky_nspm=cfg["baselines.c_sky_nspm"],
        c_ground_nspm=cfg["baselines.c_ground_nspm"], hybrid_alpha=cfg["baselines.hybrid_alpha"],
        sh_add_alpha_rad_s=cfg["baselines.sh_add_alpha_rad_s"], accel_filter_hz=cfg["baselines.accel_filter_hz"],
        lqr_gains=tuple(cfg[f"baselines.lqr_k_{n}"] for n in LQR_NAMES))
    return CoreConfig(controller=cfg["controller.law"], adaptive=adaptive, estimator=estimator,
                      passive_current_a=cfg["passive.current_a"],
                      gap_reset_s=cfg["timing.gap_reset_ms"] * 1e-3, dither_a=cfg["controller.dither_a"],
                      dither_hz=cfg["controller.dither_hz"],
                      body=BodyConstants(cfg["model.m_s"], cfg["model.k_s"], cfg["model.b_e"], cfg["model.k_sn"]),
                      ce_theta0=g("ce.theta0", THETA_NAMES), baselines=base)
