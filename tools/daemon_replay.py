"""Whole-daemon replay: the logged `/can/rx` frames of a controller log, with their receive times, fed
through the controller daemon's own receive, assemble, check, step and encode path, and every output
diffed against the log (`mrd-replay --daemon LOG`; docs/replay.md).

The core-only replay (tools/replay.py) re-runs `ControllerCore` on samples the daemon had already accepted.
This one re-runs `mrd.service.daemon.ControllerDaemon` itself, so the frame assembler, the CRC, counter,
range, staleness, stuck-sensor and rate checks, the safe-state timer, the fallback current and the status
frames are regression-tested too (openpilot's process_replay idea).

The clock is an input. The daemon reads it when a frame arrives and when its loop turns; the log keeps
the time of every observable turn: each received frame (`/can/rx`, log time = when it was handled) and each
frame the daemon sent on its own timers (status frames, fallback commands: `/can/tx`). Replay walks the
log in file order, which is the order the daemon wrote it in, and sets one injected clock (both the
monotonic and the wall clock, so interface stamps map with offset 0) to each of those times:
- a logged `/can/rx` frame: `check_timeout`, `on_frame`, then a loop turn (`periodic`), as `run()` does;
- a logged timer-driven `/can/tx` frame: a loop turn at its time.
Turns that sent nothing leave no trace and change nothing a later output depends on that the next turn
would not also do. At the end the daemon's `shutdown()` runs, as when the logged run stopped.

Outputs compared, in order, each with the index of the input frame it followed:
- `command`: every CurrentCommand frame, byte for byte (control commands and fallback commands);
- `status`: every ControllerStatus frame, decoded; its timing slots (LatencyP99, ComputeP99, Overruns),
  the Overrun fault bit and the CRC are wall-clock figures and are left out, and so is the LogFailure bit
  (the health of the logged run's own log writing);
- `step`: every `/controller/step` record, as the core replay compares them (`timing` ignored);
- `counts`: the rejection and safety counters of every `/controller/status` record (`COUNT_KEYS`);
- `state`: the sequence of state changes in `/events`.
The first divergence is the one whose input frame comes first. Rejected frames beyond the log's
budget (`rx_log_skipped` in the counters) and malformed frames (not CAN frames) are not in the log; a
log with skipped frames is reported, since its replay cannot be complete.

The log is streamed: one pass in file order, each output compared as soon as its logged and its replayed
version are both there (`_Compare`), so what is held at once is the outputs of the last few turns, not the
run; the peak memory does not grow with the log's length (bench/bench_memory.py, tests/test_daemon_replay.py).
A log without the daemon start record (older logs) takes one more streaming pass for its first log time.
"""
from __future__ import annotations

import collections
import itertools
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Iterable

import orjson

from mrd import cli, logschemas

RX, TX = "/can/rx", "/can/tx"
STEP, STATUS, EVENTS = "/controller/step", "/controller/status", "/events"
COMPACT = logschemas.TOPIC_STEP_COMPACT          # log.record=compact: the step record, compared as stored
TOPICS = (RX, TX, STEP, COMPACT, STATUS, EVENTS)
TIMING_SLOTS = frozenset({"LatencyP99", "ComputeP99", "Overruns"})   # ControllerStatus slots of wall-clock figures
OVERRUN_BIT = 16                                                     # FaultBits "Overrun" (dbc/mr_damper.dbc)
LOG_FAILURE_BIT = 256     # "LogFailure": the health of the run's own log writing, not a function of the inputs
# counters of /controller/status that are functions of the input frames and their times
COUNT_KEYS = ("samples", "commands", "rejected", "stale_samples", "stuck_samples", "implausible_samples",
              "foreign_frames", "safe_entries", "fallback_commands", "status_frames", "lost_frames")
KINDS = ("command", "status", "step", "counts", "state")


@dataclass
class DaemonDivergence:
    kind: str
    index: int                  # the index-th output of that kind
    after_rx: int
    logged: Any
    replayed: Any
    frame: dict | None          # the last input frame before it (the /can/rx record), None before any

    def text(self) -> str:
        f = self.frame
        where = (f"after input frame {self.after_rx - 1} (0x{f['arbitration_id']:X}#{f['data']}, stamp "
                 f"{f.get('timestamp_s', 0):.6f})" if f else "before any input frame")
        return f"{self.kind} {self.index}, {where}:\n    logged   {self.logged}\n    replayed {self.replayed}"


@dataclass
class DaemonReplayResult:
    path: str
    frames: int = 0                          # input frames fed
    outputs: dict[str, int] = field(default_factory=dict)   # compared outputs per kind (logged)
    replayed: dict[str, int] = field(default_factory=dict)  # replayed outputs per kind
    differing: dict[str, int] = field(default_factory=dict)
    first: DaemonDivergence | None = None
    skipped_rx: int = 0                      # rejected frames the logged run did not log (its log budget)
    elapsed_s: float = 0.0
    truncated: bool = False
    truncation_error: str | None = None
    notes: list[str] = field(default_factory=list)
    held_max: int = 0                        # the most outputs held at once waiting for their counterpart

    @property
    def ok(self) -> bool:
        return self.first is None and not any(self.differing.values())

    def as_dict(self) -> dict:
        d = {k: v for k, v in vars(self).items() if k != "first"}
        d["ok"] = self.ok
        d["first_divergence"] = None if self.first is None else {
            "kind": self.first.kind, "index": self.first.index, "after_rx": self.first.after_rx,
            "logged": self.first.logged, "replayed": self.first.replayed, "frame": self.first.frame}
        return d


class _Clock:
    """The injected clock: monotonic and wall at once (interface stamps then map with offset 0)."""

    __slots__ = ("t",)

    def __init__(self, t: int) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


class _Bus:
    """The replayed daemon's bus: nothing to receive (frames are fed), every sent frame recorded."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []

    def send(self, msg, timeout=None) -> None:
        self.sent.append((msg.arbitration_id, bytes(msg.data)))

    def recv(self, timeout=None):
        return None

    def shutdown(self) -> None:
        pass


class _CaptureLog:
    """What the replayed daemon logs, for the topics compared; never fails, never drops. `records` holds
    what came since the replay last took them (it empties the list)."""

    failing = False
    dropped = 0

    def __init__(self) -> None:
        self.records: list[tuple[str, Any]] = []
        self.written = 0
        self.paths = [Path("daemon-replay.mcap")]

    def write(self, topic: str, msg: Any, log_time_ns: int | None = None, lossy: bool = False) -> bool:
        if topic in _CAPTURED:
            self.records.append((topic, msg))
            self.written += 1
        return True

    def stats(self):
        return SimpleNamespace(error=None, path=str(self.paths[0]), written=self.written, dropped=0,
                               dropped_lossy=0, failures=0, resumed=0)

    def rotate(self, name: str) -> None:
        pass


_CAPTURED = frozenset((STEP, COMPACT, STATUS, EVENTS))


class _Packed:
    """A compact step record (log.record=compact) as compared: the logged and the replayed one are equal
    when their JSON without the wall-clock timing ("t") is the same bytes (floats in shortest round-trip
    form, so the same bits and the same sign of zero; NaN and infinity both null, as the log writes them),
    and only otherwise expanded into the step records and diffed by the Comparator, as the full records
    are."""

    __slots__ = ("d", "_key")

    def __init__(self, d: dict) -> None:
        self.d, self._key = d, None

    def key(self) -> bytes:
        if self._key is None:
            d = self.d
            t = d.pop("t", None)
            self._key = orjson.dumps(d)
            if t is not None:
                d["t"] = t
        return self._key

    def record(self) -> dict:
        """The /controller/step record it stands for (as a reader expands it)."""
        return logschemas.migrate_step(logschemas.expand_step_compact(self.d)[1][2])


def _shown(v: Any) -> Any:
    return v.record() if type(v) is _Packed else v


def _step_same(comparator) -> Callable[[Any, Any], bool]:
    diff = comparator.diff

    def same(a: Any, b: Any) -> bool:
        if type(a) is _Packed and type(b) is _Packed and a.key() == b.key():
            return True
        try:
            return not diff(_shown(a), _shown(b))
        except (KeyError, IndexError, TypeError, ValueError):   # a compact record not of its schema's shape
            return False
    return same


class _Compare:
    """The outputs of one kind, logged against replayed, compared in order as they come: the i-th logged
    against the i-th replayed as soon as both exist; only the ones still waiting for their counterpart are
    held (a few turns' worth while the replay keeps up with the log). An output is (after_rx: the input
    frames handled before it, value, the last of those frames' /can/rx record or None)."""

    __slots__ = ("kind", "same", "waiting", "side", "n", "compared", "differing", "first", "peak")

    def __init__(self, kind: str, same: Callable[[Any, Any], bool]) -> None:
        self.kind, self.same = kind, same
        self.waiting: collections.deque[tuple] = collections.deque()
        self.side = 0                 # which side the waiting outputs are from (0 logged, 1 replayed)
        self.n = [0, 0]               # outputs seen per side
        self.compared = 0
        self.differing = 0
        self.first: DaemonDivergence | None = None
        self.peak = 0                 # the most outputs waiting at once (tests/test_daemon_replay.py)

    def add(self, side: int, out: tuple) -> None:
        self.n[side] += 1
        w = self.waiting
        if not w or self.side == side:
            self.side = side
            w.append(out)
            if len(w) > self.peak:
                self.peak = len(w)
            return
        other = w.popleft()
        la, lb = (out, other) if side == 0 else (other, out)
        i = self.compared
        self.compared += 1
        if not self.same(la[1], lb[1]):
            self._differ(i, la, lb)

    def _differ(self, i: int, la: tuple | None, lb: tuple | None) -> None:
        self.differing += 1
        if self.first is None:
            x = min((o for o in (la, lb) if o is not None), key=lambda o: o[0])
            self.first = DaemonDivergence(self.kind, i, x[0], "<missing>" if la is None else _shown(la[1]),
                                          "<missing>" if lb is None else _shown(lb[1]), x[2])

    def finish(self, stopped: bool) -> None:
        """The end of the log: a run that reached its shutdown has no output left to come, so one side's
        extra outputs each differ; a log cut before it is compared as far as it goes."""
        if stopped:
            while self.waiting:
                o = self.waiting.popleft()
                i = self.compared
                self.compared += 1
                self._differ(i, o if self.side == 0 else None, o if self.side == 1 else None)
        self.waiting.clear()


class _Outputs:
    """Turns a stream of (topic, record) of one side (0 logged, 1 replayed) into the compared outputs of
    each kind, handed to their `_Compare` as they come."""

    def __init__(self, codec, side: int, compare: dict[str, _Compare]) -> None:
        self.codec = codec
        self.side = side
        self.cmd_id, self.status_id = codec.CURRENT_COMMAND_ID, codec.CONTROLLER_STATUS_ID
        self.frame_rec: dict | None = None      # the last input frame handled (set by the replay)
        self.command, self.status, self.step, self.counts, self.state = (compare[k].add for k in KINDS)

    def frame(self, fid: int, data: bytes | str, after_rx: int) -> None:
        """A sent frame: its bytes, or as the log holds them, hex."""
        if fid == self.cmd_id:
            self.command(self.side, (after_rx, (bytes.fromhex(data) if type(data) is str else data).hex(),
                                     self.frame_rec))
        elif fid == self.status_id:
            v = self.codec.decode_values(fid, data if type(data) is not str else bytes.fromhex(data))
            out = {k: x for k, x in v.items() if k != "CRC" and k not in TIMING_SLOTS}
            out["FaultBits"] = int(out.get("FaultBits", 0)) & ~(OVERRUN_BIT | LOG_FAILURE_BIT)
            self.status(self.side, (after_rx, out, self.frame_rec))

    def record(self, topic: str, rec: Any, after_rx: int) -> None:
        if topic == COMPACT:
            self.step(self.side, (after_rx, _Packed(rec), self.frame_rec))
        elif topic == STEP:
            self.step(self.side, (after_rx, logschemas.migrate_step(dict(rec)), self.frame_rec))
        elif topic == STATUS:
            c = rec.get("counters", {})
            counts = {k: c.get(k) for k in COUNT_KEYS}
            counts.update({k: v for k, v in sorted(c.items()) if k.startswith("rx_")})
            counts["state"] = rec.get("state")
            self.counts(self.side, (after_rx, counts, self.frame_rec))
        elif topic == EVENTS and rec.get("kind") == "state":
            self.state(self.side, (after_rx, rec.get("code"), self.frame_rec))


def _is_start(m) -> bool:
    return m[0] == EVENTS and m[2].get("kind") == "daemon" and m[2].get("code") == "start"


def _start_time(path: Path) -> tuple[int | None, bool]:
    """(the first daemon start record's log time, True), else (the first log time of the replayed topics,
    False), by one more streaming pass (a log written before the start record existed)."""
    from mrd.log.reader import iter_messages

    t_min = None
    for m in iter_messages(path, TOPICS):
        if _is_start(m):
            return m[1], True
        t_min = m[1] if t_min is None or m[1] < t_min else t_min
    return t_min, False


RECEIVE_WIRES = ("udp_multicast", "socketcan")


def daemon_replay(path: str | Path, overrides: Iterable[str] = (),
                  progress: Callable[[int, int | None, float], None] | None = None,
                  receive: str | None = None) -> DaemonReplayResult:
    """Replay the controller log `path` through the whole daemon; see the module docstring.
    `receive` (udp_multicast or socketcan): every input frame is first put on a loopback socket as that
    interface carries it and read back by the daemon's own `receive()` through the compiled receive path
    (mrd.wire.rawrx), then handled with its logged stamp; None: handed to `on_frame` as it was logged.
    Raises cli.UserError for unusable input (not a controller log, no frames logged)."""
    from mcap.records import Attachment

    from mrd.canio import dict_to_frame
    from mrd.log.format import LogError
    from mrd.log.reader import LogReadReport, iter_messages
    from mrd.wire.codec import Codec
    from mrd.service.daemon import ControllerDaemon
    from mrd.tools.core_replay import PROGRESS_PERIOD_S, load_logged_config
    from mrd.tools.step_compare import Comparator

    path = Path(path)
    res = DaemonReplayResult(str(path))
    rep = LogReadReport()
    attachments: list[Any] = []
    try:
        msgs = iter_messages(path, TOPICS, report=rep,
                             on_record=lambda r: attachments.append(r) if isinstance(r, Attachment) else None)
        # this writer puts the attachments before the first message: the first one read, they are all there
        head = list(itertools.islice(msgs, 1))
    except LogError as e:
        raise cli.InputError(str(e)) from None
    cfg_att = [a for a in attachments if a.name == "config.json"]
    if not cfg_att:
        raise cli.InputError(f"{path} has no config.json attachment: it was not written by mrd-controller")
    _, cfg = load_logged_config(bytes(cfg_att[-1].data), path, list(overrides))
    dbc = [a for a in attachments if a.name.endswith(".dbc")]
    with tempfile.TemporaryDirectory(prefix="mrd-daemon-replay-") as tmp:
        # the frames are decoded with the DBC the logged run used (attached to every controller log)
        dbc_path = None
        if dbc:
            dbc_path = Path(tmp) / Path(dbc[-1].name).name
            dbc_path.write_bytes(bytes(dbc[-1].data))
        try:
            # the replaying daemon's codec on its core.backend, as mrd-controller builds it
            codec, codec2 = Codec(dbc_path, backend=cfg["core.backend"]), Codec(dbc_path, backend=cfg["core.backend"])
        except Exception as e:  # noqa: BLE001 - a damaged attachment: the user's input, not our bug
            raise cli.InputError(f"{path}: its attached DBC {dbc[-1].name} does not load ({e})") from None
    del attachments[:]
    comparator = Comparator()
    compare = {k: _Compare(k, _step_same(comparator) if k == "step" else _eq) for k in KINDS}
    logged, replayed = _Outputs(codec, 0, compare), _Outputs(codec2, 1, compare)
    # the daemon's start record is written before its first frame: look no further than that frame for it
    for m in msgs if not (head and (_is_start(head[0]) or head[0][0] == RX)) else ():
        head.append(m)
        if _is_start(m) or m[0] == RX:
            break
    start = next((m[1] for m in head if _is_start(m)), None)
    if start is None and head:  # a log from before the start record: the safe-state timer's origin is a guess
        start, found = _start_time(path)
        if not found:
            res.notes.append("the log has no daemon start record (written before it existed): the replayed "
                             "safe-state timer starts at the first logged message, so early outputs may differ")
    from mrd.log.reader import summary_message_count

    expected = summary_message_count(path, RX) if progress is not None else None
    clock = _Clock(start if start is not None else 0)
    bus, sink = _Bus(), _CaptureLog()
    # timing.spin_us=0: the spin window changes only when a frame is read, and its polls wait for a clock that
    # the replay holds still inside a call (a logged window made the --receive path loop for ever)
    d = ControllerDaemon(cfg.with_overrides(["log.rotate_minutes=0", "bus.receive=python", "timing.spin_us=0"]),
                         bus, replayed.codec, log_sink=sink, clock=clock, wall=clock, bus_name="replay")
    d.log_frames = True
    wire = None
    if receive is not None:
        from mrd.wire.rawrx import LoopbackBus, RawReceiver

        if receive not in RECEIVE_WIRES:
            raise cli.UsageError(f"receive {receive!r}: choose from {', '.join(RECEIVE_WIRES)}")
        wire = LoopbackBus(receive)
        d.rx = RawReceiver(wire.bus)        # the compiled path; frames the daemon sends still go to `bus`

    def feed(rec: dict):
        frame = dict_to_frame(rec)
        if wire is None:
            return frame
        wire.carry(frame)
        msg = d.receive(clock.t + 10**9)
        if msg is None:
            raise cli.InputError(f"{path}: a logged frame did not come back through the {receive} receive path "
                                 f"(0x{rec['arbitration_id']:X}#{rec['data']})")
        msg.timestamp = frame.timestamp     # the logged interface stamp, not the loopback's
        return msg
    n_rx = 0

    def collect() -> None:
        if bus.sent:
            for fid, data in bus.sent:
                replayed.frame(fid, data, n_rx)
            bus.sent.clear()
        if sink.records:
            for topic, rec in sink.records:
                replayed.record(topic, rec, n_rx)
            sink.records.clear()

    last_turn = [None]

    def turn(t: int) -> None:
        clock.t = max(clock.t, t)
        d.periodic(clock.t)
        last_turn[0] = t
        collect()

    t_start = time.perf_counter()
    t_progress = t_start + PROGRESS_PERIOD_S
    skipped = 0
    # the replayed daemon's journal warnings were the logged run's: not repeated
    with _Quiet():
        stopped = False
        pending = None             # receive time of the last input frame whose loop turn has not run yet
        read = 0                   # messages taken from the stream so far
        cut_at_damage = False
        for topic, t_ns, rec, *_ in itertools.chain(head, msgs):
            if rep.damaged and rep.damage_at is not None and read >= rep.damage_at:
                # the daemon's state after input frames lost with a damaged chunk cannot be rebuilt: replay
                # and compare the log's intact part before the first damage, as a log cut there
                cut_at_damage = True
                break
            read += 1
            if stopped:                        # after the logged run's shutdown began: only its outputs
                if topic == TX:
                    logged.frame(rec["arbitration_id"], rec["data"], n_rx)
                else:
                    logged.record(topic, rec, n_rx)
                continue
            if topic == RX:
                if pending is not None:        # its turn sent nothing: any time before this frame does the same
                    turn(pending)
                clock.t = max(clock.t, t_ns)
                logged.frame_rec = replayed.frame_rec = rec
                d.check_timeout(clock.t)
                d.on_frame(feed(rec), clock.t)
                n_rx += 1
                collect()
                pending = clock.t
                if progress is not None and not n_rx & 1023 and time.perf_counter() >= t_progress:
                    progress(n_rx, expected, time.perf_counter() - t_start)
                    t_progress = time.perf_counter() + PROGRESS_PERIOD_S
                continue
            if topic == TX:
                fid, data = rec["arbitration_id"], rec["data"]
                logged.frame(fid, data, n_rx)
                timer = fid != codec.CURRENT_COMMAND_ID or _is_fallback(codec, bytes.fromhex(data))
            else:
                logged.record(topic, rec, n_rx)
                timer = topic in (STATUS, EVENTS)
                if topic == STATUS:
                    skipped = max(skipped, int(rec.get("counters", {}).get("rx_log_skipped", 0) or 0))
                if topic == EVENTS and rec.get("kind") == "state" and rec.get("code") == "stopping":
                    if pending is not None:
                        turn(pending)
                    clock.t = max(clock.t, t_ns)       # the logged run stopped here: so does the replayed one
                    d.shutdown()
                    collect()
                    stopped = True
                    continue
            # an output of a loop turn (its timers) carries the turn's clock reading: run the turn then
            # (several outputs of one turn share it). The frame's own outputs (its command, sample and step
            # at the send time; its events at the frame's time) are not turns.
            if timer and t_ns != last_turn[0] and (pending is None or t_ns > pending):
                turn(t_ns)
                pending = None
        if not stopped and pending is not None:      # a log cut before its shutdown: stop after its last frame
            turn(pending)
    if wire is not None:
        wire.close()
    res.truncated = rep.incomplete             # cut or damaged: "incomplete" (mrd.log.reader.LogReadReport)
    res.truncation_error = rep.incomplete_text()
    if not n_rx and res.truncated:
        from mrd.tools.core_replay import IncompleteLogError
        raise IncompleteLogError(f"{path} is incomplete ({res.truncation_error}) and has no /can/rx frames before "
                                 "the cut or the damage: nothing to replay")
    if not n_rx:
        raise cli.InputError(f"{path} has no /can/rx frames (written with log.frames = false?): the whole-daemon "
                             "replay needs them; the core replay (mrd-replay without --daemon) does not")
    if cut_at_damage:
        res.notes.append(f"the log is damaged ({rep.damage_text()}): replayed and compared its first "
                         f"{rep.damage_at} readable messages, up to the first damage")
    if not stopped:
        res.truncated = True
        res.notes.append("the log ends before the daemon's shutdown (killed, or the file is cut): compared "
                         "as far as it goes, without the shutdown's outputs")
    res.elapsed_s = time.perf_counter() - t_start
    res.frames = n_rx
    res.skipped_rx = skipped

    firsts = []
    for kind in KINDS:
        c = compare[kind]
        c.finish(stopped)
        res.outputs[kind], res.replayed[kind] = c.n
        res.differing[kind] = c.differing
        res.held_max = max(res.held_max, c.peak)
        if c.first is not None:
            firsts.append(c.first)
    if firsts:
        res.first = min(firsts, key=lambda f: (f.after_rx, KINDS.index(f.kind)))
    return res


def _eq(a, b) -> bool:
    return a == b


def _is_fallback(codec, data: bytes) -> bool:
    """A CurrentCommand in fallback mode: sent by the daemon's safe-state timer, not in answer to a sample."""
    try:
        return int(codec.decode_values(codec.CURRENT_COMMAND_ID, data).get("Mode", -1)) == int(codec.Mode.FALLBACK)
    except Exception:  # noqa: BLE001 - an undecodable logged frame is compared as bytes, never a timer
        return False


class _Quiet:
    """Mutes the daemon module's logger (its per-sample warnings) while the replay runs."""

    def __enter__(self):
        import logging
        self.logger = logging.getLogger("mrd.controller")
        self.level = self.logger.level
        self.logger.setLevel(logging.CRITICAL + 1)      # setLevel: it also clears the logger's cache
        return self

    def __exit__(self, *exc) -> None:
        self.logger.setLevel(self.level)

