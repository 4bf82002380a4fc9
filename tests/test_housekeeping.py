"""Housekeeping in the slack (issue 13): while samples flow, the controller's status frame, its
once-a-second notification and GC wait for the turn right after a command went out, at most
`timing.housekeeping_slack_periods` periods past their time, so that they never run while a sample
waits; in the other states, and with the setting at 0, they run at their time.

The daemon runs on an injected clock: each 1 ms period delivers the sample's two frames (a loop turn
each, as `run()` turns: `on_frame`, then `periodic`), and the sent frames show which turn sent what.
"""
from __future__ import annotations

from mrd.wire.codec import Codec
from service.config import SCHEMA, migrate_logged_config
from service.daemon import ControllerDaemon

from _fakebus import FakeBus, frames_of_sample, smooth_sample

CODEC = Codec()
MS = 1_000_000


class Clock:
    def __init__(self) -> None:
        self.t = 1_000 * MS

    def __call__(self) -> int:
        return self.t


def make(*sets):
    clock, bus = Clock(), FakeBus()
    d = ControllerDaemon(SCHEMA.load(None, ["log.enabled=false", *sets]), bus, Codec(), clock=clock)
    return d, bus, clock


def turn(d, clock, msg=None, dt_ns=20_000):
    """One loop turn `dt_ns` later: a frame (check_timeout + on_frame) or a timeout, then periodic."""
    clock.t += dt_ns
    if msg is not None:
        d.check_timeout(clock.t)
        d.on_frame(msg, clock.t)
    clock.t += 5_000
    d.periodic(clock.t)


def sent_ids(bus):
    return [m.arbitration_id for m in bus.sent]


def run_periods(d, bus, clock, n, k0=0, frame_gap_ns=300_000):
    """n periods of 1 ms: the two frames of sample k, `frame_gap_ns` apart, each its own turn; returns
    per turn which frame IDs it sent: (period, "first" | "second", [ids])."""
    turns = []
    for k in range(k0, k0 + n):
        start = clock.t
        f1, f2 = frames_of_sample(CODEC, smooth_sample(k))
        before = len(bus.sent)
        turn(d, clock, f1, dt_ns=200_000)
        turns.append((k, "first", sent_ids(bus)[before:]))
        before = len(bus.sent)
        turn(d, clock, f2, dt_ns=frame_gap_ns)
        turns.append((k, "second", sent_ids(bus)[before:]))
        clock.t = start + MS
    return turns


def test_while_samples_flow_status_goes_right_after_a_command():
    d, bus, clock = make()
    turns = run_periods(d, bus, clock, 400)
    status, command = CODEC.CONTROLLER_STATUS_ID, CODEC.CURRENT_COMMAND_ID
    with_status = [t for t in turns if status in t[2]]
    assert 18 <= len(with_status) <= 21                       # 50 Hz over 0.4 s: the rate is kept
    for k, which, ids in with_status:
        # the command's turn: the command first, the status after it; never the turn of a first half
        assert which == "second" and ids.index(command) < ids.index(status), (k, which, ids)
    # the status deadline falls in every phase of the period (its period is not a whole number of turns
    # away from the frames), so some were due on a first half's turn and waited for the command
    assert d.counters.status_frames == len(with_status)


def test_with_the_slack_at_zero_status_goes_at_its_time():
    d, bus, clock = make("timing.housekeeping_slack_periods=0")
    turns = run_periods(d, bus, clock, 400)
    status = CODEC.CONTROLLER_STATUS_ID
    whiches = {which for _, which, ids in turns if status in ids}
    assert "first" in whiches                                 # due between the frames: sent there


def test_status_due_while_no_sample_comes_waits_at_most_the_slack():
    d, bus, clock = make("safety.sample_timeout_ms=50")
    run_periods(d, bus, clock, 30)
    assert d.state == d.S.RUNNING
    n0 = d.counters.status_frames
    due = d.next_status_ns
    assert d.next_deadline() >= due + 2 * MS                 # the receive does not wake for it at its time
    clock.t = max(clock.t, due) + 1 * MS - 5_000             # a timeout turn 1 ms past it: waits
    d.periodic(clock.t)
    assert d.counters.status_frames == n0
    clock.t = due + 2 * MS                                   # 2 periods past it: sent without a command
    d.periodic(clock.t)
    assert d.counters.status_frames == n0 + 1
    assert d.state == d.S.RUNNING


def test_outside_running_status_goes_at_its_time():
    d, bus, clock = make()
    assert d.state == d.S.INIT
    due = d.next_status_ns
    assert d.next_deadline() <= due
    clock.t = due
    d.periodic(clock.t)
    assert d.counters.status_frames == 1


def test_notification_and_gc_wait_for_the_slack_too():
    d, bus, clock = make()
    d.gc_managed = True
    run_periods(d, bus, clock, 10)
    gc0 = d.counters.gc_runs
    d.next_gc_ns = clock.t + 100_000                         # due inside the next period
    notify_due = d.next_notify_ns = clock.t + 100_000
    f1, f2 = frames_of_sample(CODEC, smooth_sample(10))
    turn(d, clock, f1, dt_ns=200_000)                         # past both deadlines, a first half: waits
    assert d.counters.gc_runs == gc0 and d.next_notify_ns == notify_due
    turn(d, clock, f2, dt_ns=300_000)                         # the command's turn: both run
    assert d.counters.gc_runs == gc0 + 1 and d.next_notify_ns > notify_due


def test_logs_from_before_the_setting_replay_with_housekeeping_at_its_time():
    old = SCHEMA.defaults().as_dict()
    del old["timing"]["housekeeping_slack_periods"]
    assert migrate_logged_config(old)["timing"]["housekeeping_slack_periods"] == 0
    new = SCHEMA.defaults().as_dict()
    assert migrate_logged_config(new)["timing"]["housekeeping_slack_periods"] == 2
