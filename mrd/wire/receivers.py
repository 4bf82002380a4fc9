"""The receive side (pure, no clock, no socket; the caller feeds frames): `SampleAssembler` for the
controller and `CommandDecoder` for the plant, built by `Codec.sample_assembler()` /
`Codec.command_decoder()`. The checks and counter rules are described in `mrd.wire.codec`."""
from __future__ import annotations

import math
from typing import Any

from mrd.wire.crc import e2e_crc_from_register
from mrd.wire.frames import (
    BODY_SENSORS, CONTROLLER_STATUS, COUNTER_MODULO, CURRENT_COMMAND, Command, DAMPER_SENSORS,
    FRAME_LENGTH, Reason, Rejection, RxStats, STATUS_SLOT_FIELDS, Sample, Status, StatusFrame,
)
from mrd.wire.layout import MessageLayout, SignalGroup

# `codec` below is the mrd.wire.codec.Codec that builds the receiver (not imported: the codec imports
# this module; the receivers read its layouts, IDs and signal indexes)


class _Receiver:
    """Shared frame checks: ID, DLC, CRC, counter continuity, plausibility. Pure, not thread-safe."""

    def __init__(self, codec: Any, names: tuple[str, ...], max_counter_delta: int) -> None:
        if not 1 <= max_counter_delta <= COUNTER_MODULO - 2:
            raise ValueError(f"max_counter_delta = {max_counter_delta} must be in 1..14")
        self.codec = codec
        self.max_counter_delta = max_counter_delta
        self._layouts = {codec.ids[n]: codec.layouts[n] for n in names}
        self._last: dict[int, int | None] = {fid: None for fid in self._layouts}
        self._accepts = ", ".join(f"0x{i:X}" for i in self._layouts)
        self.stats = RxStats()

    def resync(self) -> None:
        """Forget the counter history (call after a silence): the next frame of each ID is accepted
        with whatever counter it has."""
        for fid in self._last:
            self._last[fid] = None

    def _reject(self, reason: Reason, text: str, fid: int, counter: int | None = None) -> Rejection:
        self.stats.rejections[reason] += 1
        return Rejection(reason, text, fid, counter)

    def _check(self, fid: int, data: bytes, is_extended: bool, dlc: int | None):
        """-> (layout, counter, plain values) or Rejection."""
        if type(fid) is not int or type(is_extended) is not bool or not isinstance(data, (bytes, bytearray)) \
                or (dlc is not None and type(dlc) is not int):
            return self._malformed(fid, data, is_extended, dlc)
        lay = self._layouts.get(fid)
        if lay is None or is_extended:
            return self._unknown_id(fid, is_extended)
        n = len(data)
        if n != FRAME_LENGTH or (dlc is not None and dlc != FRAME_LENGTH):
            return self._wrong_dlc(lay, fid, n, dlc)
        if e2e_crc_from_register(lay.register, data) != data[lay.crc_byte]:
            return self._bad_crc(lay, fid, data)
        c = (data[lay.counter_byte] >> lay.counter_shift) & 0x0F
        last = self._last[fid]
        if last is not None:
            delta = (c - last) % COUNTER_MODULO
            if delta == 0:
                return self._repeated(lay, fid, c)
            if delta > 1:
                self.stats.lost_frames += delta - 1
                if delta > self.max_counter_delta:
                    self._last[fid] = c
                    return self._jump(lay, fid, last, c, delta)
        self._last[fid] = c
        values = lay.plain.physical(data)
        bad = lay.plain.check(values)
        if bad >= 0:
            return self._implausible(lay, lay.plain, bad, values[bad], c)
        return lay, c, values

    # the rejections, counted and worded (shared with the compiled twin, mrd/wire/compiled.py)
    def _malformed(self, fid, data, is_extended, dlc) -> Rejection:
        return self._reject(Reason.MALFORMED, f"malformed frame: arbitration_id {fid!r}, "
                            f"is_extended {is_extended!r}, dlc {dlc!r}, data {type(data).__name__} "
                            "(the ID and DLC must be integers, the data bytes)", -1)

    def _unknown_id(self, fid: int, is_extended: bool) -> Rejection:
        kind = "extended" if is_extended else "standard"
        return self._reject(Reason.UNKNOWN_ID, f"unexpected {kind} ID 0x{fid:X}: this receiver "
                            f"accepts {self._accepts}", fid)

    def _wrong_dlc(self, lay: MessageLayout, fid: int, n: int, dlc: int | None) -> Rejection:
        return self._reject(Reason.WRONG_DLC, f"{lay.name} 0x{fid:X}: DLC {dlc if dlc is not None else n}"
                            f" with {n} data bytes, expected {FRAME_LENGTH}", fid)

    def _bad_crc(self, lay: MessageLayout, fid: int, data) -> Rejection:
        return self._reject(Reason.BAD_CRC, f"{lay.name} 0x{fid:X}: CRC 0x{data[lay.crc_byte]:02X}"
                            f" does not match the data (data ID 0x{lay.data_id:04X})", fid)

    def _repeated(self, lay: MessageLayout, fid: int, c: int) -> Rejection:
        return self._reject(Reason.REPEATED_COUNTER, f"{lay.name} 0x{fid:X}: counter {c} repeated", fid, c)

    def _jump(self, lay: MessageLayout, fid: int, last: int, c: int, delta: int) -> Rejection:
        return self._reject(Reason.COUNTER_JUMP, f"{lay.name} 0x{fid:X}: counter jumped "
                            f"{last} -> {c} ({delta - 1} frame(s) missing)", fid, c)

    def _implausible(self, lay: MessageLayout, group: SignalGroup, i: int, v: Any, c: int) -> Rejection:
        s = group.signals[i]
        if isinstance(v, float) and not math.isfinite(v):
            return self._reject(Reason.NOT_FINITE, f"{lay.name}.{s.name} = {v} is not finite",
                                lay.frame_id, c)
        return self._reject(Reason.OUT_OF_RANGE, f"{lay.name}.{s.name} = {v:g} {s.unit} outside the "
                            f"plausible [{s.minimum:g}, {s.maximum:g}]".replace("  ", " "),
                            lay.frame_id, c)


class SampleAssembler(_Receiver):
    """Controller-side receiver of DamperSensors + BodySensors (either order).

    `feed()` returns a `Sample` when the second valid frame of one counter arrives, `None` while a
    valid first half waits for its partner, or a `Rejection`. When a valid frame arrives while the
    pending half has another counter (or is of the same message), the pending half is rejected as
    INCOMPLETE_SAMPLE and the new frame waits. Counts are in `stats`.
    """

    def __init__(self, codec: Any, max_counter_delta: int = 1) -> None:
        super().__init__(codec, (DAMPER_SENSORS, BODY_SENSORS), max_counter_delta)
        self._damper_id = codec.DAMPER_SENSORS_ID
        self._names = {codec.DAMPER_SENSORS_ID: DAMPER_SENSORS, codec.BODY_SENSORS_ID: BODY_SENSORS}
        self._di, self._bi = codec._damper_idx, codec._body_idx
        self._pending: tuple[int, int, tuple] | None = None  # (frame id, counter, values)

    def resync(self) -> None:
        """Forget counter history and any pending half sample (not counted as a rejection)."""
        super().resync()
        self._pending = None

    def feed(self, arbitration_id: int, data: bytes, is_extended: bool = False,
             dlc: int | None = None) -> Sample | Rejection | None:
        """Check one received frame; `dlc` None means len(data). Real-time safe: no I/O, no
        logging; a few microseconds per frame."""
        lay = self._layouts.get(arbitration_id)
        # Fast path for the common case (the fused, DBC-generated check); anything unusual goes
        # through the generic check, which finds and names the fault. The fast path accepts only what
        # the generic check accepts (a DLC of 8.0 or an int subclass is malformed on both paths).
        r = None
        if (lay is not None and type(arbitration_id) is int and is_extended is False and
                (type(data) is bytearray or type(data) is bytes) and len(data) == FRAME_LENGTH and
                (dlc is None or (type(dlc) is int and dlc == FRAME_LENGTH))):
            r = lay.fast(data)
        if r is not None:
            c, values = r
            last = self._last[arbitration_id]
            if last is not None and (c - last) % COUNTER_MODULO == 1:
                self._last[arbitration_id] = c
            else:
                r = None
        if r is None:
            r = self._check(arbitration_id, data, is_extended, dlc)
            if type(r) is Rejection:
                return r
            _, c, values = r
        self.stats.frames_ok += 1
        p = self._pending
        if p is not None and p[1] == c and p[0] != arbitration_id:
            self._pending = None
            if arbitration_id == self._damper_id:
                dv, bv = values, p[2]
            else:
                dv, bv = p[2], values
            di, bi = self._di, self._bi
            self.stats.samples_ok += 1
            return _new_sample(c, dv[di[0]], dv[di[1]], dv[di[2]], bv[bi[0]], bv[bi[1]], bv[bi[2]])
        self._pending = (arbitration_id, c, values)
        if p is None:
            return None
        return self._incomplete(p[0], p[1], arbitration_id, c)

    def _incomplete(self, p_fid: int, p_counter: int, fid: int, c: int) -> Rejection:
        other = BODY_SENSORS if p_fid == self._damper_id else DAMPER_SENSORS
        return self._reject(Reason.INCOMPLETE_SAMPLE, f"sample {p_counter}: {self._names[p_fid]} without "
                            f"{other} (next: {self._names[fid]} counter {c})", p_fid, p_counter)

    def feed_message(self, msg: Any) -> Sample | Rejection | None:
        """`feed()` for a can.Message (or anything with those attributes)."""
        return self.feed(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.dlc)


def _make_sample_factory():
    """Build Samples without the frozen dataclass __init__ (3x cheaper: it sets each slot through
    object.__setattr__); the result equals Sample(...) field by field."""
    setters = [getattr(Sample, f).__set__ for f in Sample.__slots__]
    assert tuple(Sample.__slots__) == ("counter", "z_def_m", "v_def_mps", "f_d_n", "z_s_m",
                                       "dz_s_mps", "i_meas_a")
    s0, s1, s2, s3, s4, s5, s6 = setters
    new = object.__new__

    def new_sample(c, a, b, d, e, f, g):
        o = new(Sample)
        s0(o, c); s1(o, a); s2(o, b); s3(o, d); s4(o, e); s5(o, f); s6(o, g)
        return o
    return new_sample


_new_sample = _make_sample_factory()


class CommandDecoder(_Receiver):
    """Plant-side receiver of CurrentCommand and ControllerStatus.

    `feed()` returns a `Command`, a `StatusFrame` (and updates `status`, the latest view of every
    slot), or a `Rejection`. A rejected frame changes neither `status` nor `last_command`.
    """

    def __init__(self, codec: Any, max_counter_delta: int = 1) -> None:
        super().__init__(codec, (CURRENT_COMMAND, CONTROLLER_STATUS), max_counter_delta)
        self._cmd_id = codec.CURRENT_COMMAND_ID
        self._ci = codec._cmd_idx
        self._si = codec._st_idx
        self.status: Status | None = None
        self.last_command: Command | None = None

    def feed(self, arbitration_id: int, data: bytes, is_extended: bool = False,
             dlc: int | None = None) -> Command | StatusFrame | Rejection:
        r = self._check(arbitration_id, data, is_extended, dlc)
        if type(r) is Rejection:
            return r
        lay, c, values = r
        if arbitration_id == self._cmd_id:
            ci = self._ci
            cmd = Command(values[ci[0]], values[ci[1]], values[ci[2]], c)
            self.stats.frames_ok += 1
            self.last_command = cmd
            return cmd
        return self._status(lay, c, values, arbitration_id, data)

    def _status(self, lay: MessageLayout, c: int, values: tuple, arbitration_id: int,
                data: bytes) -> StatusFrame | Rejection:
        """The rest of `feed` for a checked ControllerStatus frame."""
        slot, state, faults = (values[i] for i in self._si)
        group = lay.muxed.get(slot)
        if group is None:  # the multiplexer's [min|max] should already have caught this
            return self._reject(Reason.OUT_OF_RANGE, f"{lay.name}: slot {slot} carries no signal",
                                arbitration_id, c)
        (value,) = group.physical(data)
        if group.check((value,)) >= 0:
            return self._implausible(lay, group, 0, value, c)
        self.stats.frames_ok += 1
        name = group.names[0]
        fld, idx = STATUS_SLOT_FIELDS[name]
        prev = self.status or Status(state, faults)
        if idx is None:
            new_field = value
        else:
            t = list(getattr(prev, fld))
            t[idx] = value
            new_field = tuple(t)
        kw = {"state": state, "fault_bits": faults, "excitation": prev.excitation,
              "w_hat": prev.w_hat, "theta_hat": prev.theta_hat, "latency_p99_us": prev.latency_p99_us,
              "compute_p99_us": prev.compute_p99_us, "overruns": prev.overruns, fld: new_field}
        self.status = Status(**kw)
        return StatusFrame(c, state, faults, slot, name, value)

    def feed_message(self, msg: Any) -> Command | StatusFrame | Rejection:
        """`feed()` for a can.Message."""
        return self.feed(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.dlc)
