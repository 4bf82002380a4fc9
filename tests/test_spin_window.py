"""The spin window (`timing.spin_us`, issue 28; docs/timing.md, "The spin window"): while samples flow, the
controller polls its socket instead of sleeping around the time the next sample is due, and while a sample's
second frame is awaited. It changes when a frame is read, never what is done with it.

Deterministic: a bus on simulated time (frames arrive at scripted instants; a wait advances the clock) and a
clock that moves 100 ns a reading, so a polling loop ends.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mrd.service.config import SCHEMA, migrate_logged_config
from mrd.service.daemon import ControllerDaemon
from mrd.wire.codec import Codec

from _fakebus import TraceLog, TraceSink, frames_of_sample, smooth_sample

REPO = Path(__file__).resolve().parents[1]
US = 1_000
MS = 1_000_000
T0 = 1_000_000_000


class SimTime:
    """The one clock of a simulated run: each reading moves it 100 ns (the loop's own work takes time)."""

    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> int:
        self.t += 100
        return self.t


class TimedBus:
    """Frames that arrive at given instants of `SimTime`. `recv(timeout)` returns the next frame if it arrives
    within the timeout (the clock moves to its arrival), else None with the clock moved by the timeout.
    `waits` records every timeout asked for, in ns (0: a poll); `calls` every call."""

    def __init__(self, clock: SimTime, arrivals, echo_after_ns: int | None = None) -> None:
        self.clock, self.arrivals = clock, list(arrivals)     # [(t_ns, can.Message)], in time order
        self.echo_after_ns = echo_after_ns                    # each sent frame comes back this much later
        self.waits: list[int] = []
        self.calls: list[tuple] = []          # (when, timeout ns, arrival of the frame it returned or None)
        self.sent: list = []

    def recv(self, timeout=None):
        ns = int(round(timeout * 1e9))
        self.waits.append(ns)
        now = self.clock.t
        if self.arrivals and self.arrivals[0][0] <= now + ns:
            t, msg = self.arrivals.pop(0)
            self.clock.t = max(now, t)
            msg.timestamp = self.clock.t / 1e9            # wall == monotonic in these runs
            self.calls.append((now, ns, t))
            return msg
        self.clock.t = now + ns
        self.calls.append((now, ns, None))
        return None

    def send(self, msg, timeout=None):
        self.sent.append((self.clock.t, msg.arbitration_id, bytes(msg.data)))
        if self.echo_after_ns is not None:                    # a bus that echoes our own frames (udp_multicast)
            import can

            echo = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False)
            self.arrivals.append((self.clock.t + self.echo_after_ns, echo))
            self.arrivals.sort(key=lambda a: a[0])

    def shutdown(self):
        pass


def _stream(codec, n, first_gap_us=30):
    """n samples 1 ms apart, the second frame `first_gap_us` after the first."""
    out = []
    for k in range(n):
        a, b = frames_of_sample(codec, smooth_sample(k))
        t = T0 + (k + 1) * MS
        out += [(t, a), (t + first_gap_us * US, b)]
    return out


def _daemon(spin_us, arrivals, log=False, echo_after_ns=None):
    clock = SimTime()
    codec = Codec()
    bus = TimedBus(clock, arrivals, echo_after_ns)
    trace = TraceLog()
    cfg = SCHEMA.load(None, [f"timing.spin_us={spin_us}", "log.frames=true"])
    d = ControllerDaemon(cfg, bus, codec, TraceSink(trace) if log else None, clock=clock, wall=clock)
    return d, bus, trace


def _run(spin_us, n=60, log=True, echo_after_ns=None):
    codec = Codec()
    arrivals = _stream(codec, n)
    end = arrivals[-1][0] + 20 * MS          # all read and answered, or 20 ms of silence after the last frame
    d, bus, trace = _daemon(spin_us, arrivals, log, echo_after_ns)
    summary = d.run(lambda: not bus.arrivals and (d.counters.samples >= n or bus.clock.t > end))
    return d, bus, trace, summary


def test_the_default_is_off_and_a_log_without_the_key_replays_with_it_off():
    assert SCHEMA.load(None, [])["timing.spin_us"] == 0.0
    assert migrate_logged_config({"timing": {"period_ms": 1.0}})["timing"]["spin_us"] == 0.0


def test_off_the_loop_never_polls():
    d, bus, _, summary = _run(0.0)
    assert d.counters.samples == 60
    assert 0 not in bus.waits
    assert summary["spin_windows"] == 0


def test_on_the_loop_sleeps_until_the_window_then_polls_until_the_frame():
    """The wait for sample k (due at t_k, its predecessor's first frame plus the period) sleeps until
    t_k - spin, then polls; the first frame is read by a poll, and so is the second (awaited after the first)."""
    d, bus, _, summary = _run(100.0, n=60)
    assert d.counters.samples == 60 and summary["spin_windows"] >= 2 * 59
    for k in range(2, 60):
        t_k = T0 + (k + 1) * MS
        i = next(i for i, c in enumerate(bus.calls) if c[2] == t_k)         # the call that read the first frame
        assert bus.calls[i][1] == 0, (k, bus.calls[i])                      # a poll
        sleep = next(c for c in reversed(bus.calls[:i]) if c[1] > 0)         # the wait before the polls
        assert abs(sleep[0] + sleep[1] - (t_k - 100 * US)) <= 1 * US, (k, sleep)
        j = next(i for i, c in enumerate(bus.calls) if c[2] == t_k + 30 * US)
        assert bus.calls[j][1] == 0 and all(c[1] == 0 for c in bus.calls[i + 1:j]), k   # the second half: polled


def test_our_own_frames_echo_does_not_open_the_window_early():
    """On a bus that echoes our own frames (udp_multicast does, 5 us after each send here), the echo ends the
    wait before the window without a frame: the loop sleeps again, it does not poll the rest of the period
    (it did: 94 % of a core in the first measurement, and the kernel's real-time throttling then held the
    controller off for 50 ms a second)."""
    spin_us = 100.0
    d, bus, _, _ = _run(spin_us, n=60, echo_after_ns=5 * US)
    assert d.counters.samples == 60 and d.own.dropped >= 60          # the echoes came and were dropped as ours
    t_due = [T0 + (k + 1) * MS for k in range(2, 60)]
    for t_k in t_due:                                                # every poll of the wait for sample k
        polls = [c for c in bus.calls if c[1] == 0 and t_k - MS + 100 * US < c[0] < t_k]
        assert polls and min(c[0] for c in polls) >= t_k - spin_us * US - 1 * US, t_k
    assert len([c for c in bus.calls if c[1] == 0]) < 60 * 3 * spin_us * US / 100, "polled beyond the windows"


def test_the_window_is_where_the_next_sample_is_due():
    d, bus, _ = _daemon(100.0, [])
    d.state = d.S.RUNNING
    d.last_stamp_ns = T0
    # before the window: it opens 100 us before T0 + 1 ms and closes 100 us after
    assert d.spin_window(T0 + 500 * US, T0 + 5 * MS) == (T0 + 900 * US, T0 + 1100 * US)
    # the deadline cuts it; past its end there is none
    assert d.spin_window(T0 + 500 * US, T0 + 1000 * US) == (T0 + 900 * US, T0 + 1000 * US)
    assert d.spin_window(T0 + 1100 * US, T0 + 5 * MS) is None
    # a second frame awaited: from now until spin after the first frame's turn
    d.half_turn_ns = T0 + 1000 * US
    assert d.spin_window(T0 + 1020 * US, T0 + 5 * MS) == (T0 + 1020 * US, T0 + 1100 * US)
    # no sample yet: no window
    d.half_turn_ns = d.last_stamp_ns = None
    assert d.spin_window(T0, T0 + 5 * MS) is None


def test_a_frame_inside_the_window_is_read_when_it_arrives():
    """One sample due at T0 + 1 ms arrives 50 us early: the loop is polling by then and reads it at once."""
    codec = Codec()
    a, _ = frames_of_sample(codec, smooth_sample(1))
    d, bus, _ = _daemon(100.0, [(T0 + 950 * US, a)])
    d.state = d.S.RUNNING
    d.last_stamp_ns = T0
    bus.clock.t = T0 + 200 * US
    msg = d.receive(T0 + 5 * MS)
    assert msg is a
    assert bus.clock.t - (T0 + 950 * US) < 2 * US            # read within the poll's granularity
    sleep, *polls = bus.waits
    assert abs(sleep - 700 * US) < 2 * US and polls and set(polls) == {0}


@pytest.mark.parametrize("spin_us", [50.0, 200.0, 500.0])
def test_the_commands_and_the_log_are_the_same_with_the_window_on(spin_us):
    """What is done with each frame does not depend on when it was read: the same commands (ids and bytes),
    the same record topics in the same order and the same counters, with the window on as off; only the
    send times (and with them the records' timing fields) move."""
    _, bus_off, trace_off, s_off = _run(0.0)
    _, bus_on, trace_on, s_on = _run(spin_us)
    assert [m[1:] for m in bus_on.sent] == [m[1:] for m in bus_off.sent]
    assert len([m for m in bus_on.sent if m[1] == Codec().CURRENT_COMMAND_ID]) >= 60
    topics = lambda tr: [e[1] for e in tr.events if e[0] == "log"]
    assert topics(trace_on) == topics(trace_off)
    assert s_on["counters"] == s_off["counters"]


def test_a_window_wider_than_half_the_period_is_refused_with_one_line():
    p = subprocess.run([sys.executable, "-m", "mrd.service", "--print-config", "--set", "timing.spin_us=600"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "timing.spin_us" in p.stderr and "half the period" in p.stderr and "Traceback" not in p.stderr


def test_the_full_cars_controller_refuses_the_spin_window_by_name():
    p = subprocess.run([sys.executable, "-m", "mrd.service", "--vehicle", "full", "--set", "timing.spin_us=100"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2, p.stderr[-1500:]
    assert "timing.spin_us = 100: the spin window is the quarter car's" in p.stderr and "Traceback" not in p.stderr


class FailingBus(TimedBus):
    """A TimedBus whose receive fails at once (EIO), for good."""

    def recv(self, timeout=None):
        self.calls.append((self.clock.t, int(round(timeout * 1e9)), "error"))
        raise OSError(5, "Input/output error")


@pytest.mark.parametrize("now_us", [500, 950])         # before the window opens, and inside it
def test_a_receive_error_in_the_window_ends_the_wait(now_us):
    """A failing socket is not polled for the rest of the window: the first error ends the wait, as it does
    without the window, so the loop's own back-off (after 100 errors in a row, or a bus gone) applies."""
    d, _, _ = _daemon(100.0, [])
    bus = d.rx = FailingBus(d.clock, [])
    d.state = d.S.RUNNING
    d.last_stamp_ns = T0
    bus.clock.t = T0 + now_us * US
    assert d.receive(T0 + 5 * MS) is None
    assert len(bus.calls) == 1 and d.counters.recv_errors == 1


def test_a_deadline_before_the_window_is_kept():
    """The wait never passes its deadline: a deadline before the window opens is a plain sleep until it."""
    d, bus, _ = _daemon(100.0, [])
    d.state = d.S.RUNNING
    d.last_stamp_ns = T0
    assert d.spin_window(T0 + 500 * US, T0 + 800 * US) is None
    bus.clock.t = T0 + 400 * US
    assert d.receive(T0 + 800 * US) is None
    assert bus.clock.t <= T0 + 801 * US and d.spins == 0


class LateWakeBus(TimedBus):
    """A TimedBus whose sleeps end 300 us late (a late wake-up), with nothing to read."""

    def recv(self, timeout=None):
        ns = int(round(timeout * 1e9))
        self.waits.append(ns)
        self.calls.append((self.clock.t, ns, None))
        self.clock.t += ns + (300 * US if ns else 0)
        return None


def test_the_summary_counts_only_waits_that_polled():
    """`spin_windows` counts the waits that polled: a sleep that woke up past the window's end polls
    nothing and is not counted."""
    d, _, _ = _daemon(100.0, [])
    bus = d.rx = LateWakeBus(d.clock, [])
    d.state = d.S.RUNNING
    d.last_stamp_ns = T0
    bus.clock.t = T0 + 500 * US                   # sleeps until 900 us, wakes at 1200: past the window
    d.receive(T0 + 2 * MS)
    assert d.spins == 0 and 0 not in bus.waits
    bus.clock.t = T0 + 950 * US                   # inside the window: polls until its end
    d.receive(T0 + 2 * MS)
    assert d.spins == 1 and 0 in bus.waits


def test_a_late_samples_second_frame_is_polled_for():
    """A sample 300 us late misses its due window (the loop sleeps again); once its first frame is read, the
    loop polls for the second one (the half window), which arrives 30 us later."""
    codec = Codec()
    arrivals = []
    for k in range(20):
        a, b = frames_of_sample(codec, smooth_sample(k))
        t = T0 + (k + 1) * MS + (300 * US if k % 2 else 0)
        arrivals += [(t, a), (t + 30 * US, b)]
    d, bus, _ = _daemon(100.0, arrivals)
    d.run(lambda: not bus.arrivals and d.counters.samples >= 20)
    for k in range(3, 20, 2):
        t_first = T0 + (k + 1) * MS + 300 * US
        i = next(i for i, c in enumerate(bus.calls) if c[2] == t_first)
        assert bus.calls[i][1] > 0, k                                        # the late first frame: a sleep
        j = next(i for i, c in enumerate(bus.calls) if c[2] == t_first + 30 * US)
        assert bus.calls[j][1] == 0, (k, bus.calls[j])                       # its second frame: a poll
