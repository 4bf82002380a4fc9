"""Frame codec built from the DBC at start-up (SPEC section 5; the DBC is the only frame description).

`Codec(dbc_path)` loads `dbc/mr_damper.dbc` with cantools, validates the project's E2E convention
(payload in bytes 0-5, a 4-bit `AliveCounter` in the low nibble of byte 6, an 8-bit `CRC` in byte 7,
an integer message attribute `E2E_DataID`), and precompiles every message into struct-based packing
derived from the DBC's start bits, lengths, signedness, factors and offsets. Encoding and decoding are
bit-identical to plain cantools `encode_message` / `decode_message(decode_choices=False)`.

RX side (pure, no clock, no socket; the caller feeds frames):
- `SampleAssembler` (controller): checks each sensor frame (known ID, DLC, CRC, counter continuity,
  plausibility against the DBC's [min|max]) and joins DamperSensors + BodySensors of the same counter
  into one `Sample` in SI units, or returns a `Rejection` with a `Reason`. A bad frame updates nothing.
- `CommandDecoder` (plant): the same checks for CurrentCommand and ControllerStatus.

Counter rules: the first frame of an ID (or the first after `resync()`) is accepted as it is. Then the
counter must advance by 1..`max_counter_delta` modulo 16; delta 0 is `REPEATED_COUNTER` (rejected,
nothing updated); a larger delta is `COUNTER_JUMP` (rejected, but the counter is resynchronised to the
frame, whose CRC proved it authentic, so the following frame is judged against it). Accepted deltas
above 1 are counted in `stats.lost_frames`. A frame that fails the CRC never touches the counter state.
The assembler keeps no time. After a silence the first frames' counters jump: that one sample is
rejected (COUNTER_JUMP) and the counters resynchronise to it; `resync()` forgets the history (and any
pending half) at once, for callers that know a silence happened (the controller daemon does not use it,
so that a first half pending at the moment its timeout expires is not lost).

All public values are SI: m, m/s, N, A.
"""
from __future__ import annotations

import enum
import math
import operator
import os
import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrd.wire.crc import TABLE, XOR_OUT, e2e_crc_from_register, e2e_register

COUNTER_SIGNAL = "AliveCounter"
CRC_SIGNAL = "CRC"
DATA_ID_ATTRIBUTE = "E2E_DataID"
FRAME_LENGTH = 8
PAYLOAD_BYTES = 6
COUNTER_MODULO = 16
RATE_ATTRIBUTE = "PlausibleRate"   # signal attribute: largest plausible change per second (0: none)

DAMPER_SENSORS = "DamperSensors"
BODY_SENSORS = "BodySensors"
CURRENT_COMMAND = "CurrentCommand"
CONTROLLER_STATUS = "ControllerStatus"
MESSAGE_NAMES = (DAMPER_SENSORS, BODY_SENSORS, CURRENT_COMMAND, CONTROLLER_STATUS)

# Which DBC signal feeds which Sample field (names only; the layout is in the DBC). The DBC unit must
# match the field's unit suffix; checked at load.
SAMPLE_SIGNALS: tuple[tuple[str, str, str, str], ...] = (
    ("z_def_m", DAMPER_SENSORS, "PistonDisplacement", "m"),
    ("v_def_mps", DAMPER_SENSORS, "PistonVelocity", "m/s"),
    ("f_d_n", DAMPER_SENSORS, "DamperForce", "N"),
    ("z_s_m", BODY_SENSORS, "BodyDisplacement", "m"),
    ("dz_s_mps", BODY_SENSORS, "BodyVelocity", "m/s"),
    ("i_meas_a", BODY_SENSORS, "CoilCurrent", "A"),
)
COMMAND_SIGNALS = {"current_a": "CurrentRequest", "mode": "Mode", "echo_counter": "EchoCounter"}
STATUS_MUX = "StatusSlot"
STATUS_STATE = "State"
STATUS_FAULTS = "FaultBits"
# Status slot name (value table of StatusSlot, which is also the multiplexed signal's name)
# -> (Status field, index in that field's tuple or None).
STATUS_SLOT_FIELDS: dict[str, tuple[str, int | None]] = {
    "Excitation": ("excitation", None),
    "W1_1": ("w_hat", 0),
    "W1_2": ("w_hat", 1),
    "W1_3": ("w_hat", 2),
    "W2": ("w_hat", 3),
    "yI": ("theta_hat", 0),
    "c0": ("theta_hat", 1),
    "k0": ("theta_hat", 2),
    "LatencyP99": ("latency_p99_us", None),
    "ComputeP99": ("compute_p99_us", None),
    "Overruns": ("overruns", None),
}

_NAN = float("nan")
_BYTE = tuple(bytes((i,)) for i in range(256))


class DbcError(ValueError):
    """The DBC violates the project's frame convention; the message names the message/signal."""


class EncodeError(ValueError):
    """A value cannot be put on the wire (not finite for an integer signal, or outside its raw range)."""


class Reason(enum.StrEnum):
    """Machine-readable rejection reason (the value is a stable snake_case code for logs)."""

    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    REPEATED_COUNTER = "repeated_counter"
    COUNTER_JUMP = "counter_jump"
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"
    INCOMPLETE_SAMPLE = "incomplete_sample"
    MALFORMED = "malformed"                  # not a CAN frame as the bus API defines one (e.g. a float ID)


@dataclass(frozen=True, slots=True)
class Rejection:
    """A received frame (or half sample) that was not used. `text` is one human-readable line."""

    reason: Reason
    text: str
    arbitration_id: int
    counter: int | None = None


@dataclass(frozen=True, slots=True)
class Sample:
    """One complete plant sample (both sensor frames, same counter), SI units."""

    counter: int
    z_def_m: float
    v_def_mps: float
    f_d_n: float
    z_s_m: float
    dz_s_mps: float
    i_meas_a: float


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded CurrentCommand: coil current request (A), mode (value table `Codec.Mode`),
    the sample counter it answers, and the command's own alive counter."""

    current_a: float
    mode: int
    echo_counter: int
    counter: int


@dataclass(frozen=True, slots=True)
class Status:
    """Controller status as a whole. On the wire each ControllerStatus frame carries state, fault
    bits and one multiplexed slot (excitation, one estimate or one timing figure), so a receiver's view is built up
    over one rotation; slots never received are NaN.

    w_hat = (W1_1, W1_2, W1_3, W2) of the control law; theta_hat = (y_I, c0, k0) of the estimator.
    """

    state: int
    fault_bits: int
    excitation: float = _NAN
    w_hat: tuple[float, float, float, float] = (_NAN, _NAN, _NAN, _NAN)
    theta_hat: tuple[float, float, float] = (_NAN, _NAN, _NAN)
    latency_p99_us: float = _NAN
    compute_p99_us: float = _NAN
    overruns: float = _NAN


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """One decoded ControllerStatus frame: state, fault bits and the one slot it carries."""

    counter: int
    state: int
    fault_bits: int
    slot: int
    slot_name: str
    value: float


@dataclass(slots=True)
class RxStats:
    """Receive counters. `rejections` has every Reason as a key (0 when none seen)."""

    frames_ok: int = 0
    samples_ok: int = 0
    lost_frames: int = 0
    rejections: dict[Reason, int] = field(default_factory=lambda: {r: 0 for r in Reason})

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())


# --------------------------------------------------------------------------------------------------
# Compiled layout


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as read from the DBC (little-endian only)."""

    name: str
    start: int
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    identity: bool        # cantools returns the raw value unscaled
    int_conversion: bool  # integer scale and offset (cantools' divmod path on encode)

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    def to_raw(self, value: float) -> int | float:
        """Physical -> raw exactly as cantools does it; raises EncodeError if not representable."""
        if self.is_float:
            return float(value)
        try:
            if self.identity:
                raw = round(value)
            elif self.int_conversion:
                v = value - self.offset
                quotient, remainder = divmod(v, self.scale)
                raw = round(quotient if remainder == 0 else v / self.scale)
            else:
                raw = round((value - self.offset) / self.scale)
        except (ValueError, OverflowError):
            raise EncodeError(f"{self.name} = {value!r} is not finite; only finite values can be "
                              f"encoded") from None
        if not self.raw_min <= raw <= self.raw_max:
            lo = self.raw_min * self.scale + self.offset
            hi = self.raw_max * self.scale + self.offset
            raise EncodeError(f"{self.name} = {value!r} {self.unit} is outside what the wire can carry "
                              f"[{lo:g}, {hi:g}]; saturate it before encoding")
        return raw


_INT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
              (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}
_FLOAT_CODES = {32: "f", 64: "d"}


class _Group:
    """Precompiled (un)packing of a set of non-overlapping signals within one 8-byte frame.

    Built once from the DBC: byte-aligned 8/16/32/64-bit signals go through one struct, the others
    are bit fields of the frame read as one little-endian integer. The scaling, the plausibility
    check and the packing are generated as straight-line Python from the signals' start bits,
    lengths, factors, offsets and [min|max] (`self.source` shows the code), so the hot path has no
    loop over signals. Values are in `self.signals` order. The arithmetic is cantools' own:
    decode `raw * scale + offset` (raw unchanged for a 1/0 conversion), encode `round((v - offset)
    / scale)` (cantools' divmod path for integer factors).
    """

    def __init__(self, signals: list[SignalLayout]) -> None:
        aligned = [s for s in signals if s.start % 8 == 0 and
                   ((s.is_float and s.length in _FLOAT_CODES) or
                    (not s.is_float and (s.length, s.signed) in _INT_CODES))]
        aligned.sort(key=lambda s: s.start)
        bits = [s for s in signals if s not in aligned]
        if any(s.is_float for s in bits):
            bad = next(s for s in bits if s.is_float)
            raise DbcError(f"float signal {bad.name} must be byte-aligned with 32 or 64 bits")
        fmt, pos = "<", 0
        for s in aligned:
            fmt += "x" * (s.start // 8 - pos)
            fmt += _FLOAT_CODES[s.length] if s.is_float else _INT_CODES[(s.length, s.signed)]
            pos = s.start // 8 + s.length // 8
        self.signals: tuple[SignalLayout, ...] = tuple(aligned + bits)
        self.names: tuple[str, ...] = tuple(s.name for s in self.signals)
        self.minimums = tuple(s.minimum for s in self.signals)
        self.maximums = tuple(s.maximum for s in self.signals)
        n = len(self.signals)
        rs = [f"r{i}" for i in range(n)]
        vs = [f"v{i}" for i in range(n)]
        ns: dict[str, Any] = {"_unpack": struct.Struct(fmt).unpack_from if aligned else None,
                              "_from_bytes": int.from_bytes, "_pf": struct.Struct("<f").pack,
                              "_pd": struct.Struct("<d").pack, "_signals": self.signals}
        unpack = []
        if aligned:
            unpack.append(f"    {', '.join(rs[:len(aligned)])}, = _unpack(data)")
        if bits:
            unpack.append("    r = _from_bytes(data, 'little')")
            for i, s in enumerate(bits, len(aligned)):
                unpack.append(f"    r{i} = (r >> {s.start}) & {(1 << s.length) - 1}")
                if s.signed:
                    unpack.append(f"    if r{i} & {1 << (s.length - 1)}: r{i} -= {1 << s.length}")
        # raw(data) -> tuple of raw values
        src = ["def raw(data):", *unpack, f"    return ({', '.join(rs)},)"]
        # physical(data) -> tuple of physical values
        src += ["def physical(data):", *unpack]
        terms = [r if s.identity else f"{r} * {s.scale!r} + {s.offset!r}" for r, s in zip(rs, self.signals)]
        src.append(f"    return ({', '.join(terms)},)")
        self.unpack_lines, self.terms, self.conds, self.namespace = unpack, terms, [], ns
        # check(values) -> index of the first implausible value (NaN included) or -1
        src.append("def check(values):")
        src.append(f"    {', '.join(vs)}, = values")
        for i, s in enumerate(self.signals):
            lo = "" if s.minimum == -math.inf else f"{s.minimum!r} <= "
            hi = "" if s.maximum == math.inf else f" <= {s.maximum!r}"
            cond = f"{lo}v{i}{hi}" if lo or hi else f"v{i} == v{i}"  # bare NaN check
            self.conds.append(cond)
            src.append(f"    if not {cond}: return {i}")
        src.append("    return -1")
        # pack(v...) -> frame bits as int; any failure -> the slow path names the signal
        src.append(f"def pack({', '.join(vs)}):")
        src.append("    try:")
        parts = []
        for i, s in enumerate(self.signals):
            v = vs[i]
            if s.is_float:
                src.append(f"        r{i} = _from_bytes({'_pf' if s.length == 32 else '_pd'}({v}), 'little')")
            else:
                if s.identity:
                    src.append(f"        r{i} = round({v})")
                elif s.int_conversion:
                    src.append(f"        q, m = divmod({v} - {s.offset!r}, {s.scale!r})")
                    src.append(f"        r{i} = round(q if m == 0 else ({v} - {s.offset!r}) / {s.scale!r})")
                else:
                    src.append(f"        r{i} = round(({v} - {s.offset!r}) / {s.scale!r})")
                src.append(f"        if not {s.raw_min} <= r{i} <= {s.raw_max}: raise ValueError")
            mask = (1 << s.length) - 1
            parts.append(f"(r{i} & {mask}) << {s.start}" if s.signed or s.is_float else f"r{i} << {s.start}")
        src.append(f"        return {' | '.join(parts) or '0'}")
        src.append("    except (ValueError, OverflowError, TypeError):")
        src.append(f"        _slow_pack(_signals, ({', '.join(vs)},))")
        src.append("        raise")
        ns["_slow_pack"] = _slow_pack
        self.source = "\n".join(src) + "\n"
        exec(compile(self.source, f"<dbc codec {'/'.join(self.names)}>", "exec"), ns)
        self.raw = ns["raw"]
        self.physical = ns["physical"]
        self.check = ns["check"]
        self.pack = ns["pack"]

    def pack_int(self, values: Iterable) -> int:
        """Physical values (in `self.signals` order) -> the frame bits as a little-endian integer.
        Raises EncodeError naming the signal when a value cannot be carried."""
        return self.pack(*values)


def _slow_pack(signals: tuple[SignalLayout, ...], values: tuple) -> None:
    """Raise the precise EncodeError for the first value that cannot be packed."""
    for s, v in zip(signals, values):
        raw = s.to_raw(v)
        if s.is_float:
            try:
                struct.pack("<f" if s.length == 32 else "<d", raw)
            except OverflowError:
                raise EncodeError(f"{s.name} = {v!r} overflows a float{s.length}") from None


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One message as compiled from the DBC."""

    name: str
    frame_id: int
    data_id: int
    register: int           # CRC register after the data ID bytes
    counter_byte: int
    counter_shift: int
    crc_byte: int
    plain: _Group           # non-multiplexed payload signals (the multiplexer first if any)
    mux_name: str | None
    muxed: dict             # mux value -> _Group
    cycle_time_ms: int | None
    senders: tuple[str, ...]
    # fused hot path: data -> (counter, plain values) when CRC and plausibility pass, else None
    fast: Any = None

    def counter_of(self, data: bytes) -> int:
        return (data[self.counter_byte] >> self.counter_shift) & 0x0F

    def crc_ok(self, data: bytes) -> bool:
        return e2e_crc_from_register(self.register, data) == data[self.crc_byte]

    def seal(self, payload_int: int, counter: int) -> bytes:
        """Add counter and CRC to the payload bits (bytes 0-5); returns the 8 data bytes."""
        first7 = (payload_int | ((counter & 0x0F) << (8 * self.counter_byte + self.counter_shift))
                  ).to_bytes(FRAME_LENGTH - 1, "little")
        return first7 + _BYTE[e2e_crc_from_register(self.register, first7)]


def _camel_to_upper(name: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).upper()


def default_dbc_path() -> Path:
    """The DBC to use when none is given: $MRD_DBC, else dbc/mr_damper.dbc of this source tree."""
    env = os.environ.get("MRD_DBC")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "dbc" / "mr_damper.dbc"


def _compile_signal(sig: Any, message: str) -> SignalLayout:
    if sig.byte_order != "little_endian":
        raise DbcError(f"{message}.{sig.name}: only little-endian (@1) signals are supported")
    scale, offset = sig.scale, sig.offset
    return SignalLayout(
        name=sig.name, start=sig.start, length=sig.length, signed=sig.is_signed,
        is_float=sig.is_float, scale=scale, offset=offset,
        minimum=-math.inf if sig.minimum is None else sig.minimum,
        maximum=math.inf if sig.maximum is None else sig.maximum,
        unit=sig.unit or "",
        identity=(scale == 1 and offset == 0),
        int_conversion=(not sig.is_float and isinstance(scale, int) and isinstance(offset, int)),
    )


def _compile_message(msg: Any) -> MessageLayout:
    where = f"DBC message {msg.name} (0x{msg.frame_id:X})"
    if msg.is_extended_frame or msg.is_fd or msg.length != FRAME_LENGTH:
        raise DbcError(f"{where}: must be a classical 11-bit frame of {FRAME_LENGTH} bytes")
    attr = msg.dbc.attributes.get(DATA_ID_ATTRIBUTE) if msg.dbc else None
    if attr is None or not isinstance(attr.value, int):
        raise DbcError(f"{where}: declare the integer attribute BA_ \"{DATA_ID_ATTRIBUTE}\"")
    by_name = {s.name: s for s in msg.signals}
    cnt, crc = by_name.get(COUNTER_SIGNAL), by_name.get(CRC_SIGNAL)
    if cnt is None or cnt.length != 4 or cnt.start != 48 or cnt.is_signed:
        raise DbcError(f"{where}: needs unsigned {COUNTER_SIGNAL} : 48|4@1+ (low nibble of byte 6)")
    if crc is None or crc.length != 8 or crc.start != 56 or crc.is_signed:
        raise DbcError(f"{where}: needs unsigned {CRC_SIGNAL} : 56|8@1+ (byte 7)")
    plain, muxed_sigs, mux_name = [], {}, None
    for s in msg.signals:
        if s.name in (COUNTER_SIGNAL, CRC_SIGNAL):
            continue
        lay = _compile_signal(s, msg.name)
        if lay.start + lay.length > 8 * PAYLOAD_BYTES:
            raise DbcError(f"{where}: signal {s.name} leaves bytes 0-{PAYLOAD_BYTES - 1}")
        if s.is_multiplexer:
            if mux_name is not None:
                raise DbcError(f"{where}: only one multiplexer level is supported")
            mux_name = s.name
            plain.insert(0, lay)
        elif s.multiplexer_ids:
            for mid in s.multiplexer_ids:
                muxed_sigs.setdefault(mid, []).append(lay)
        else:
            plain.append(lay)
    plain_group = _Group(plain)
    muxed = {mid: _Group(sigs) for mid, sigs in muxed_sigs.items()}
    register = e2e_register(attr.value)
    return MessageLayout(
        name=msg.name, frame_id=msg.frame_id, data_id=attr.value,
        register=register,
        counter_byte=cnt.start // 8, counter_shift=cnt.start % 8, crc_byte=crc.start // 8,
        plain=plain_group, mux_name=mux_name, muxed=muxed,
        cycle_time_ms=msg.cycle_time, senders=tuple(msg.senders or ()),
        fast=_fuse(plain_group, register, cnt.start, crc.start // 8, msg.name),
    )


def _fuse(group: _Group, register: int, counter_start: int, crc_byte: int, name: str):
    """Generate the receive hot path of one message: CRC over bytes 0-6 from the data ID's
    precomputed register, plain signal decode and plausibility check in one straight-line function.
    Returns (counter, values) or None, in which case the caller's generic check names the fault."""
    src = ["def fast(data, T=_T):", f"    c = T[{register} ^ data[0]]"]
    src += [f"    c = T[c ^ data[{i}]]" for i in range(1, 7)]
    src.append(f"    if c ^ {XOR_OUT} != data[{crc_byte}]: return None")
    src += group.unpack_lines
    vals = []
    for i, s in enumerate(group.signals):
        src.append(f"    v{i} = {group.terms[i]}")
        src.append(f"    if not {group.conds[i]}: return None")
        vals.append(f"v{i}")
    src.append(f"    return (data[{counter_start // 8}] >> {counter_start % 8}) & 15, ({', '.join(vals)},)")
    ns = {"_T": TABLE, **group.namespace}
    source = "\n".join(src) + "\n"
    exec(compile(source, f"<dbc codec {name} fast path>", "exec"), ns)
    return ns["fast"]


def _choices(msg: Any, signal: str) -> dict[int, str]:
    sig = msg.get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (sig.choices or {}).items()}


# --------------------------------------------------------------------------------------------------
# Codec


class Codec:
    """Encoder and factory of receivers for the frames of one DBC.

    Attributes read from the DBC: `ids` (message name -> frame ID), `DAMPER_SENSORS_ID`,
    `BODY_SENSORS_ID`, `CURRENT_COMMAND_ID`, `CONTROLLER_STATUS_ID`, `modes` / `states` /
    `status_slots` (value -> name), `fault_bits` (bit mask -> name), and the enums `Mode`, `State`
    (IntEnum) and `Fault` (IntFlag) with UPPER_SNAKE member names (e.g. `Mode.ADAPTIVE`,
    `Fault.SAMPLE_TIMEOUT`). `dbc_text` is the DBC file's text (to attach to logs).

    TX alive counters: one per message, starting at 0, +1 per encoded frame modulo 16; the sensor
    frames use the sample's counter instead. Not thread-safe (one Codec per sending thread).
    """

    def __init__(self, dbc_path: str | os.PathLike | None = None) -> None:
        import cantools  # imported here so that importing the module stays cheap

        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        if not path.is_file():
            raise FileNotFoundError(f"DBC not found at {path}; pass dbc_path= or set MRD_DBC")
        self.dbc_path = path
        self.dbc_text = path.read_text()
        self.db = cantools.database.load_string(self.dbc_text, database_format="dbc", strict=True)
        self.layouts: dict[str, MessageLayout] = {}
        for name in MESSAGE_NAMES:
            try:
                msg = self.db.get_message_by_name(name)
            except KeyError:
                raise DbcError(f"{path}: message {name} is missing") from None
            self.layouts[name] = _compile_message(msg)
        self.by_id: dict[int, MessageLayout] = {lay.frame_id: lay for lay in self.layouts.values()}
        self.ids: dict[str, int] = {n: lay.frame_id for n, lay in self.layouts.items()}
        self.DAMPER_SENSORS_ID = self.ids[DAMPER_SENSORS]
        self.BODY_SENSORS_ID = self.ids[BODY_SENSORS]
        self.CURRENT_COMMAND_ID = self.ids[CURRENT_COMMAND]
        self.CONTROLLER_STATUS_ID = self.ids[CONTROLLER_STATUS]

        cmd_msg = self.db.get_message_by_name(CURRENT_COMMAND)
        st_msg = self.db.get_message_by_name(CONTROLLER_STATUS)
        self.modes = _choices(cmd_msg, COMMAND_SIGNALS["mode"])
        self.states = _choices(st_msg, STATUS_STATE)
        self.fault_bits = _choices(st_msg, STATUS_FAULTS)
        self.status_slots = _choices(st_msg, STATUS_MUX)
        self.Mode = enum.IntEnum("Mode", {_camel_to_upper(v): k for k, v in self.modes.items()})
        self.State = enum.IntEnum("State", {_camel_to_upper(v): k for k, v in self.states.items()})
        self.Fault = enum.IntFlag("Fault", {_camel_to_upper(v): k for k, v in self.fault_bits.items()})

        self._check_sample_mapping()
        self._check_command_status_mapping()
        # Sample field -> (largest plausible change per second, one quantum) from the DBC
        self.sample_rate_limits: dict[str, tuple[float, float]] = {}
        for fld, msg_name, sig, _ in SAMPLE_SIGNALS:
            s = self.db.get_message_by_name(msg_name).get_signal_by_name(sig)
            attr = s.dbc.attributes.get(RATE_ATTRIBUTE) if s.dbc is not None else None
            if attr is not None and attr.value:
                if not (isinstance(attr.value, (int, float)) and math.isfinite(attr.value) and attr.value > 0):
                    raise DbcError(f"{msg_name}.{sig}: {RATE_ATTRIBUTE} {attr.value!r} must be a finite number > 0")
                self.sample_rate_limits[fld] = (float(attr.value), float(s.scale))
        self._tx_counters: dict[str, int] = {n: 0 for n in MESSAGE_NAMES}
        self._status_slot_order = tuple(sorted(self.status_slots))
        self._status_slot_next = 0

    def signal_range(self, message: str, signal: str) -> tuple[float, float, str]:
        """(minimum, maximum, unit) of a signal: its plausibility range intersected with what its raw
        range can carry (what a receiver accepts and an encoder can send)."""
        lay = self.layouts[message]
        groups = [lay.plain, *lay.muxed.values()]
        for g in groups:
            if signal in g.names:
                s = g.signals[g.names.index(signal)]
                lo = max(s.minimum, s.raw_min * s.scale + s.offset) if not s.is_float else s.minimum
                hi = min(s.maximum, s.raw_max * s.scale + s.offset) if not s.is_float else s.maximum
                return lo, hi, s.unit
        raise KeyError(f"{message} has no signal {signal}")

    # -- load-time consistency between the DBC and the dataclasses -----------------------------
    def _check_sample_mapping(self) -> None:
        for msg_name in (DAMPER_SENSORS, BODY_SENSORS):
            group = self.layouts[msg_name].plain
            want = {sig for _, m, sig, _ in SAMPLE_SIGNALS if m == msg_name}
            if set(group.names) != want:
                raise DbcError(f"{msg_name}: payload signals {sorted(group.names)} do not match the "
                               f"Sample fields' signals {sorted(want)}; update SAMPLE_SIGNALS")
        for fld, msg_name, sig, unit in SAMPLE_SIGNALS:
            got = self.layouts[msg_name].plain.signals[self.layouts[msg_name].plain.names.index(sig)]
            if got.unit != unit:
                raise DbcError(f"{msg_name}.{sig}: unit {got.unit!r} but Sample.{fld} is in {unit!r}")
        d, b = self.layouts[DAMPER_SENSORS].plain.names, self.layouts[BODY_SENSORS].plain.names
        self._damper_idx = tuple(d.index(sig) for _, m, sig, _ in SAMPLE_SIGNALS if m == DAMPER_SENSORS)
        self._body_idx = tuple(b.index(sig) for _, m, sig, _ in SAMPLE_SIGNALS if m == BODY_SENSORS)
        self._damper_fields = tuple(f for f, m, _, _ in SAMPLE_SIGNALS if m == DAMPER_SENSORS)
        self._body_fields = tuple(f for f, m, _, _ in SAMPLE_SIGNALS if m == BODY_SENSORS)
        # encode order: for each signal of the compiled group, which Sample field
        self._damper_enc = operator.attrgetter(*(next(f for f, m, s, _ in SAMPLE_SIGNALS if s == n) for n in d))
        self._body_enc = operator.attrgetter(*(next(f for f, m, s, _ in SAMPLE_SIGNALS if s == n) for n in b))

    def _check_command_status_mapping(self) -> None:
        names = self.layouts[CURRENT_COMMAND].plain.names
        if set(names) != set(COMMAND_SIGNALS.values()):
            raise DbcError(f"{CURRENT_COMMAND}: payload signals {sorted(names)} do not match "
                           f"{sorted(COMMAND_SIGNALS.values())}")
        self._cmd_idx = tuple(names.index(COMMAND_SIGNALS[k]) for k in ("current_a", "mode", "echo_counter"))
        st = self.layouts[CONTROLLER_STATUS]
        if st.mux_name != STATUS_MUX or set(st.plain.names) != {STATUS_MUX, STATUS_STATE, STATUS_FAULTS}:
            raise DbcError(f"{CONTROLLER_STATUS}: expected multiplexer {STATUS_MUX} and signals "
                           f"{STATUS_STATE}, {STATUS_FAULTS}")
        for slot, name in self.status_slots.items():
            group = st.muxed.get(slot)
            if group is None or group.names != (name,) or name not in STATUS_SLOT_FIELDS:
                raise DbcError(f"{CONTROLLER_STATUS}: slot {slot} ({name}) must carry exactly the "
                               f"signal {name}, known to STATUS_SLOT_FIELDS")
        self._st_idx = tuple(st.plain.names.index(n) for n in (STATUS_MUX, STATUS_STATE, STATUS_FAULTS))

    # -- TX ------------------------------------------------------------------------------------
    def next_counter(self, message: str) -> int:
        """Take the message's TX alive counter (0..15) and advance it."""
        c = self._tx_counters[message]
        self._tx_counters[message] = (c + 1) % COUNTER_MODULO
        return c

    def encode_message(self, message: str, values: dict[str, float],
                       counter: int | None = None) -> tuple[int, bytes]:
        """Generic encoder: physical payload values by DBC signal name (AliveCounter and CRC are
        added; for a multiplexed message give the multiplexer and the selected signal).
        `counter` None takes the message's TX counter. For tests and fault injection; the hot-path
        encoders below avoid the dict. Raises EncodeError / KeyError naming the problem."""
        lay = self.layouts[message]
        try:
            r = lay.plain.pack_int([values[n] for n in lay.plain.names])
            if lay.mux_name is not None:
                mux = values[lay.mux_name]
                group = lay.muxed.get(mux)
                if group is None:
                    raise EncodeError(f"{message}: {lay.mux_name} = {mux} selects no signal")
                r |= group.pack_int([values[n] for n in group.names])
        except KeyError as e:
            raise KeyError(f"{message}: missing value for signal {e.args[0]}") from None
        c = self.next_counter(message) if counter is None else counter
        return lay.frame_id, lay.seal(r, c)

    def encode_sample(self, sample: Sample) -> list[tuple[int, bytes]]:
        """Both sensor frames of one sample, counter = sample.counter: [(id, data), (id, data)]
        in the order DamperSensors, BodySensors. Raises EncodeError if a value cannot be carried
        (values outside the plausibility range but representable are sent: the receiver judges)."""
        d, b = self.layouts[DAMPER_SENSORS], self.layouts[BODY_SENSORS]
        c = sample.counter
        if not 0 <= c < COUNTER_MODULO:
            raise EncodeError(f"sample counter {c} is not in 0..15; use counter % 16")
        return [
            (d.frame_id, d.seal(d.plain.pack(*self._damper_enc(sample)), c)),
            (b.frame_id, b.seal(b.plain.pack(*self._body_enc(sample)), c)),
        ]

    def encode_command(self, current_a: float, mode: int, echo_counter: int) -> tuple[int, bytes]:
        """One CurrentCommand with the next TX counter. `mode` is a `Mode` value."""
        lay = self.layouts[CURRENT_COMMAND]
        vals = [0.0, 0, 0]
        for i, v in zip(self._cmd_idx, (current_a, int(mode), echo_counter)):
            vals[i] = v
        return lay.frame_id, lay.seal(lay.plain.pack_int(vals), self.next_counter(CURRENT_COMMAND))

    def encode_status(self, status: Status, slot: int | None = None) -> tuple[int, bytes]:
        """One ControllerStatus frame carrying `slot` (a `status_slots` key); None takes the next
        slot of the rotation 0, 1, ..., 10, 0, ... (send at 10-100 Hz: one full set per rotation)."""
        lay = self.layouts[CONTROLLER_STATUS]
        if slot is None:
            slot = self._status_slot_order[self._status_slot_next]
            self._status_slot_next = (self._status_slot_next + 1) % len(self._status_slot_order)
        name = self.status_slots.get(slot)
        if name is None:
            raise EncodeError(f"status slot {slot} is not in the DBC's {STATUS_MUX} table "
                              f"{sorted(self.status_slots)}")
        fld, idx = STATUS_SLOT_FIELDS[name]
        value = getattr(status, fld)
        if idx is not None:
            value = value[idx]
        vals = [0, 0, 0]
        for i, v in zip(self._st_idx, (slot, int(status.state), int(status.fault_bits))):
            vals[i] = v
        r = lay.plain.pack_int(vals) | lay.muxed[slot].pack_int((value,))
        return lay.frame_id, lay.seal(r, self.next_counter(CONTROLLER_STATUS))

    # -- stateless decode ----------------------------------------------------------------------
    def decode_values(self, arbitration_id: int, data: bytes) -> dict[str, float | int]:
        """All signals of a frame by DBC name, as cantools decode_message(decode_choices=False)
        gives them (AliveCounter and CRC included). No checks: for logs and tools.
        Raises KeyError for an unknown ID."""
        lay = self.by_id[arbitration_id]
        out = dict(zip(lay.plain.names, lay.plain.physical(data)))
        if lay.mux_name is not None:
            group = lay.muxed.get(out[lay.mux_name])
            if group is not None:
                out.update(zip(group.names, group.physical(data)))
        out[COUNTER_SIGNAL] = lay.counter_of(data)
        out[CRC_SIGNAL] = data[lay.crc_byte]
        return out

    # -- receivers -----------------------------------------------------------------------------
    def sample_assembler(self, max_counter_delta: int = 1) -> SampleAssembler:
        return SampleAssembler(self, max_counter_delta)

    def command_decoder(self, max_counter_delta: int = 1) -> CommandDecoder:
        return CommandDecoder(self, max_counter_delta)


class _Receiver:
    """Shared frame checks: ID, DLC, CRC, counter continuity, plausibility. Pure, not thread-safe."""

    def __init__(self, codec: Codec, names: tuple[str, ...], max_counter_delta: int) -> None:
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
            return self._reject(Reason.MALFORMED, f"malformed frame: arbitration_id {fid!r}, "
                                f"is_extended {is_extended!r}, dlc {dlc!r}, data {type(data).__name__} "
                                "(the ID and DLC must be integers, the data bytes)", -1)
        lay = self._layouts.get(fid)
        if lay is None or is_extended:
            kind = "extended" if is_extended else "standard"
            return self._reject(Reason.UNKNOWN_ID, f"unexpected {kind} ID 0x{fid:X}: this receiver "
                                f"accepts {self._accepts}", fid)
        n = len(data)
        if n != FRAME_LENGTH or (dlc is not None and dlc != FRAME_LENGTH):
            return self._reject(Reason.WRONG_DLC, f"{lay.name} 0x{fid:X}: DLC {dlc if dlc is not None else n}"
                                f" with {n} data bytes, expected {FRAME_LENGTH}", fid)
        if e2e_crc_from_register(lay.register, data) != data[lay.crc_byte]:
            return self._reject(Reason.BAD_CRC, f"{lay.name} 0x{fid:X}: CRC 0x{data[lay.crc_byte]:02X}"
                                f" does not match the data (data ID 0x{lay.data_id:04X})", fid)
        c = (data[lay.counter_byte] >> lay.counter_shift) & 0x0F
        last = self._last[fid]
        if last is not None:
            delta = (c - last) % COUNTER_MODULO
            if delta == 0:
                return self._reject(Reason.REPEATED_COUNTER,
                                    f"{lay.name} 0x{fid:X}: counter {c} repeated", fid, c)
            if delta > 1:
                self.stats.lost_frames += delta - 1
                if delta > self.max_counter_delta:
                    self._last[fid] = c
                    return self._reject(Reason.COUNTER_JUMP, f"{lay.name} 0x{fid:X}: counter jumped "
                                        f"{last} -> {c} ({delta - 1} frame(s) missing)", fid, c)
        self._last[fid] = c
        values = lay.plain.physical(data)
        bad = lay.plain.check(values)
        if bad >= 0:
            return self._implausible(lay, lay.plain, bad, values[bad], c)
        return lay, c, values

    def _implausible(self, lay: MessageLayout, group: _Group, i: int, v: Any, c: int) -> Rejection:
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

    def __init__(self, codec: Codec, max_counter_delta: int = 1) -> None:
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
        # through the generic check, which finds and names the fault.
        r = None
        if (lay is not None and type(arbitration_id) is int and is_extended is False and
                (type(data) is bytearray or type(data) is bytes) and len(data) == FRAME_LENGTH and (dlc is None or dlc == FRAME_LENGTH)):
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
        other = BODY_SENSORS if p[0] == self._damper_id else DAMPER_SENSORS
        return self._reject(Reason.INCOMPLETE_SAMPLE, f"sample {p[1]}: {self._names[p[0]]} without "
                            f"{other} (next: {self._names[arbitration_id]} counter {c})", p[0], p[1])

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

    def __init__(self, codec: Codec, max_counter_delta: int = 1) -> None:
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


_DEFAULT: Codec | None = None


def default_codec() -> Codec:
    """A process-wide Codec of the default DBC, loaded on first use (do not share its TX counters
    between threads)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Codec()
    return _DEFAULT


_LAZY = {"DAMPER_SENSORS_ID", "BODY_SENSORS_ID", "CURRENT_COMMAND_ID", "CONTROLLER_STATUS_ID",
         "Mode", "State", "Fault", "MODES", "STATES", "FAULT_BITS", "STATUS_SLOTS", "IDS"}


def __getattr__(name: str) -> Any:
    """Module-level IDs and value tables as read from the default DBC (loaded on first access)."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    c = default_codec()
    table = {"MODES": c.modes, "STATES": c.states, "FAULT_BITS": c.fault_bits,
             "STATUS_SLOTS": c.status_slots, "IDS": c.ids}
    return table[name] if name in table else getattr(c, name)
