"""The controller daemon's reports: the ControllerStatus frames (state, fault bits, and one multiplexed
estimate or timing slot per frame), the /controller/status record, the STATUS= line, the counters and
rejection counts, and the exit summary. A mixin of `mrd.service.daemon.ControllerDaemon`, whose state it
reads; of its own it holds only constants taken once (`init_status`)."""
from __future__ import annotations

import math


from mrd.daemon_shell.shell import log_health
from mrd.logschemas import sent_frame
from mrd.timing import peak_rss_mb
from mrd.wire.bus import kernel_drops
from mrd.wire.traffic import send_frame
from mrd.wire.frames import Status


class _MissingBit:
    """A FaultBits bit the DBC does not have: `f | bit` raises AttributeError(name), as `Fault.NAME` did."""

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name

    def __ror__(self, other):
        raise AttributeError(self.name)


class StatusReports:
    """ControllerDaemon's reporting half (see the module docstring)."""

    def init_status(self) -> None:
        """What the status path takes once instead of at every frame (issue 28: `send_status` cost 200-530 us a
        status frame, most of the housekeeping phase's p99): the enum members and fault bits as plain values
        (an IntFlag `|` and an enum call are Python code), the state names, the rejection keys. Called by
        ControllerDaemon.__init__; the frames and records are the same bit for bit
        (tests/test_status_stream.py)."""
        S, F = self.S, self.F
        self._safe = S.SAFE
        # a bit an older DBC lacks (a replayed log's) fails where it is used, as the enum's attribute did
        self._bit_timeout, self._bit_bad, self._bit_tx, self._bit_foreign, self._bit_log = (
            int(F[n]) if n in F.__members__ else _MissingBit(n)
            for n in ("SAMPLE_TIMEOUT", "BAD_FRAMES", "TX_ERROR", "FOREIGN_SENDER", "LOG_FAILURE"))
        self._state_names = {s: s.name.lower() for s in S}
        self._rx_src = None
        self._rx_keys = ()

    def faults_now(self) -> int:
        f = int(self.window_faults)
        if self.state == self._safe:
            f |= self._bit_timeout
        if self.assembler.stats.rejected != self.prev_rejected:
            f |= self._bit_bad
        if self.tx.dropped != self.prev_tx_dropped:
            f |= self._bit_tx
        if self.window_foreign:
            f |= self._bit_foreign
        if self.log_watch.check():         # failing now, or lost messages in this status period
            f |= self._bit_log
        return f

    def log_state(self) -> dict:
        """The log's health for STATUS=, /controller/status and the summary."""
        if self.log is None:
            return {"state": "off"}
        return log_health(self.log.sink.stats())

    def send_status(self, now: int) -> None:
        faults = self.faults_now()
        r = self.last_result
        # before the first sample the initial estimates; baseline laws have no W_hat: 0 on the wire
        # (receivers reject non-finite status values, so NaN is never sent)
        if r is None:
            law, est = self.core.law, self.core.estimator
            theta, W, exc = tuple(est.theta), tuple(getattr(law, "W", ())), 0.0
        else:
            theta, W, exc = r.theta, r.W, r.excitation
        tn = self.timing_now
        # non-finite values go out as 0 (receivers reject them); all finite, the estimates as they are
        isf = math.isfinite
        W = (W if all(map(isf, W)) else tuple(v if isf(v) else 0.0 for v in W)) if W else (0.0,) * 4
        if not all(map(isf, theta)):
            theta = tuple(v if isf(v) else 0.0 for v in theta)
        st = Status(int(self.state), faults, exc if isf(exc) else 0.0, W, theta, tn["latency_p99_us"] or 0.0,
                    tn["compute_p99_us"] or 0.0, float(self.counters.overruns))
        fid, data = self.codec.encode_status(st)
        send_frame(self.bus, fid, data, self.tx, own=self.own)
        self.counters.status_frames += 1
        if self.log is not None:
            wall = self.log_time()
            if self.log_frames:
                self.log.write("/can/tx", sent_frame(fid, data, wall), wall)
            if self.counters.status_frames % 10 == 1:     # full status record at a few Hz
                self.log.write("/controller/status", {
                    "state": self._state_names[self.state], "faults": faults,
                    "timing": dict(self.timing_now),
                    "counters": self.counter_dict(), "log": self.log_state()}, wall)
        self.window_faults = 0
        self.window_foreign = False
        self.prev_rejected = self.assembler.stats.rejected
        self.prev_tx_dropped = self.tx.dropped

    def counter_dict(self) -> dict:
        c = vars(self.counters).copy()
        rej = self.assembler.stats.rejections
        if rej is not self._rx_src or len(rej) != len(self._rx_keys):    # every Reason is a key, in one order
            self._rx_src, self._rx_keys = rej, tuple(f"rx_{k.value}" for k in rej)
        c.update(zip(self._rx_keys, rej.values()))
        c.update(tx_sent=self.tx.sent, tx_dropped=self.tx.dropped, tx_enobufs=self.tx.enobufs,
                 tx_errors=self.tx.errors,
                 lost_frames=self.assembler.stats.lost_frames)
        if self.log is not None:
            c["log_dropped"] = self.log.dropped
        return c

    def rejection_counts(self) -> dict:
        """Rejected frames and samples by reason (codec reasons plus the daemon's own checks)."""
        r = {k.value: v for k, v in self.assembler.stats.rejections.items() if v}
        for k, v in (("stale_sample", self.counters.stale_samples), ("stuck_sensor", self.counters.stuck_samples),
                     ("implausible_change", self.counters.implausible_samples),
                     ("foreign_sender", self.own.foreign), ("recv_error", self.counters.recv_errors),
                     ("error_frame", self.own.error_frames), ("remote_frame", self.own.remote_frames),
                     ("fd_frame", self.own.fd_frames)):
            if v:
                r[k] = v
        return r

    def update_timing_figures(self) -> None:
        """Once a second: the latency of the samples since the last update and the run's compute p99,
        for STATUS=, the ControllerStatus timing slots and the /controller/status record."""
        n = self.n_latency
        self.timing_now = {
            "samples": n.count,
            "latency_p50_us": n.percentile_us(0.5) if n.count else None,
            "latency_p99_us": n.percentile_us(0.99) if n.count else None,
            "latency_max_us": n.max_ns / 1e3 if n.count else None,
            "compute_p99_us": self.h_compute.percentile_us(0.99) if self.h_compute.count else None,
        }

    def status_line(self) -> str:
        """The STATUS= text: state, counters and the latency of the samples since the previous one."""
        t, c = self.timing_now, self.counters
        if t["samples"]:
            lat = (f"last {t['samples']} latency p50 {t['latency_p50_us']:.0f} us p99 {t['latency_p99_us']:.0f} us "
                   f"max {t['latency_max_us']:.0f} us")
        else:
            lat = "no samples lately"
        if self.log is None:
            logs = "log off"
        else:
            err = self.log.stats().error
            logs = f"log FAILING ({err}; retrying)" if err else "log ok"
        return (f"{self.S(self.state).name.lower()}: {c.samples} samples, {lat}, {c.overruns} overruns, "
                f"{c.rejected} rejected frames, {c.safe_entries} safe-state entries, {logs}")

    def summary(self) -> dict:
        return {"max_rss_mb": peak_rss_mb(),
                "samples": self.counters.samples, "latency_us": self.h_latency.summary(),
                "compute_us": self.h_compute.summary(), "sample_period_us": self.h_period.summary(),
                "phases_us": self.phases.summary(),
                "rx_stamps": {"interface": self.rx_clock.used, "fallback_recv_return": self.rx_clock.fallbacks},
                "receive_path": self.rx_note,
                "spin_windows": self.spins,      # timing.spin_us: the waits that polled (0: off)
                "counters": self.counter_dict(), "tx_last_error": self.tx.last_error,
                "log_rotation_open_us": list(self.rotator.open_us) if self.rotator is not None else [],
                "rejections": self.rejection_counts(), "phase_errors": dict(self.phase_errors),
                # frames the kernel dropped before the daemon could read them (udp_multicast; None: unknown)
                "kernel_dropped_frames": kernel_drops(self.bus),
                "fatal": self.fatal, "log": self.log_state(),
                "final_estimates": {"theta_hat": list(self.last_result.theta) if self.last_result else None,
                                    "W_hat": list(self.last_result.W) if self.last_result else None}}
