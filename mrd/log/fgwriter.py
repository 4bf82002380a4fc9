"""foxglove-sdk's compiled MCAP writer behind the subset of `mcap.writer.Writer` that `mrd.log.writer.McapLog` uses.

Why: on the writer thread, `mcap.writer.Writer.add_message` is pure Python (about 9 us a message here,
holding the GIL the 1 kHz loop needs); foxglove-sdk's Rust writer takes the encoded bytes in about 2 us
and builds, compresses and writes chunks in Rust. `McapLog(backend="foxglove")` still encodes each
message with orjson on its own writer thread and never calls foxglove from the loop: `Channel.log()`
compresses a full chunk inline (over 1 ms, measured), which the loop must never wait for.

Differences from the pure-Python writer, all visible to readers:
- MCAP `sequence` is foxglove's own per-channel counter, not mrd's log-wide one, so a gap in the
  sequence of one channel is not a count of dropped messages (the log's close event and metadata still
  carry the written and dropped totals);
- `publish_time` equals `log_time`; the header's library string is foxglove's;
- the writer opens the file by path (a Python file object would make Rust call back into Python, under
  the GIL, for every write).
"""
from __future__ import annotations

import json
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions


class _NoFile:
    """Stands in for McapLog's file handle: the Rust writer owns the file (tell() never moves, so McapLog's
    chunk-boundary check leaves the flushing to the flush interval)."""

    def tell(self) -> int:
        return 0

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class FoxgloveWriter:
    """`start`, `add_metadata`, `add_attachment`, `register_schema`, `register_channel`, `add_message`,
    `flush`, `finish`, with `mcap.writer.Writer`'s keyword names. Not thread-safe: one writer thread."""

    def __init__(self, path: Path, chunk_size: int, compression: str) -> None:
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[compression]
        # compression_threads=0: compress on the calling (writer) thread, not on extra threads that
        # would compete with the loop for the 2 cores
        opts = MCAPWriteOptions(chunk_size=chunk_size, compression=comp, compression_threads=0)
        self.context = foxglove.Context()
        self.writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=self.context,
                                         writer_options=opts)
        self._schemas: list[foxglove.Schema] = []
        self._channels: list = []

    def start(self, profile: str = "", library: str = "") -> None:
        pass                                              # the header is written by open_mcap

    def add_metadata(self, name: str, data: dict) -> None:
        self.writer.write_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self.writer.attach(log_time=log_time, create_time=create_time, name=name, media_type=media_type,
                           data=bytes(data))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append(foxglove.Schema(name=name, encoding=encoding, data=bytes(data)))
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata=None) -> int:
        ch = foxglove.Channel(topic, schema=self._schemas[schema_id - 1], message_encoding=message_encoding,
                              context=self.context, metadata=dict(metadata or {}))
        self._channels.append(ch.base)                   # the compiled channel: log(bytes, log_time)
        return len(self._channels)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int = 0,
                    sequence: int = 0) -> None:
        self._channels[channel_id - 1].log(data, log_time)

    def flush(self) -> None:
        self.writer.flush()

    def finish(self) -> None:
        self.writer.close()
        for ch in self._channels:
            ch.close()


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
