"""The sample's critical path (issue 13, docs/timing.md): between a sample's two frames the controller does
only what its command needs. Housekeeping waits up to `timing.housekeeping_hold_us` for the second half, and
the received frames' /can/rx records are held and written after the command, in the same order and with
the same log times as if written at once. Deterministic: injected clock, scripted frames, no sockets.
"""
from __future__ import annotations

import sys
from pathlib import Path

import can
import pytest

from mrd.wire.codec import Codec
from mrd.service.config import SCHEMA, migrate_logged_config
from mrd.service.daemon import ControllerDaemon

from _fakebus import TraceBus as _Bus, TraceLog as _Trace, TraceSink as _Sink, frames_of_sample, smooth_sample

US = 1_000
sys.path.insert(0, str(Path(__file__).parent / "golden"))      # regenerate.py: the golden runs' recipe


def _daemon(hold_us: float = 250.0, log: bool = True):
    trace = _Trace()
    now = [1_000_000_000]
    codec = Codec()
    cfg = SCHEMA.load(None, [f"timing.housekeeping_hold_us={hold_us}"])
    d = ControllerDaemon(cfg, _Bus(trace), codec, _Sink(trace) if log else None, clock=lambda: now[0],
                         wall=lambda: now[0])
    return d, codec, now, trace


def _frames(codec, k):
    return frames_of_sample(codec, smooth_sample(k))


def _feed(d, now, msg, t):
    now[0] = t
    msg.timestamp = t / 1e9
    d.check_timeout(t)
    d.on_frame(msg, t)


def _warm_up(d, codec, now, n=5):
    """n samples 1 ms apart, each with its loop turns, as run() does."""
    t = now[0]
    for k in range(n):
        t += 1_000 * US
        a, b = _frames(codec, k)
        _feed(d, now, a, t)
        d.periodic(t)
        _feed(d, now, b, t + 20 * US)
        d.periodic(t + 20 * US)
    return t + 20 * US


def _status_sends(d, codec):
    return sum(1 for m in d.bus.sent if m.arbitration_id == codec.CONTROLLER_STATUS_ID)


def test_a_status_frame_due_between_the_halves_waits_for_the_command():
    d, codec, now, trace = _daemon()
    t = _warm_up(d, codec, now)
    assert d.state == d.S.RUNNING
    d.next_status_ns = t + 500 * US                     # the status frame is due between the next halves
    a, b = _frames(codec, 5)
    t1 = t + 490 * US
    _feed(d, now, a, t1)
    n0 = _status_sends(d, codec)
    d.periodic(t1 + 20 * US)                            # due, but the sample's second half is on its way
    assert _status_sends(d, codec) == n0
    assert d.counters.held_turns >= 1
    assert d.next_deadline() >= t1 + 250 * US           # nothing wakes the loop before the hold ends
    _feed(d, now, b, t1 + 40 * US)
    sent = [m.arbitration_id for m in d.bus.sent]
    assert sent[-1] == codec.CURRENT_COMMAND_ID         # the command went out first
    d.periodic(t1 + 45 * US)
    assert _status_sends(d, codec) == n0 + 1            # then the status frame, in the same loop turn


def test_the_hold_ends_after_housekeeping_hold_us_when_no_second_half_comes():
    d, codec, now, _ = _daemon(hold_us=250.0)
    t = _warm_up(d, codec, now)
    d.next_status_ns = t + 900 * US
    a, _b = _frames(codec, 5)
    t1 = t + 1_000 * US
    _feed(d, now, a, t1)
    n0 = _status_sends(d, codec)
    d.periodic(t1 + 249 * US)
    assert _status_sends(d, codec) == n0
    d.periodic(t1 + 250 * US)                           # the hold is over: housekeeping runs
    assert _status_sends(d, codec) == n0 + 1
    assert d.half_turn_ns is None
    assert d.next_deadline() > t1 + 250 * US            # no wake-up left over from the hold


def test_hold_zero_runs_housekeeping_in_every_turn_as_before():
    d, codec, now, _ = _daemon(hold_us=0.0)
    t = _warm_up(d, codec, now)
    d.next_status_ns = t + 100 * US
    a, _b = _frames(codec, 5)
    _feed(d, now, a, t + 200 * US)
    n0 = _status_sends(d, codec)
    d.periodic(t + 201 * US)
    assert _status_sends(d, codec) == n0 + 1
    assert d.counters.held_turns == 0


def test_the_safe_state_fallback_waits_too_but_at_most_the_hold():
    d, codec, now, _ = _daemon()
    t = now[0] + 10_000 * US                            # no sample yet: the safe state, fallback at 1 kHz
    d.periodic(t)
    assert d.state == d.S.SAFE
    n0 = len(d.bus.sent)
    a, _b = _frames(codec, 0)
    _feed(d, now, a, t + 1_000 * US)
    d.periodic(t + 1_100 * US)                          # a fallback is due, the half waits
    assert len(d.bus.sent) == n0
    d.periodic(t + 1_250 * US)
    assert len(d.bus.sent) == n0 + 1
    assert d.bus.sent[-1].arbitration_id == codec.CURRENT_COMMAND_ID


def test_received_frames_are_logged_after_the_command_with_their_own_times():
    d, codec, now, trace = _daemon()
    t = _warm_up(d, codec, now)
    trace.events.clear()
    a, b = _frames(codec, 5)
    t1, t2 = t + 1_000 * US, t + 1_020 * US
    _feed(d, now, a, t1)
    d.periodic(t1 + 5 * US)
    assert trace.events == []                           # nothing written between the halves
    _feed(d, now, b, t2)
    off = d.log_offset_ns
    send = trace.events.index(("send", codec.CURRENT_COMMAND_ID))
    logs = [e for e in trace.events if e[0] == "log"]
    # the command is on the bus before either frame's record is written...
    assert send == 0 and trace.events[1:3] == [("log", "/can/rx", t1 + off), ("log", "/can/rx", t2 + off)]
    # ...and the log holds what an immediate write gave: the two frames at their turn times, then the
    # command and the step record at the send time
    assert [e[1] for e in logs] == ["/can/rx", "/can/rx", "/can/tx", "/controller/step_compact"]
    assert logs[2][2] == logs[3][2] >= t2 + off


def test_a_rejected_frame_after_a_held_half_keeps_the_log_order():
    """A frame rejected between the halves (unknown ID) is written at once, low priority: the held first
    half is written before it, so the file order is the arrival order."""
    d, codec, now, trace = _daemon()
    t = _warm_up(d, codec, now)
    trace.events.clear()
    a, _b = _frames(codec, 5)
    _feed(d, now, a, t + 1_000 * US)
    junk = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    _feed(d, now, junk, t + 1_010 * US)
    off = d.log_offset_ns
    rx = [e for e in trace.events if e[:2] == ("log", "/can/rx")]
    assert rx == [("log", "/can/rx", t + 1_000 * US + off), ("log", "/can/rx", t + 1_010 * US + off)]


def test_held_frames_are_written_at_shutdown():
    d, codec, now, trace = _daemon()
    t = _warm_up(d, codec, now)
    a, _b = _frames(codec, 5)
    _feed(d, now, a, t + 1_000 * US)
    trace.events.clear()
    d.shutdown()
    assert trace.events[0] == ("log", "/can/rx", t + 1_000 * US + d.log_offset_ns)


def test_the_hold_is_at_most_half_the_period():
    from mrd.config import ConfigError
    with pytest.raises(ConfigError, match="more than half the period"):
        SCHEMA.load(None, ["timing.housekeeping_hold_us=501"])
    assert SCHEMA.load(None, ["timing.housekeeping_hold_us=500"])["timing.housekeeping_hold_us"] == 500.0
    with pytest.raises(ConfigError, match="more than half the period"):
        SCHEMA.load(None, ["timing.period_ms=0.2", "timing.housekeeping_hold_us=250"])


def test_a_log_from_before_the_hold_replays_without_it():
    old = SCHEMA.defaults().as_dict()
    del old["timing"]["housekeeping_hold_us"]
    assert SCHEMA.load_dict(migrate_logged_config(old))["timing.housekeeping_hold_us"] == 0.0
    new = SCHEMA.defaults().as_dict()
    assert SCHEMA.load_dict(migrate_logged_config(new))["timing.housekeeping_hold_us"] == 250.0


def test_a_fresh_faults_run_with_the_hold_replays_through_the_whole_daemon(tmp_path):
    """Every fault kind (dropped, corrupted, delayed frames, silences: first halves that never complete)
    with the hold on: the whole-daemon replay, which runs periodic at the logged times, reproduces every
    command, status frame, step and counter."""
    from mrd.tools import daemon_replay as dr
    from regenerate import FAULTS_PLANT, FAULTS_SCENARIO, lockstep_run

    ctrl, _, _ = lockstep_run(tmp_path, 0.6, scenario=str(FAULTS_SCENARIO), plant_log=False,
                              plant_overrides=FAULTS_PLANT)
    res = dr.daemon_replay(ctrl)
    assert res.ok, res.first.text() if res.first else res.differing
    assert all(res.outputs[k] > 0 for k in dr.KINDS), res.outputs
    from mrd.log.reader import iter_messages
    last = {}
    for m in iter_messages(ctrl, ["/controller/status"]):
        last = m[2]["counters"]
    assert last["held_turns"] > 0 and last["safe_entries"] > 0 and last["rejected"] > 0


class _SimBus:
    """A bus on a simulated clock: frames arrive at scripted times; recv(timeout) costs 1 us and advances the
    clock to the next frame or to the timeout. Handling takes no simulated time."""

    def __init__(self, frames, now):
        self.frames, self.now, self.i = frames, now, 0
        self.sent: list[tuple[int, int]] = []           # (clock, frame id)
        self.calls = 0

    def recv(self, timeout=None):
        self.calls += 1
        self.now[0] += 1 * US                           # a receive costs a microsecond (a spinning loop ends)
        due = self.now[0] + int((timeout or 0) * 1e9)
        if self.i < len(self.frames) and self.frames[self.i][0] <= due:
            t, msg = self.frames[self.i]
            self.i += 1
            self.now[0] = max(self.now[0], t)
            msg.timestamp = t / 1e9
            return msg
        self.now[0] = due
        return None

    def send(self, msg, timeout=None):
        self.sent.append((self.now[0], msg.arbitration_id))

    def shutdown(self):
        pass


def _flowing_run(late_ns: int | None = None):
    """A second of samples, 1 ms apart, the second half 30 us after the first, through `run()` on a simulated
    clock; returns the status frames sent while samples flowed, each as (sent right after a command in the
    same turn, how late after its due time in ns)."""
    codec = Codec()
    now = [1_000_000_000]
    frames = []
    for k in range(1000):
        a, b = _frames(codec, k)
        t = now[0] + 1_000 * US * (k + 1) + 137 * US        # off the status grid
        frames += [(t, a), (t + 30 * US, b)]
    bus = _SimBus(frames, now)
    cfg = SCHEMA.load(None, ["log.enabled=false"])
    d = ControllerDaemon(cfg, bus, codec, None, clock=lambda: now[0], wall=lambda: now[0])
    if late_ns is not None:
        d.timer_late_ns = late_ns
    grid0, period = d.next_status_ns, d.status_period_ns
    d.run(lambda: bus.i >= len(frames))
    out = []
    for i, (t, fid) in enumerate(bus.sent):
        if fid == codec.CONTROLLER_STATUS_ID and frames[0][0] + 10_000 * US < t < frames[-1][0]:
            due = grid0 + (t - grid0) // period * period
            out.append((bus.sent[i - 1] == (t, codec.CURRENT_COMMAND_ID), t - due))
    assert d.counters.samples == 1000 and d.counters.held_turns >= 999
    return out


def test_while_samples_flow_the_status_frame_goes_out_right_after_a_command():
    """Every status frame is sent in a sample's turn right after its command (its wake-up is 1.5 periods
    late, so the next sample comes first), at the status rate, at most 1.5 periods late."""
    sends = _flowing_run()
    assert 45 <= len(sends) <= 50
    assert all(after_command for after_command, _ in sends), sends
    assert max(late for _, late in sends) <= 1_500 * US
    # woken on time instead, they go out on timer turns of their own, between samples
    on_time = _flowing_run(late_ns=0)
    assert 45 <= len(on_time) <= 50 and not any(after_command for after_command, _ in on_time)


def test_the_status_wake_up_is_late_only_while_samples_flow():
    d, codec, now, _ = _daemon()
    d.next_status_ns = now[0] + 100 * US
    assert d.state != d.S.RUNNING
    assert d.next_deadline() <= now[0] + 100 * US
    t = _warm_up(d, codec, now)
    d.next_status_ns = t + 100 * US
    d.next_notify_ns = t + 10_000_000 * US
    assert d.state == d.S.RUNNING
    assert d.next_deadline() == t + 100 * US + d.timer_late_ns == t + 1_600 * US


def test_a_held_turn_does_not_spin_when_a_deadline_is_due_inside_the_hold():
    """In the safe state with a fallback due, a first half arrives: the loop sleeps until the hold's end
    (or the second half), it does not turn over and over on a deadline it may not act on."""
    d, codec, now, _ = _daemon()
    t = now[0] + 10_000 * US
    d.periodic(t)
    assert d.state == d.S.SAFE
    a, _b = _frames(codec, 0)
    t1 = t + 1_000 * US
    _feed(d, now, a, t1)
    assert d.next_safe_ns <= t1                          # a fallback is due now...
    assert d.next_deadline() == t1 + 250 * US            # ...but the hold ends first


def _babble(hold_us: float):
    """20 ms of samples, then 40 ms of DamperSensors frames only (valid, counters advancing, every 100 us:
    a node whose partner died, babbling at 10 kHz), through run() on the simulated clock."""
    codec = Codec()
    now = [1_000_000_000]
    frames = []
    for k in range(20):
        a, b = _frames(codec, k)
        t = now[0] + 1_000 * US * (k + 1)
        frames += [(t, a), (t + 30 * US, b)]
    t_babble = frames[-1][0] + 500 * US
    for j in range(400):
        a, _b = _frames(codec, 20 + j)
        frames.append((t_babble + 100 * US * j, a))
    bus = _SimBus(frames, now)
    cfg = SCHEMA.load(None, ["log.enabled=false", f"timing.housekeeping_hold_us={hold_us}"])
    d = ControllerDaemon(cfg, bus, codec, None, clock=lambda: now[0], wall=lambda: now[0])
    d.run(lambda: bus.i >= len(frames))
    fallback = sum(1 for t, fid in bus.sent if fid == codec.CURRENT_COMMAND_ID and t > t_babble)
    status = sum(1 for t, fid in bus.sent if fid == codec.CONTROLLER_STATUS_ID and t > t_babble)
    return d, fallback, status, bus.calls


def test_one_half_babbling_cannot_hold_housekeeping_off():
    """A hold starts at most once in twice its length: the fallback current and the status frames go on in
    the safe state however fast first halves come, nearly as without the hold, and the loop does not spin."""
    d0, fallback0, status0, calls0 = _babble(0.0)
    d, fallback, status, calls = _babble(250.0)
    assert d.counters.safe_entries >= 1 and d0.counters.safe_entries >= 1
    assert fallback0 >= 30 and fallback >= 0.8 * fallback0, (fallback, fallback0)
    assert status >= status0 - 1 >= 1
    # a hold per 500 us at most, 250 us long: about 2.5 of every 5 babbled frames' turns are held, not all
    assert d.counters.held_turns <= 20 + 0.7 * 400, d.counters.held_turns
    assert calls <= 2 * calls0


def test_the_second_frames_record_is_kept_when_its_step_raises():
    """The frame that completes a sample gets its /can/rx record after the send (`received`); when the step
    raises instead (an internal error, contained by `run`), the record is still held, not lost."""
    d, codec, now, trace = _daemon()
    t = _warm_up(d, codec, now)
    d.log.flush()
    before = sum(1 for e in trace.events if e[:2] == ("log", "/can/rx"))

    class Broken:
        def step(self, *a):
            raise RuntimeError("a broken step")
    d.core = Broken()
    a, b = _frames(codec, 5)
    _feed(d, now, a, t + 1_000 * US)
    with pytest.raises(RuntimeError):
        _feed(d, now, b, t + 1_020 * US)
    assert d.rx_pending is None
    d.log.flush()
    assert sum(1 for e in trace.events if e[:2] == ("log", "/can/rx")) == before + 2


def test_a_stale_samples_frames_are_held_before_its_event():
    """A sample rejected as stale: both frames' /can/rx records come before its `stale` event, as they did
    when the record was held before the checks (the whole-daemon replay rebuilds turns from this order)."""
    trace = _Trace()
    now = [1_000_000_000]
    codec = Codec()
    cfg = SCHEMA.load(None, ["safety.max_sample_age_ms=1.0"])
    d = ControllerDaemon(cfg, _Bus(trace), codec, _Sink(trace), clock=lambda: now[0], wall=lambda: now[0])
    t = _warm_up(d, codec, now)
    d.log.flush()
    n0 = len(trace.events)
    a, b = _frames(codec, 5)
    _feed(d, now, a, t + 1_000 * US)
    _feed(d, now, b, t + 3_000 * US)                # 2 ms after its first half: stale
    assert d.counters.stale_samples == 1
    d.log.flush()
    topics = [e[1] for e in trace.events[n0:] if e[0] == "log"]
    assert topics[:3] == ["/can/rx", "/can/rx", "/events"], topics
