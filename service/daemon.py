"""mrd-controller: the controller daemon, a thin shell around `mrd.cores.controller.ControllerCore`.

One complete valid sample (DamperSensors + BodySensors, same counter) triggers exactly one core step and
one CurrentCommand that echoes the sample counter. Around that:
- safe state (docs/daemon.md#hostile-input): after `safety.sample_timeout_ms` without a valid sample the daemon sends
  `safety.fallback_current_a` on its own 1 kHz absolute-deadline timer with the SampleTimeout fault bit,
  and resumes when valid samples return (the core is not stepped while samples are missing);
- ControllerStatus at `timing.status_rate_hz`, rotating through the estimate slots;
- timing measured all the time: sample period, sample-to-command latency, compute time, overruns;
- MCAP log of every frame, sample, step, status and event (written off the loop by `mrd.log`);
- sd_notify READY / STATUS / WATCHDOG (sent from the loop itself) / STOPPING; SIGTERM/SIGINT send the
  fallback current and stop cleanly (exit 0); SIGHUP rotates the MCAP file without missing a cycle.

The loop's phases (`run()` below): receive -> on_sample (core step, command, log) -> periodic
(safe-state timer, status, watchdog, rotation). Only the receive phase blocks, and only until the next
periodic deadline. A sample is two frames, and its command waits for both, so between its halves the loop
does nothing that can wait (docs/timing.md, "The sample's critical path"): the received frames' /can/rx
records are held and written with the sample's own records after the command is sent (`LogPort`: in the
same order and with the same log times as if written at once), and `periodic` holds off for at most
`timing.housekeeping_hold_us` after a first half arrived, a hold at most once in twice that long
(`start_hold`, `housekeeping_held`); the status frame and notification wake late enough to run in a
sample's turn (`next_deadline`). Each phase is timed (`PHASES`; p50/p99/max in the exit summary under
`phases_us`): receive is the time a frame waited between the interface's receive stamp and Python's
recv() return.

Time base: a sample's time is the interface's receive stamp of its first frame (`mrd.timing.RxClock`;
the kernel's on socketcan and udp_multicast), so latency and overruns include the time it waited in the
socket. A sample older than `safety.max_sample_age_ms` when complete is rejected as stale and counted.

Hostile input (issue 14): an exception inside a phase is contained: counted per phase
(`internal_errors`, summary `phase_errors`), the InternalError fault bit raised and the safe state
entered; the loop goes on. Only a fault it cannot survive (MemoryError, or every loop turn failing for
`MAX_ERROR_STREAK` turns in a row) ends the daemon, and then through STOPPING and the fallback current
(exit 1, so systemd restarts it). A receive error costs microseconds (the loop only backs off when the
bus is gone or errors come back to back). Rejected frames are aggregated for the log (`RejectionDigest`:
counts per reason per second plus a few raw frames) and their /can/rx records are rate-limited and
written at low priority, so steps, samples and commands are never dropped for them. Frames with our own
IDs that we did not send are counted as a foreign sender (ForeignSender fault bit). A sample that jumps
further than the plant can move since the last one (`RateCheck`, DBC PlausibleRate) is rejected.
"""
from __future__ import annotations

import gc
import logging
import math
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path


from mrd.daemon_shell.shell import LogWatch
from mrd.logschemas import TOPIC_STEP_COMPACT, TOPIC_VIEW, VIEW_EVERY_S, compact_step, sent_frame, view_record
from mrd.logsetup import RateLimitedLogger
from mrd.sdnotify import Notifier
from mrd.log.rotation import LogRotator
from mrd.timing import Histogram, PhaseTimes, RxClock
from mrd.wire.bus import BUS_GONE_ERRNOS, errno_of
from mrd.wire.traffic import OwnFrameFilter, TxStats, send_frame
from mrd.wire.frames import Reason, Sample
from mrd.service.config import core_config
from mrd.cores.control_law import FAULT_NO_AUTHORITY, FAULT_NONFINITE_ESTIMATE, FAULT_NONFINITE_INPUT
from mrd.cores import twin
from mrd.cores.controller import SampleClock
from mrd.service.status import StatusReports
from mrd.cores.plausibility import TRAVEL_M, RejectionDigest

log = logging.getLogger("mrd.controller")

PROG = "mrd-controller"
STATUS_NOTIFY_PERIOD_NS = 1_000_000_000
GC_PERIOD_NS = 1_000_000_000
BUS_REOPEN_PERIOD_NS = 1_000_000_000
MAX_ERROR_STREAK = 1000          # loop turns in a row whose phases all raised: the daemon cannot go on
RECV_ERROR_STREAK = 100          # receive errors in a row before the loop backs off (a dead socket)
REJECTED_RX_LOG_PER_S = 200      # /can/rx records of rejected frames per second (the digest counts all)
DIGEST_PERIOD_NS = 1_000_000_000
TIMER_LATE_PERIODS = 1.5         # while samples flow, status and notification wake this late (next_deadline)
LOG_HELD_MAX = 64                # received frames held back from the log at most (then written at once)
PHASES = ("receive", "decode", "step", "encode", "send", "log", "housekeeping")
P_RECEIVE, P_DECODE, P_STEP, P_ENCODE, P_SEND, P_LOG, P_HOUSEKEEPING = range(len(PHASES))
COUNTER_JUMP = Reason.COUNTER_JUMP


def step_record(step: int, s, r, mode: str, timing: dict | None = None) -> dict:
    """The `/controller/step` record (schema mrd.step) of core result `r` for sample `s`.

    Everything but `timing` (wall clock) is a function of the inputs; `mrd-replay` builds its records
    with this same function, so the daemon's log and a replay cannot drift apart in shape.
    """
    d = {"step": step, "counter": s.counter, "s1": r.s1, "current_cmd_a": r.current_a,
         "current_applied_a": s.i_meas_a, "theta_hat": list(r.theta),
         "W_hat": list(r.W) if r.W else [math.nan] * 4,
         "excitation": r.excitation, "excitation_control": r.excitation_control,
         "frozen_damper": list(r.frozen_damper), "frozen_control": list(r.frozen_control), "faults": r.faults,
         "mode": mode}
    if timing is not None:
        d["timing"] = timing
    return d


@dataclass
class Counters:
    samples: int = 0
    commands: int = 0
    fallback_commands: int = 0
    status_frames: int = 0
    rejected: int = 0
    stale_samples: int = 0
    stuck_samples: int = 0
    foreign_frames: int = 0
    safe_entries: int = 0
    overruns: int = 0
    numeric_faults: int = 0
    recv_errors: int = 0
    gc_runs: int = 0
    rotations: int = 0
    bus_reopens: int = 0
    bus_reopen_failures: int = 0
    implausible_samples: int = 0
    foreign_sender_frames: int = 0
    internal_errors: int = 0
    rx_log_skipped: int = 0
    held_turns: int = 0              # loop turns whose housekeeping waited for a sample's second half


class LogPort:
    """The daemon's log sink, with the /can/rx records of received frames held back until the next write.

    `hold(msg, log_time_ns)` keeps a received frame's record; any `write` first writes the held ones, so the
    log gets the same records in the same order with the same log times as if each had been written when
    its frame arrived, only later: a sample's two frames are written after its command is on the bus,
    not between the two frames. `flush()` writes them now (the loop's housekeeping and shutdown call it).
    Everything else is the sink's (`__getattr__`)."""

    __slots__ = ("sink", "held")

    def __init__(self, sink) -> None:
        self.sink = sink
        self.held: list = []

    def hold(self, msg, log_time_ns: int) -> None:
        self.held.append((msg, log_time_ns))
        if len(self.held) >= LOG_HELD_MAX:
            self.flush()

    def flush(self) -> None:
        held = self.held
        if held:
            self.held = []
            w = self.sink.write
            for i, (msg, t) in enumerate(held):
                try:
                    w("/can/rx", msg, t)
                except BaseException:
                    self.held = held[i + 1:] + self.held      # keep the rest: the log's error is counted there
                    raise

    def write(self, topic: str, msg, log_time_ns: int | None = None, lossy: bool = False) -> bool:
        if self.held:
            self.flush()
        return self.sink.write(topic, msg, log_time_ns, lossy)

    def __getattr__(self, name: str):
        return getattr(self.sink, name)


class ControllerDaemon(StatusReports):
    """Bus I/O, timing, safe state and logging around one ControllerCore. Single-threaded.

    `clock` is a monotonic integer-ns clock and `wall` the wall clock the interface stamps frames in
    (both injectable: tests, and tools/daemon_replay.py, which drives them from a log's times). `log_sink`
    is an `McapLog` or None.
    """

    def __init__(self, cfg, bus, codec, log_sink=None, notifier: Notifier | None = None,
                 clock=time.monotonic_ns, bus_name: str = "", reopen_bus=None, wall=time.time_ns):

        self.cfg = cfg
        self.receive_choice = cfg["bus.receive"]
        self.rx_note = ""
        self.bus = bus                 # also sets self.rx, what the loop reads frames with (see `bus`)
        self.bus_name = bus_name
        self.codec = codec
        backend = twin.select(cfg["core.backend"], sys.stderr)
        self.core = twin.make_core(core_config(cfg), backend)
        self.law_name = cfg["controller.law"]
        self.assembler = codec.sample_assembler(cfg["safety.max_counter_delta"])
        self.rejections = self.assembler.stats.rejections      # counted in place (a compiled one's too)
        self.rx_pending = None          # the frame that completed the sample being handled (`received`)
        self.own = OwnFrameFilter((codec.CURRENT_COMMAND_ID, codec.CONTROLLER_STATUS_ID))
        # the sample checks between a complete sample and its command: the core's backend (cores/twin.py)
        self.stuck = twin.make_stuck_detector(backend, cfg["safety.stuck_window"], cfg["safety.stuck_motion_mps"],
                                              TRAVEL_M, cfg["timing.period_ms"] * 1e-3)
        self.rate = twin.make_rate_check(backend, codec.sample_rate_limits, cfg["timing.period_ms"] * 1e-3)
        self.digest = RejectionDigest(DIGEST_PERIOD_NS)
        self.recv_error_streak = 0
        self.error_streak = 0
        self.phase_errors: dict[str, int] = {}
        self.fatal: str | None = None
        self.prev_foreign = 0
        self.window_foreign = False
        self.rx_log_window_ns = 0
        self.rx_log_budget = REJECTED_RX_LOG_PER_S
        self.tx = TxStats()
        # `reopen_bus()` opens the bus again; called (at most once a second) when the interface is gone
        self.reopen_bus = reopen_bus
        self.bus_gone = False
        self.next_reopen_ns = 0
        self.prev_tx_errors = 0
        self.log = LogPort(log_sink) if log_sink is not None else None
        self.log_watch = LogWatch(log_sink, log)      # the LogFailure bit; says once when the log fails or loses
        self.log_frames = bool(cfg["log.frames"]) and log_sink is not None
        self.log_compact = cfg["log.record"] == "compact"
        self.notifier = notifier or Notifier(None)
        self.clock = clock
        self.dt_s = cfg["timing.period_ms"] * 1e-3
        self.sample_clock = SampleClock(self.dt_s)     # dt per step from the sample counters
        self.jumps_at_step = 0                         # counter-jump rejections seen at the last step
        self.period_ns = int(round(cfg["timing.period_ms"] * 1e6))
        self.view_every = max(1, round(VIEW_EVERY_S * 1e9 / self.period_ns))
        self.hold_ns = int(round(cfg["timing.housekeeping_hold_us"] * 1e3))
        self.spin_ns = int(round(cfg["timing.spin_us"] * 1e3))
        self.spins = 0                              # waits that polled in a spin window (the summary's `spin_windows`)
        self.timer_late_ns = int(self.period_ns * TIMER_LATE_PERIODS)
        self.half_turn_ns: int | None = None        # turn time of a sample's first half, while it waits
        self.hold_start_ns: int | None = None       # when the last hold started (at most one per 2 * hold_ns)
        self.timeout_ns = int(round(cfg["safety.sample_timeout_ms"] * 1e6))
        self.status_period_ns = int(round(1e9 / cfg["timing.status_rate_hz"]))
        self.fallback_a = cfg["safety.fallback_current_a"]
        M, S, F = codec.Mode, codec.State, codec.Fault
        self.MODE = {"passive": M.PASSIVE, "skyhook": M.SKYHOOK}.get(self.law_name, M.ADAPTIVE)
        self.MODE_FALLBACK = M.FALLBACK
        self.S, self.F = S, F
        self.state = S.INIT
        self.counters = Counters()
        self.init_status()
        # timing: whole run and the current status window
        self.h_latency, self.h_compute, self.h_period = Histogram(), Histogram(), Histogram()
        self.phases = PhaseTimes(PHASES)
        self.rx_clock = RxClock(clock, wall)
        self.max_age_ns = int(round(cfg["safety.max_sample_age_ms"] * 1e6))
        self.first_rx_ns = 0                         # interface stamp of the pending first half of a sample
        self.step_index = 0
        self.last_counter = 0
        self.last_sample_ns: int | None = None      # when the last valid sample was handled (safe-state timer)
        self.last_stamp_ns: int | None = None       # its interface stamp (sample period)
        self.last_status = None
        self.window_faults = 0
        self.prev_rejected = 0
        self.prev_tx_dropped = 0
        now = clock()
        self.start_ns = now
        # log times: the loop's monotonic clock reading that each logged decision used, in wall-clock
        # time as of start-up (a constant offset: a wall-clock step never reorders the log, and the
        # whole-daemon replay, tools/daemon_replay.py, reads the clock back from the log exactly)
        self.log_offset_ns = wall() - now
        self.turn_ns = now                           # the clock reading of the current loop turn
        self.next_safe_ns = 0
        self.next_status_ns = now + self.status_period_ns
        self.next_notify_ns = now + STATUS_NOTIFY_PERIOD_NS
        self.next_gc_ns = now + GC_PERIOD_NS
        self.rotate_period_ns = int(cfg["log.rotate_minutes"] * 60e9)
        self.next_rotate_ns = now + self.rotate_period_ns
        self.gc_managed = not gc.isenabled()
        self.last_result = None
        self.rl = RateLimitedLogger(log, 1.0)        # per-sample warnings: at most one a second per kind
        self.n_latency = Histogram()                 # latency since the last STATUS= notification
        self.timing_now = {"samples": 0, "latency_p50_us": None, "latency_p99_us": None, "latency_max_us": None,
                           "compute_p99_us": None}
        self.rotator = LogRotator(log_sink) if log_sink is not None else None
        stall_after, self.stall_s = cfg["debug.stall_after_s"], cfg["debug.stall_s"]
        self.stall_at_ns = now + int(stall_after * 1e9) if stall_after > 0 and self.stall_s > 0 else None
        # the first record: when the loop's clock started (the safe-state timer counts from here); the
        # whole-daemon replay starts its clock at this record's log time
        self.event("info", "daemon", "start", f"controller started: law {self.law_name}, period "
                   f"{cfg['timing.period_ms']:g} ms, sample timeout {cfg['safety.sample_timeout_ms']:g} ms")

    @property
    def bus(self):
        return self._bus

    @bus.setter
    def bus(self, bus) -> None:
        """The open bus; its receiver `rx` with it (mrd.wire.rawrx: the compiled receive path where it applies,
        else the bus's own recv), so a reopened bus is read through a receiver of its own."""
        from mrd.wire.rawrx import raw_receiver

        self._bus = bus
        self.rx, note = raw_receiver(bus, self.receive_choice)
        if note != self.rx_note:
            self.rx_note = note
            log.info("receive path: %s", note)

    # ---------------------------------------------------------------- phases
    def receive(self, deadline_ns: int):
        """Wait for the next frame from another node until deadline_ns; None at the deadline.

        With the spin window (`timing.spin_us`, off by default) and samples flowing, the wait inside the
        window (`spin_window`) polls the socket instead of sleeping. Only when a frame is read changes, never
        what is done with it."""
        if self.spin_ns and self.state == self.S.RUNNING:
            window = self.spin_window(self.clock(), deadline_ns)
            if window is not None:
                return self.receive_spinning(*window, deadline_ns)
        return self.receive_once(deadline_ns - self.clock())

    def spin_window(self, now: int, deadline_ns: int):
        """(start, end) of the spin window the wait from `now` meets, or None: from spin_ns before the next
        sample is due (the last sample's first frame plus the period) to spin_ns after it; while a sample's
        second frame is awaited (a hold is on: with timing.housekeeping_hold_us = 0 there is none), from now to
        spin_ns after the first frame's turn. Never past `deadline_ns`: None when it ends first."""
        spin = self.spin_ns
        if self.half_turn_ns is not None:
            start, end = now, self.half_turn_ns + spin
        elif self.last_stamp_ns is not None:
            due = self.last_stamp_ns + self.period_ns
            start, end = due - spin, due + spin
        else:
            return None
        end = min(end, deadline_ns)
        return (start, end) if now < end and start < end else None

    def receive_spinning(self, start: int, end: int, deadline_ns: int):
        """Sleep until `start`, poll without sleeping until `end`, then sleep until the deadline. A wait that
        returns early without a frame (our own frame's echo) sleeps again until `start`: the window never opens
        early (it did once, and the loop polled nearly all of every period). A receive error ends the turn
        (the loop's back-off applies, not the polling)."""
        clock = self.clock
        errors = self.counters.recv_errors
        now = clock()
        while now < start:
            msg = self.receive_once(start - now)
            if msg is not None or self.counters.recv_errors != errors:
                return msg
            now = clock()
        if clock() < end:
            self.spins += 1
        while clock() < end:
            msg = self.receive_once(0)
            if msg is not None:
                return msg
            if self.counters.recv_errors != errors:     # a failing socket is not polled: it backs off as before
                return None
        return self.receive_once(deadline_ns - clock())

    def receive_once(self, left: int):
        """Wait up to `left` ns for the next frame from another node; None when none came."""
        try:
            msg = self.rx.recv(max(left, 0) / 1e9)
        except Exception as e:  # noqa: BLE001 - any backend error: count, report, keep the loop alive
            self.counters.recv_errors += 1
            self.digest.add("recv_error", self.clock(), text=f"{type(e).__name__}: {e}")
            self.rl.warning("recv_error", "receive failed on %s: %s (%d receive errors so far)", self.bus_name,
                            e, self.counters.recv_errors)
            if errno_of(e) in BUS_GONE_ERRNOS:
                self.bus_gone = True
            self.recv_error_streak += 1
            # a bad datagram costs microseconds; only a socket that keeps failing makes the loop back off
            if self.bus_gone or self.recv_error_streak > RECV_ERROR_STREAK:
                time.sleep(min(max(left, 0), self.period_ns) / 1e9)
            return None
        self.recv_error_streak = 0
        if msg is None or not self.own.keep(msg):
            return None
        return msg

    def on_frame(self, msg, t_rx_ns: int) -> None:
        """Check one foreign frame; a complete valid sample runs one control step.

        `t_rx_ns` is when recv() returned; the frame's own time is the interface's stamp (`RxClock`).
        The frame that completes a sample goes the shortest way to its command (docs/timing.md, "The second
        half's path"): the assembler, the sample checks, the step, the encode and the send come first; its
        receive-phase figure and its held /can/rx record come after the send (`on_sample`), and the record
        is held before anything else is written, so the log is the same either way."""
        self.turn_ns = t_rx_ns
        r = self.assembler.feed(msg.arbitration_id, msg.data, msg.is_extended_id, msg.dlc)
        if type(r) is Sample:
            self.half_turn_ns = None
            self.rx_pending = msg
            try:
                self.sample_half(r, t_rx_ns)
            except BaseException:                     # whatever happened, the frame's record is not lost,
                try:                                  # and the error reported is the one that happened
                    self.received()
                except Exception:  # noqa: BLE001 - the log's own error is counted by the log
                    pass
                raise
            return
        clock, ph = self.clock, self.phases
        t_if = self.interface_time(msg, t_rx_ns)
        ph.add(P_RECEIVE, t_rx_ns - t_if)
        if r is None:                                 # first frame of a sample, waiting for its partner
            self.first_rx_ns = t_if
            self.start_hold(t_rx_ns)
            self.log_rx(msg, False)
            ph.add(P_DECODE, clock() - t_rx_ns)
            return
        if r.reason == "incomplete_sample":           # this frame now waits as the first half
            self.first_rx_ns = t_if
            self.start_hold(t_rx_ns)
        ph.add(P_DECODE, clock() - t_rx_ns)
        self.counters.rejected += 1
        if r.reason == "unknown_id":
            self.counters.foreign_frames += 1
        incomplete = r.reason == "incomplete_sample"     # about the pending half; this frame is fine
        self.digest.add(str(r.reason), t_rx_ns, msg.arbitration_id, msg.data, r.text)
        if r.reason != "malformed":
            self.log_rx(msg, not incomplete)

    def interface_time(self, msg, t_rx_ns: int) -> int:
        """The frame's interface stamp on the loop's monotonic clock (`RxClock`), or `t_rx_ns` (when recv()
        returned) for a frame without a float stamp: a bus plug-in's odd message object must not end the daemon."""
        ts = getattr(msg, "timestamp", None)
        return self.rx_clock.to_mono(ts, t_rx_ns) if type(ts) is float else t_rx_ns

    def received(self, t_dec_ns: int | None = None) -> None:
        """The bookkeeping of the frame that completed a sample (`rx_pending`, set by `on_frame`), which its
        command does not wait for: its receive and decode phase figures (decode up to `t_dec_ns`, default
        now) and its held /can/rx record. Nothing when no frame is pending (`on_sample` called directly)."""
        msg, self.rx_pending = self.rx_pending, None
        if msg is None:
            return
        t_rx_ns = self.turn_ns
        if t_dec_ns is None:
            t_dec_ns = self.clock()
        t_if = self.interface_time(msg, t_rx_ns)
        ph = self.phases
        ph.add(P_RECEIVE, t_rx_ns - t_if)
        ph.add(P_DECODE, t_dec_ns - t_rx_ns)
        self.log_rx(msg, False)

    def sample_half(self, r, t_rx_ns: int) -> None:
        """The frame `rx_pending` completed sample `r`: its checks, then `on_sample` (the step and the command)."""
        stuck = self.stuck.check(r)
        t_sample = self.first_rx_ns
        if self.max_age_ns and t_rx_ns - t_sample > self.max_age_ns:     # its age when it was received
            self.received()
            self.counters.rejected += 1
            self.counters.stale_samples += 1
            self.window_faults |= self.F.BAD_FRAMES
            self.rl.warning("stale", "stale sample %d: its first frame arrived %.0f us ago (limit %.0f us); "
                            "%d stale so far", r.counter, (t_rx_ns - t_sample) / 1e3, self.max_age_ns / 1e3,
                            self.counters.stale_samples)
            if self.log is not None:
                self.log.write("/events", {"level": "warning", "kind": "rejected_sample", "code": "stale",
                                           "message": f"sample {r.counter}: {(t_rx_ns - t_sample) / 1e3:.0f} us old "
                                                      f"(limit {self.max_age_ns / 1e3:.0f} us)"}, self.log_time())
            return
        if stuck is not None:
            self.received()
            self.counters.rejected += 1
            self.counters.stuck_samples += 1
            self.window_faults |= self.F.BAD_FRAMES
            self.digest.add("stuck_sensor", t_rx_ns, text=f"sample {r.counter}: {stuck} unchanged for "
                                                          f"{self.stuck.window} samples while the piston moves")
            return
        last = self.last_sample_ns
        why = self.rate.check(r, (t_rx_ns - last) / 1e9 if last is not None else 1e9)
        if why is not None:
            msg = self.rx_pending
            self.received()
            self.counters.rejected += 1
            self.counters.implausible_samples += 1
            self.window_faults |= self.F.BAD_FRAMES
            self.digest.add("implausible_change", t_rx_ns, msg.arbitration_id, msg.data, f"sample {r.counter}: {why}")
            self.rl.warning("implausible", "sample %d rejected: %s (%d implausible samples so far)", r.counter,
                            why, self.counters.implausible_samples)
            return
        self.on_sample(r, t_sample)

    def log_rx(self, msg, rejected: bool) -> None:
        """The /can/rx record of a received frame. Accepted frames: held (`LogPort.hold`), written before
        whatever the loop writes next, so a sample's frames are written after its command went out.
        Rejected frames: at most REJECTED_RX_LOG_PER_S a second and at low priority (the log drops them
        first when its queue fills)."""
        if not self.log_frames:
            return
        if not rejected:
            self.log.hold(msg, self.log_time())
            return
        now = self.turn_ns
        if now - self.rx_log_window_ns >= 1_000_000_000:
            self.rx_log_window_ns, self.rx_log_budget = now, REJECTED_RX_LOG_PER_S
        if self.rx_log_budget <= 0:
            self.counters.rx_log_skipped += 1
            return
        self.rx_log_budget -= 1
        self.log.write("/can/rx", msg, self.log_time(), lossy=True)

    def on_sample(self, s, t_rx_ns: int) -> None:
        """One control period: core step, CurrentCommand with the echoed counter, log.

        `t_rx_ns` is the sample's own time (monotonic ns): latency and overruns count from it. The frame
        that completed the sample (`rx_pending`) gets its bookkeeping (`received`) after the send, or
        before the state's change is written when the state changes."""
        clock = self.clock
        t_dec = clock()
        last_stamp, self.last_stamp_ns = self.last_stamp_ns, t_rx_ns
        # the safe-state timeout counts from handling, not from the stamp: a backlog after a stall is a
        # run of valid samples, each older than the timeout, and must not flap the state per sample
        self.last_sample_ns = self.turn_ns
        if self.state != self.S.RUNNING:
            self.received(t_dec)
            self.set_state(self.S.RUNNING, "valid samples")
        jumps = self.rejections[COUNTER_JUMP]
        dt_s, restart = self.sample_clock.advance(s.counter, t_rx_ns, jumps != self.jumps_at_step)
        self.jumps_at_step = jumps
        t0 = clock()
        r = self.core.step(dt_s, s, restart)
        t1 = clock()
        fid, data = self.codec.encode_command(r.current_a, self.MODE, s.counter)
        t2 = clock()
        send_frame(self.bus, fid, data, self.tx, own=self.own)
        t_sent = clock()
        ph = self.phases
        ph.add(P_STEP, t1 - t0)
        ph.add(P_ENCODE, t2 - t1)
        ph.add(P_SEND, t_sent - t2)
        if last_stamp is not None:
            self.h_period.add(t_rx_ns - last_stamp)
        self.counters.samples += 1
        self.counters.commands += 1
        lat = t_sent - t_rx_ns
        self.h_latency.add(lat)
        self.n_latency.add(lat)
        self.h_compute.add(t1 - t0)
        if lat > self.period_ns:
            self.counters.overruns += 1
            self.window_faults |= self.F.OVERRUN
            self.rl.warning("overrun", "overrun: command for sample %d sent %.0f us after it arrived (period "
                            "%.0f us: %.0f us before the step, step %.0f, encode %.0f, send %.0f); %d overruns so "
                            "far", s.counter, lat / 1e3, self.period_ns / 1e3, (t0 - t_rx_ns) / 1e3,
                            (t1 - t0) / 1e3, (t2 - t1) / 1e3, (t_sent - t2) / 1e3, self.counters.overruns)
        if r.faults & (FAULT_NONFINITE_INPUT | FAULT_NONFINITE_ESTIMATE):
            self.counters.numeric_faults += 1
            self.window_faults |= self.F.NUMERIC_FAULT
        if r.faults & FAULT_NO_AUTHORITY:
            self.window_faults |= self.F.NO_AUTHORITY
        if r.frozen:
            self.window_faults |= self.F.LOW_EXCITATION
        self.last_counter = s.counter
        self.last_result = r
        self.received(t_dec)                 # after the accounting: a log error here leaves the command counted
        if self.log is not None:
            wall = t_sent + self.log_offset_ns
            w = self.log.write
            if self.log_frames:
                w("/can/tx", sent_frame(fid, data, wall), wall)
            if self.log_compact:     # log.record=compact: one record (readers expand it into the two below)
                w(TOPIC_STEP_COMPACT, compact_step(self.step_index, s, r, dt_s, restart, self.law_name,
                                                   (t_rx_ns, t1 - t0, lat)), wall)
            else:
                w("/controller/sample", {"counter": s.counter, "z_def_m": s.z_def_m, "v_def_mps": s.v_def_mps,
                                         "f_d_n": s.f_d_n, "z_s_m": s.z_s_m, "dz_s_mps": s.dz_s_mps,
                                         "i_meas_a": s.i_meas_a, "dt_s": dt_s, "restart": restart}, wall)
                w("/controller/step", step_record(self.step_index, s, r, self.law_name,
                                                  {"t_rx_ns": t_rx_ns, "compute_ns": t1 - t0, "latency_ns": lat}), wall)
            if not self.step_index % self.view_every:      # what the Foxglove layout plots (logschemas.VIEW)
                w(TOPIC_VIEW, view_record(self.step_index, s, r, self.law_name, lat, t1 - t0), wall)
            ph.add(P_LOG, clock() - t_sent)
        self.step_index += 1

    def check_timeout(self, now: int) -> None:
        """Enter the safe state when no valid sample came for safety.sample_timeout_ms.

        The assembler is deliberately not resynchronised here: a slow (lockstep) plant keeps its counters
        continuous, and dropping a pending first half at this moment lost the sample whose second frame
        was about to arrive. After a real silence the first frames' counters jump; the assembler rejects
        that one sample (counted as counter_jump) and resynchronises itself to it."""
        S = self.S
        missing_since = self.last_sample_ns if self.last_sample_ns is not None else self.start_ns
        if self.state in (S.INIT, S.RUNNING) and now - missing_since > self.timeout_ns:
            self.set_state(S.SAFE, f"no valid sample for {(now - missing_since) / 1e6:.1f} ms")
            self.counters.safe_entries += 1
            self.next_safe_ns = now

    def check_bus(self, now: int) -> None:
        """Report send failures (rate-limited) and reopen the bus when its interface went away.

        A SocketCAN socket whose interface was deleted keeps failing (ENXIO) even after an interface of
        the same name is back, since it is bound to the old ifindex; link down/up needs no reopen."""
        tx = self.tx
        if tx.errors != self.prev_tx_errors:
            self.prev_tx_errors = tx.errors
            self.rl.warning("tx_error", "send failed on %s: %s (%d send errors so far)", self.bus_name,
                            tx.last_error, tx.errors)
            if tx.last_errno in BUS_GONE_ERRNOS:
                self.bus_gone = True
        if not self.bus_gone or self.reopen_bus is None or now < self.next_reopen_ns:
            return
        self.next_reopen_ns = now + BUS_REOPEN_PERIOD_NS
        try:
            new = self.reopen_bus()
        except Exception as e:  # noqa: BLE001 - still gone: keep the safe state, retry in a second
            self.counters.bus_reopen_failures += 1
            self.rl.warning("bus_reopen", "cannot reopen %s yet: %s", self.bus_name, e)
            return
        old, self.bus, self.bus_gone = self.bus, new, False
        try:
            old.shutdown()
        except Exception:  # noqa: BLE001
            pass
        self.counters.bus_reopens += 1
        log.warning("bus %s reopened (its interface had gone away)", self.bus_name)
        self.event("warning", "bus", "reopened", f"bus {self.bus_name} reopened after its interface went away")

    def check_foreign(self) -> None:
        """Another node sending our IDs: count, log the first frames, raise ForeignSender."""
        n = self.own.foreign
        if n == self.prev_foreign:
            return
        new = n - self.prev_foreign
        self.prev_foreign = n
        self.counters.foreign_sender_frames = n
        self.window_foreign = True
        for _ in range(new):
            self.digest.add("foreign_sender", self.clock(), text="a frame with one of our IDs that we did not send")
        first = ", ".join(f"0x{i:X}#{d}" for i, d in self.own.first_foreign[:5])
        self.rl.warning("foreign", "another node sends our IDs: %d frames so far (first: %s)", n, first)
        self.event("warning", "bus", "foreign_sender", f"{n} frames with our IDs from another sender; first: {first}")

    def start_hold(self, t_rx_ns: int) -> None:
        """A sample's first half was handled in the turn at `t_rx_ns`: housekeeping waits for its second
        half (`housekeeping_held`), unless a hold started less than 2 * hold_ns ago. So whatever the frames
        (one half only, a babbling node), housekeeping waits at most hold_ns at a time and at least half the
        time not at all: the safe-state fallback, status frames and the watchdog keep going."""
        if self.hold_ns and (self.hold_start_ns is None or t_rx_ns - self.hold_start_ns >= 2 * self.hold_ns):
            self.half_turn_ns = self.hold_start_ns = t_rx_ns

    def housekeeping_held(self, now: int) -> bool:
        """True while a sample's first half waits for its second half, for at most `hold_ns` after it
        was handled: the sample's command waits for that frame, so housekeeping waits too.

        A function of the handled frames and the clock alone, so the whole-daemon replay
        (tools/daemon_replay.py), which runs the same frames at their logged times, holds off in the
        same turns, and a held turn changes nothing."""
        half = self.half_turn_ns
        if half is None:
            return False
        if now - half < self.hold_ns:
            self.counters.held_turns += 1
            return True
        self.half_turn_ns = None
        return False

    def periodic(self, now: int) -> bool:
        """Safe-state timer, status frames, sd_notify, GC in slack time; nothing while held
        (`housekeeping_held`). False when held."""
        if self.housekeeping_held(now):
            return False
        S = self.S
        self.turn_ns = now
        if self.log is not None:
            self.log.flush()
        self.check_timeout(now)
        self.check_bus(now)
        self.check_foreign()
        if self.log is not None:
            rec = self.digest.take(now)
            if rec is not None:
                self.log.write("/events", rec, self.log_time())
        if self.state == S.SAFE and now >= self.next_safe_ns:
            fid, data = self.codec.encode_command(self.fallback_a, self.MODE_FALLBACK, self.last_counter)
            send_frame(self.bus, fid, data, self.tx, own=self.own)
            self.counters.fallback_commands += 1
            if self.log_frames:
                wall = self.log_time()
                self.log.write("/can/tx", sent_frame(fid, data, wall), wall)
            self.next_safe_ns += self.period_ns
            if now - self.next_safe_ns > self.period_ns:      # missed periods are skipped, not burst
                self.next_safe_ns = now + self.period_ns
        if now >= self.next_status_ns:
            self.send_status(now)
            self.next_status_ns += self.status_period_ns
            if now - self.next_status_ns > self.status_period_ns:
                self.next_status_ns = now + self.status_period_ns
        if now >= self.next_notify_ns:
            self.rx_clock.resync()
            self.update_timing_figures()
            self.notifier.status(self.status_line())
            self.n_latency.reset()
            self.next_notify_ns = now + STATUS_NOTIFY_PERIOD_NS
        self.notifier.watchdog_if_due(now)
        if self.rotate_period_ns and now >= self.next_rotate_ns:       # bounded memory on long runs
            self.next_rotate_ns = now + self.rotate_period_ns
            self.rotate_log()
        if self.gc_managed and now >= self.next_gc_ns:
            gc.collect(0)
            self.counters.gc_runs += 1
            self.next_gc_ns = now + GC_PERIOD_NS
        return True

    def next_deadline(self) -> int:
        """When the loop must turn even without a frame. While samples flow (RUNNING), the status frame and
        the notification are woken for `TIMER_LATE_PERIODS` late: the next sample's turn, whose `periodic`
        runs them once they are due, right after its command, nearly always comes first, so they do not run
        on a turn of their own that a sample can arrive into. Only the wake-up moves; what a turn does at a
        given time is unchanged (the whole-daemon replay runs turns at the logged times)."""
        late = self.timer_late_ns if self.state == self.S.RUNNING else 0
        d = min(self.next_status_ns, self.next_notify_ns) + late
        if self.state == self.S.SAFE:
            d = min(d, self.next_safe_ns)
        else:
            missing_since = self.last_sample_ns if self.last_sample_ns is not None else self.start_ns
            d = min(d, missing_since + self.timeout_ns + 1)
        if self.notifier.watchdog_interval_ns:
            d = min(d, self.clock() + self.notifier.watchdog_interval_ns // 2)
        if self.half_turn_ns is not None:    # held: nothing of the above runs before the hold's end
            d = max(d, self.half_turn_ns + self.hold_ns)
        return d

    # ---------------------------------------------------------------- helpers
    def log_time(self) -> int:
        """The log time of what the current loop turn writes (see `log_offset_ns`)."""
        return self.turn_ns + self.log_offset_ns

    def set_state(self, new, why: str) -> None:
        old = self.state
        self.state = new
        level = "warning" if new == self.S.SAFE else "info"
        # rate-limited per transition: flapping samples must not flood the journal
        self.rl.log(logging.WARNING if new == self.S.SAFE else logging.INFO, ("state", old, new),
                    "state %s -> %s (%s)", self.S(old).name.lower(), self.S(new).name.lower(), why)
        self.event(level, "state", self.S(new).name.lower(), f"{self.S(old).name.lower()} -> "
                   f"{self.S(new).name.lower()}: {why}")

    def event(self, level: str, kind: str, code: str, message: str) -> None:
        if self.log is not None:
            self.log.write("/events", {"level": level, "kind": kind, "code": code, "message": message,
                                       "counters": {"samples": self.counters.samples}}, self.log_time())

    # ---------------------------------------------------------------- run
    def run(self, should_stop, take_rotate=lambda: False, max_samples: int | None = None) -> dict:
        """The loop until `should_stop()`; returns the summary (its "fatal" is set when the daemon had
        to end because of a fault it cannot survive; it still went through STOPPING)."""
        clock = self.clock
        while not should_stop():
            failed = False
            try:
                if self.stall_at_ns is not None and clock() >= self.stall_at_ns:
                    self.stall_at_ns = None
                    log.warning("debug.stall_s: stalling the control loop for %.3f s (test hook)", self.stall_s)
                    time.sleep(self.stall_s)
                msg = self.receive(self.next_deadline())
                if msg is not None:
                    t_rx = clock()
                    self.check_timeout(t_rx)
                    self.on_frame(msg, t_rx)
            except Exception as e:  # noqa: BLE001 - contained: counted, safe state, the loop goes on
                failed = self.contain("frame", e)
            try:
                t_hk = clock()
                if self.periodic(t_hk):                 # a held turn is not housekeeping
                    self.phases.add(P_HOUSEKEEPING, clock() - t_hk)
                if take_rotate():
                    self.rotate_log()
            except Exception as e:  # noqa: BLE001
                failed = self.contain("periodic", e)
            if failed:
                self.error_streak += 1
                if self.error_streak >= MAX_ERROR_STREAK:
                    self.fatal = (f"every loop turn failed {self.error_streak} times in a row; last: "
                                  f"{self.last_error}")
            else:
                self.error_streak = 0
            if self.fatal is not None:
                log.critical("cannot go on: %s; stopping with the fallback current", self.fatal)
                break
            if max_samples is not None and self.counters.samples >= max_samples:
                break
        return self.shutdown()

    last_error = ""

    def contain(self, phase: str, e: Exception) -> bool:
        """An exception inside a loop phase: count it, raise InternalError, enter the safe state (the
        next valid sample resumes control). MemoryError is not survivable: it sets `fatal`."""
        self.counters.internal_errors += 1
        self.phase_errors[phase] = self.phase_errors.get(phase, 0) + 1
        self.last_error = f"{phase}: {type(e).__name__}: {e}"
        self.window_faults |= self.F.INTERNAL_ERROR
        if isinstance(e, MemoryError):
            self.fatal = self.last_error
        tb = traceback.extract_tb(e.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        self.rl.log(logging.ERROR, ("internal", phase), "internal error in the %s phase, contained (%d so far): %s%s",
                    phase, self.counters.internal_errors, self.last_error, where)
        try:
            self.event("error", "internal", phase, self.last_error)
            if self.state in (self.S.INIT, self.S.RUNNING):
                self.set_state(self.S.SAFE, f"internal error in {phase}")
                self.counters.safe_entries += 1
                self.next_safe_ns = self.clock()
                # the next valid sample resumes: pretend the last one is older than the timeout
                self.last_sample_ns = None
                self.start_ns = self.clock() - self.timeout_ns - 1
        except Exception:  # noqa: BLE001 - reporting must not make it worse
            pass
        return True

    def rotate_log(self) -> None:
        """SIGHUP: continue the log in <stem>-NNN.mcap; the file is opened by the LogRotator thread."""
        if self.rotator is None:
            return
        self.counters.rotations += 1
        self.rotator.request(f"{self.log.paths[0].stem}-{self.counters.rotations:03d}")

    def shutdown(self) -> dict:
        """Send the fallback current, a Stopping status, and return the run summary."""
        self.turn_ns = self.clock()
        if self.log is not None:
            self.log.flush()
        self.notifier.stopping()
        self.set_state(self.S.STOPPING, "stop requested" if self.fatal is None else f"fatal: {self.fatal}")
        fid, data = self.codec.encode_command(self.fallback_a, self.MODE_FALLBACK, self.last_counter)
        send_frame(self.bus, fid, data, self.tx, own=self.own)
        try:
            if self.log_frames:                       # the last command on the bus is in the log too
                wall = self.log_time()
                self.log.write("/can/tx", sent_frame(fid, data, wall), wall)
            self.send_status(self.turn_ns)
            if self.log is not None:
                rec = self.digest.take(self.turn_ns, force=True)
                if rec is not None:
                    self.log.write("/events", rec, self.log_time())
        except Exception as e:  # noqa: BLE001 - the fallback current is out; the summary must follow
            log.error("final status frame failed: %s", e)
        if self.rotator is not None:
            self.rotator.stop()                       # a pending rotation ends before the log is closed
        return self.summary()
