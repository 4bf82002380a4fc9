"""What the wire does to a sensor sample: saturation to the representable range and quantisation.

Both read from the DBC through the codec (no layout constants here). The plant emulator saturates each
value before encoding (a real sensor saturates too); `mrd-sim --quantize` runs each sample through
encode + decode so that its command sequence equals a lockstep run over a bus.
"""
from __future__ import annotations

from mrd.wire.codec import BODY_SENSORS, DAMPER_SENSORS, SAMPLE_SIGNALS, Codec, Sample


class SensorWire:
    def __init__(self, codec: Codec):
        self.codec = codec
        self._asm = codec.sample_assembler(max_counter_delta=14)
        self.limits: dict[str, tuple[float, float]] = {}
        for fld, msg, sig, _unit in SAMPLE_SIGNALS:
            group = codec.layouts[msg].plain
            s = group.signals[group.names.index(sig)]
            self.limits[fld] = (s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset)
        self._fields = tuple(f for f, *_ in SAMPLE_SIGNALS)
        self._counter = 0

    def clip(self, counter: int, m) -> Sample:
        """A Sample from any object with the sensor fields, each saturated to what the wire can carry."""
        vals = []
        for f in self._fields:
            lo, hi = self.limits[f]
            v = getattr(m, f)
            vals.append(lo if v < lo else (hi if v > hi else v))
        return Sample(counter, *vals)

    def __call__(self, m) -> Sample:
        """The sample as the controller would decode it (saturated, quantised by the DBC's factors)."""
        s = self.clip(self._counter, m)
        self._counter = (self._counter + 1) % 16
        out = None
        for fid, data in self.codec.encode_sample(s):
            out = self._asm.feed(fid, data)
        if not isinstance(out, Sample):
            # implausible but representable values are rejected by the controller; offline, pass them on
            # unquantised so the caller sees what was sent (the core guards itself)
            return s
        return out


    def command(self, current_a: float) -> float:
        """The coil current the plant decodes from a CurrentCommand carrying current_a."""
        fid, data = self.codec.encode_command(current_a, 1, 0)
        return self.codec.decode_values(fid, data)["CurrentRequest"]


__all__ = ["SensorWire", "DAMPER_SENSORS", "BODY_SENSORS"]
