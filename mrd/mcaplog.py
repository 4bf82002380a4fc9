"""MCAP run logs: a non-blocking writer for the 1 kHz daemons and tolerant readers (SPEC section 7).

Writing (`McapLog`):
- `write(topic, msg, log_time_ns)` is the only call on the hot path. It appends one tuple to a bounded
  in-memory queue and returns; JSON encoding, chunking, compression and file I/O happen on a background
  thread. When the queue is full the message is dropped and counted (never blocks, unless the log was
  opened with `on_full="block"`, meant for tools, not for the control loop).
- Ownership of `msg` passes to the log: the caller must not mutate it after `write()`. `msg` is a dict
  matching the topic's JSON Schema (`mrd.logschemas`), or a python-can `Message` (converted to a
  `can.frame` dict on the writer thread), or any object with a `to_log_dict()` method.
- Every message gets a log-wide sequence number at `write()` time (MCAP `sequence`), continuous across
  rotations; dropped messages consume one, so a gap in sequences is exactly a drop.
- `log_time_ns` is the caller's log clock (integer ns; default `time.time_ns()`). Events the log writes
  itself (drops, rotation, close) are stamped with the latest caller log time seen, so a log whose
  times are derived from sample times stays deterministic apart from those events.
- Chunks are small (64 KiB default) and compressed (zstd, else lz4, else none); a chunk is also closed
  at least every `flush_interval_s` while messages arrive, so a SIGKILL loses at most the open chunk
  (<= flush_interval_s of data). Bytes are handed to the OS after each chunk (no fsync: a process kill
  loses nothing the OS has, a power loss may).
- Cost off the hot path: the writer thread spends ~25-30 us per message (json + mcap record), about
  15 % of one core at 5 messages/ms, in slices of 4 messages with a short sleep between, and holds the
  GIL ~0.5 ms each time it finishes a 64 KiB chunk; see bench/bench_mcaplog.py for the loop lateness.
- Memory is bounded by the queue (`queue_size` messages) plus one chunk, plus the mcap writer's chunk
  index (about 0.3 KiB per chunk); rotate long runs (`rotate()`) to bound the latter.
- Each file explains itself: header profile "", metadata record `mrd.run` (versions, start time,
  scenario, run id, host, pid, argv), every attachment given (DBC, effective configuration, ...), and
  at close a metadata record `mrd.log_close` and an event with the written/dropped counts.

Reading (`iter_log`, `read_log`, `read_attachments`, `read_metadata`) streams the file, so complete,
still-being-written and truncated (killed) files all read up to their last complete chunk; a
`LogReadReport` tells whether the file was complete and how many messages were readable. A damaged file
(a chunk failing its CRC or decompression, a damaged record header) is read around the damage: the chunk
is skipped, the reader resynchronises on the next intact chunk, and the report says what was skipped
(`damaged`, `damaged_chunks`, `skipped_messages`, `damage`).

Writing failures (disk full, I/O error), at open or later, never raise into the caller: the writer drops
and counts, `failing` says so, and it retries in a new file every `retry_interval_s`.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import json
import logging
import queue
import os
import platform
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata as _im
from pathlib import Path
from typing import IO, Any, Callable, Iterable, Iterator

import orjson
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema, Statistics
from mcap.writer import CompressionType, Writer

from mrd import logschemas

_log = logging.getLogger("mrd.mcaplog")

__all__ = [
    "LogError", "LogStats", "McapLog", "LogReadReport", "LogAttachment", "iter_log", "iter_messages",
    "read_log", "read_attachments", "read_metadata", "LogMessage", "MCAP_SUFFIX", "LogRotator",
]

MCAP_SUFFIX = ".mcap"
DEFAULT_CHUNK_SIZE = 64 * 1024
_PROFILE = ""  # plain JSON channels need no profile
_SCHEMA_ENCODING = "jsonschema"
_MESSAGE_ENCODING = "json"
_BATCH = 256  # messages handled per batch before the writer thread looks at time/flush/drops
_SLICE = 4  # messages (~30 us each) the writer thread handles before it gives the GIL away
_SLICE_SLEEP_S = 50e-6


class LogError(Exception):
    """A log cannot be opened, written or read; the message is one line naming the file and the remedy."""


def _package_version(dist: str) -> str:
    try:
        return _im.version(dist)
    except _im.PackageNotFoundError:
        return "not installed"


def _compression(name: str) -> CompressionType:
    """Map "auto" | "zstd" | "lz4" | "none" to an available mcap CompressionType."""
    def have(mod: str) -> bool:
        try:
            __import__(mod)
            return True
        except ImportError:
            return False

    name = name.lower()
    if name == "auto":
        if have("zstandard"):
            return CompressionType.ZSTD
        if have("lz4.frame"):
            return CompressionType.LZ4
        return CompressionType.NONE
    table = {"zstd": ("zstandard", CompressionType.ZSTD), "lz4": ("lz4.frame", CompressionType.LZ4),
             "none": (None, CompressionType.NONE)}
    if name not in table:
        raise LogError(f"unknown log compression {name!r}: use auto, zstd, lz4 or none")
    mod, kind = table[name]
    if mod is not None and not have(mod):
        raise LogError(f"log compression {name!r} needs the Python package {mod.split('.')[0]!r}: "
                       "pip install it or use compression='auto'")
    return kind


# --------------------------------------------------------------------------------------------------
# encoding (writer thread only)

def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy scalars and arrays
        return o.tolist()
    if isinstance(o, (bytes, bytearray, memoryview)):
        return bytes(o).hex()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


# orjson: ~1 us per message against ~14 us for the standard library's encoder, on the writer thread that
# shares the GIL with the 1 kHz loop; it writes NaN and infinities as null, as the schemas expect
_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY


def _to_dict(msg: Any) -> dict:
    if isinstance(msg, dict):
        return msg
    if hasattr(msg, "to_log_dict"):
        return msg.to_log_dict()
    if hasattr(msg, "arbitration_id"):  # python-can Message
        return logschemas.frame_to_dict(msg)
    raise TypeError(f"cannot log a {type(msg).__name__}: pass a dict, a can.Message or an object "
                    "with to_log_dict()")


def encode_message(msg: Any) -> bytes:
    """JSON bytes of `msg` as the log stores them (NaN/inf -> null, numpy -> lists/numbers)."""
    d = _to_dict(msg)
    try:
        return orjson.dumps(d, default=_json_default, option=_ORJSON_OPTS)
    except orjson.JSONEncodeError as e:      # a TypeError: what the writer counts as a bad message
        raise TypeError(str(e)) from None


# --------------------------------------------------------------------------------------------------
# writer

@dataclass
class LogStats:
    """Counters of one McapLog since it was opened (all files). A snapshot; not updated afterwards."""
    path: str                  # file currently written (the last one after rotation)
    files: list[str]           # every file this log wrote, in order
    written: int               # messages written to a file (including the log's own events)
    dropped: int               # messages dropped because the queue was full (or after a failure)
    bad: int                   # messages that could not be encoded (wrong type), skipped
    queued: int                # messages waiting in the queue
    error: str | None = None   # the current writer failure (e.g. disk full); None when healthy
    dropped_lossy: int = 0     # low-priority messages (write(..., lossy=True)) dropped to keep room
    failures: int = 0          # times the writer failed (disk full, I/O error) since the log was opened
    resumed: int = 0           # times it resumed into a new file after a failure


_Item = tuple  # (topic | None, payload, log_time_ns, sequence)


class McapLog:
    """One run log: `<folder>/<name>.mcap`, written by a background thread.

    Real-time contract: `write()` is safe to call from the 1 kHz loop (a deque append and a few
    attribute reads, no allocation beyond the tuple, no lock, no I/O); it never raises for a full
    queue. `add_attachment`, `add_metadata`, `rotate` and `close` are not for the hot path (they
    may open files or wait). All methods may be called from any thread; `write()` from several
    threads at once is safe (the order between threads is the order of the appends).

    Raises `LogError` at construction when the folder cannot be created or written, when the file
    exists (unless `overwrite=True`), or when an option is invalid.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        name: str,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "auto",
        queue_size: int = 20_000,
        flush_interval_s: float = 1.0,
        on_full: str = "drop",
        overwrite: bool = False,
        metadata: dict[str, Any] | None = None,
        scenario: str | None = None,
        run_id: str | None = None,
        config: dict[str, Any] | None = None,
        attachments: Iterable[tuple[str, bytes | str, str]] = (),
        attach_files: Iterable[str | os.PathLike] = (),
        drop_event_interval_s: float = 1.0,
        poll_interval_s: float = 0.005,
        retry_interval_s: float = 2.0,
        fileobj: IO[bytes] | None = None,
        backend: str = "mcap",
    ) -> None:
        """Open the file, write header, metadata and attachments, and start the writer thread.

        folder, name: the file is `<folder>/<name>.mcap` (`.mcap` is added when missing); the folder
            is created when needed.
        chunk_size: uncompressed bytes per MCAP chunk; a kill loses at most the open chunk.
        compression: "auto" (zstd, else lz4, else none), "zstd", "lz4" or "none".
        queue_size: messages the queue holds before `write()` drops (20 000 = 4 s at 5 msg/ms).
        flush_interval_s: a chunk with messages is closed at least this often (> 0).
        on_full: "drop" (count and drop; for real-time loops) or "block" (wait; for tools).
        metadata: extra key/values for the `mrd.run` metadata record (values become strings).
        scenario, run_id: recorded in `mrd.run` (run_id defaults to the file name).
        config: the effective configuration, attached as `config.json`.
        attachments: (name, data, media_type) triples; str data is UTF-8 encoded.
        attach_files: files attached under their base name (a `.dbc` gets media type text/x-dbc).
        drop_event_interval_s: at most one `log_drop` event per this interval while drops happen.
        poll_interval_s: how long the writer thread sleeps when the queue is empty.
        retry_interval_s: after a write failure (disk full, I/O error) the writer drops and counts the
            messages and tries this often to continue in a new file (`<name>-resumed-NNN.mcap`, or the
            original name when nothing of it could be written); `failing` tells the caller meanwhile.
            A file that cannot even take its header is removed, so no empty files pile up.
        fileobj: write to this open binary file instead of opening one (`folder`/`name`, taken as given,
            without adding `.mcap`, then only name it in messages and `path`); it is closed by close(), as python-can's writers close theirs. rotate()
            is refused for such a log.
        backend: "mcap" (the `mcap` package's Python writer) or "foxglove" (foxglove-sdk's compiled
            writer, `mrd.fgwriter`; its MCAP sequence numbers are per channel, see there). Either runs
            on this log's writer thread, never on the caller's.
        """
        if chunk_size < 1024:
            raise LogError(f"log chunk_size {chunk_size} is too small: use at least 1024 bytes")
        if queue_size < 1:
            raise LogError(f"log queue_size {queue_size} must be >= 1")
        if not flush_interval_s > 0:
            raise LogError(f"log flush_interval_s {flush_interval_s} must be > 0 seconds")
        if on_full not in ("drop", "block"):
            raise LogError(f"log on_full {on_full!r} must be 'drop' or 'block'")
        if backend not in ("mcap", "foxglove"):
            raise LogError(f"log backend {backend!r} must be 'mcap' or 'foxglove'")
        if backend == "foxglove" and fileobj is not None:
            raise LogError("log backend 'foxglove' writes a file by path: give folder and name, not fileobj")
        self._backend = backend
        self._compression = _compression(compression)
        self._chunk_size = int(chunk_size)
        self._max = int(queue_size)
        self._block = on_full == "block"
        self._flush_interval_s = float(flush_interval_s)
        self._drop_event_interval_s = float(drop_event_interval_s)
        self._poll_s = float(poll_interval_s)
        self._overwrite = overwrite
        self._folder = Path(folder)
        self._fileobj = fileobj is not None
        self._registry = logschemas.REGISTRY

        self._q: collections.deque[_Item] = collections.deque()
        self._seq = itertools.count()
        self._dropped = 0
        self._dropped_lossy = 0
        self._lossy_limit = max(1, self._max // 4)
        self._closed = False
        self._thread_error: str | None = None
        self._failures = 0
        self._resumed = 0
        self._retry_interval_s = float(retry_interval_s)
        self._next_retry = 0.0
        # writer-thread state
        self._written = 0
        self._bad = 0
        self._file_messages = 0
        self._last_log_time = 0
        self._dropped_reported = 0
        self._last_drop_event = 0.0
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._attachments: list[tuple[str, bytes, str, int]] = []
        self._run_meta = self._base_metadata(scenario, run_id, metadata)

        for att_name, data, media_type in attachments:
            self._attachments.append(self._attachment(att_name, data, media_type))
        for p in attach_files:
            self._attachments.append(self._file_attachment(p))
        if config is not None:
            self._attachments.append(self._attachment(
                "config.json", json.dumps(config, indent=2, sort_keys=True, default=_json_default),
                "application/json"))

        path = self._path_for(name)
        if not run_id:
            self._run_meta["run_id"] = path.stem
        if fileobj is not None:
            if not hasattr(fileobj, "write") or isinstance(getattr(fileobj, "encoding", None), str):
                raise LogError(f"log file object for {path} must be opened in binary mode ('wb')")
            fh = fileobj
        else:
            fh = self._open_file(path)
        self._paths: list[Path] = [path]
        self._fh: IO[bytes] = fh
        self._writer: Writer | None = None
        try:
            self._writer = self._start_file(fh, path, rotated_from=None)
        except OSError as e:
            # disk full or I/O error before the first message: no empty file is left; the writer thread
            # retries (a daemon keeps controlling meanwhile and reports the log as failing)
            self._discard_file(fh, path)
            self._failures += 1
            self._thread_error = f"log writer for {path} failed: {type(e).__name__}: {e}"
            self._next_retry = time.monotonic() + self._retry_interval_s
            print(self._thread_error + "; retrying every " f"{self._retry_interval_s:g} s", file=sys.stderr)
        self._thread = threading.Thread(target=self._run, name=f"mcaplog:{path.name}", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- hot path

    def write(self, topic: str, msg: Any, log_time_ns: int | None = None, lossy: bool = False) -> bool:
        """Queue `msg` for `topic`; True when queued, False when dropped (queue full).

        `lossy`: a low-priority record (e.g. a rejected frame under a flood): dropped (counted in
        `dropped_lossy`) once the queue is a quarter full, so it never takes the room of the others.
        Real-time safe (no I/O, no lock, no encoding). Raises LogError only for a programming error:
        an unregistered topic, or a write after close().
        """
        seq = next(self._seq)
        if topic not in self._registry or self._closed:
            self._reject(topic)
        if log_time_ns is None:
            log_time_ns = time.time_ns()
        q = self._q
        if lossy and len(q) >= self._lossy_limit:
            self._dropped_lossy += 1
            return False
        if len(q) >= self._max:
            if not self._block or not self._wait_for_room():
                self._dropped += 1
                return False
        q.append((topic, msg, log_time_ns, seq))
        return True

    def _reject(self, topic: str) -> None:
        if self._closed:
            raise LogError(f"write to {topic!r} after {self._paths[-1]} was closed")
        raise LogError(f"log topic {topic!r} is not registered: add it with "
                       "mrd.logschemas.register_topic(topic, schema_name, schema)")

    def _wait_for_room(self) -> bool:
        while len(self._q) >= self._max:
            if self._thread_error is not None or not self._thread.is_alive():
                return False
            time.sleep(self._poll_s / 5)
        return True

    # ---------------------------------------------------------------- control (not hot path)

    @property
    def path(self) -> Path:
        """The file that messages written now go to (the newest after rotate())."""
        return self._paths[-1]

    @property
    def paths(self) -> list[Path]:
        """Every file of this log, oldest first."""
        return list(self._paths)

    @property
    def dropped(self) -> int:
        """Messages dropped so far (queue full or writer failure)."""
        return self._dropped

    @property
    def failing(self) -> bool:
        """True while the writer cannot write (disk full, I/O error) and retries."""
        return self._thread_error is not None

    def stats(self) -> LogStats:
        """A snapshot of the counters (cheap; fine at 10 Hz for a status message)."""
        return LogStats(path=str(self._paths[-1]), files=[str(p) for p in self._paths],
                        written=self._written, dropped=self._dropped, bad=self._bad,
                        queued=len(self._q), error=self._thread_error, dropped_lossy=self._dropped_lossy,
                        failures=self._failures, resumed=self._resumed)

    def add_attachment(self, name: str, data: bytes | str, media_type: str = "application/octet-stream") -> None:
        """Attach `data` to the current file and to every file after a rotation (written by the thread)."""
        self._control("attach", self._attachment(name, data, media_type))

    def attach_file(self, path: str | os.PathLike, media_type: str | None = None) -> None:
        """Attach the file at `path` under its base name; LogError (one line) when it cannot be read."""
        self._control("attach", self._file_attachment(path, media_type))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Write a metadata record `name` (values become strings) into the current file."""
        self._control("metadata", (name, {str(k): str(v) for k, v in data.items()}))

    def rotate(self, new_name: str) -> Path:
        """Finish the current file and continue in `<folder>/<new_name>.mcap`; returns the new path.

        No message is lost: everything written before this call goes to the old file, everything
        after it to the new one (sequence numbers continue). The new file is opened here, so an
        unwritable folder raises LogError now and the old file keeps being written. The switch itself
        happens on the writer thread; this call does not wait for it. Not for the hot path (opens a
        file): from a SIGHUP handler set a flag and call rotate() from the loop's slack time.
        """
        if self._closed:
            raise LogError(f"rotate() after {self._paths[-1]} was closed")
        if self._fileobj:
            raise LogError(f"cannot rotate {self._paths[-1]}: the log writes to a file object it was given")
        path = self._path_for(new_name)
        if path in self._paths:
            raise LogError(f"cannot rotate {self._paths[-1]} to {path}: this log already wrote that file; "
                           "choose a new name")
        fh = self._open_file(path)
        self._paths.append(path)
        self._control("rotate", (path, fh))
        return path

    def close(self, timeout_s: float = 30.0) -> LogStats:
        """Drain the queue, write summary and footer, close the file; returns the final counters.

        Idempotent. Waits up to `timeout_s` for the writer thread; raises LogError when it does not
        finish in time (the file is then readable up to its last complete chunk).
        """
        if not self._closed:
            self._closed = True
            self._control("close", None)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise LogError(f"log writer for {self._paths[-1]} did not finish within {timeout_s} s "
                           f"({len(self._q)} messages still queued); the file is readable up to its last chunk")
        return self.stats()

    def discard(self) -> None:
        """Close and delete every file of this log (a start that failed before the run leaves nothing
        behind, so a retry with the same run id works)."""
        try:
            self.close()
        except LogError:
            pass
        for p in self._paths:
            try:
                p.unlink()
            except OSError:
                pass

    def __enter__(self) -> "McapLog":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _control(self, kind: str, payload: Any) -> None:
        # control items bypass the bound: they are rare and must never be dropped
        self._q.append((None, (kind, payload), 0, -1))

    # ---------------------------------------------------------------- files

    def _path_for(self, name: str) -> Path:
        name = str(name)
        if not name or "/" in name or name in (".", ".."):
            raise LogError(f"log name {name!r} must be a plain file name (no '/'), e.g. 'controller-run1'")
        if not name.endswith(MCAP_SUFFIX) and not self._fileobj:
            name += MCAP_SUFFIX
        return self._folder / name

    def _open_file(self, path: Path) -> IO[bytes]:
        folder = path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
            return open(path, "wb" if self._overwrite else "xb")
        except FileExistsError:
            raise LogError(f"log file {path} already exists: choose another name (e.g. with a run id) "
                           "or remove it") from None
        except OSError as e:
            raise LogError(f"cannot write logs in folder {folder}: {e.strerror or e}; make it a writable "
                           "directory or configure another log folder") from None

    def _start_file(self, fh: IO[bytes], path: Path, rotated_from: Path | None) -> Writer:
        if self._backend == "foxglove":
            from mrd.fgwriter import FoxgloveWriter, _NoFile

            fh.close()                                   # the Rust writer opens the (empty) file itself
            comp = {CompressionType.ZSTD: "zstd", CompressionType.LZ4: "lz4"}.get(self._compression, "none")
            w = FoxgloveWriter(path, self._chunk_size, comp)
            fh = self._fh = _NoFile()
        else:
            w = Writer(fh, chunk_size=self._chunk_size, compression=self._compression)
        w.start(profile=_PROFILE, library=f"mrd.mcaplog {_package_version('mr-damper-hil')}; "
                                          f"mcap {_package_version('mcap')}")
        meta = dict(self._run_meta)
        meta["file"] = path.name
        meta["file_index"] = str(len(self._paths) - 1)
        meta["file_start_ns"] = str(time.time_ns())
        if rotated_from is not None:
            meta["rotated_from"] = rotated_from.name
        w.add_metadata("mrd.run", meta)
        for name, data, media_type, t_ns in self._attachments:
            w.add_attachment(create_time=t_ns, log_time=t_ns, name=name, media_type=media_type, data=data)
        fh.flush()  # header, metadata and attachments are on disk before the first message
        self._channels = {}
        self._schemas = {}
        self._file_messages = 0
        self._chunk_pos = fh.tell()
        self._chunk_t = time.monotonic()
        self._pending = 0
        return w

    def _finish_file(self) -> None:
        w, fh = self._writer, self._fh
        w.add_metadata("mrd.log_close", {
            "messages_in_file": str(self._file_messages), "written_total": str(self._written),
            "dropped_total": str(self._dropped), "bad_total": str(self._bad),
            "end_ns": str(time.time_ns())})
        w.finish()
        fh.close()

    @staticmethod
    def _attachment(name: str, data: bytes | str, media_type: str) -> tuple[str, bytes, str, int]:
        if isinstance(data, str):
            data = data.encode()
        return (str(name), bytes(data), str(media_type), time.time_ns())

    def _file_attachment(self, path: str | os.PathLike, media_type: str | None = None) -> tuple[str, bytes, str, int]:
        p = Path(path)
        try:
            data = p.read_bytes()
        except OSError as e:
            raise LogError(f"cannot attach {p} to the log: {e.strerror or e}; check the path") from None
        if media_type is None:
            media_type = {".dbc": "text/x-dbc", ".json": "application/json", ".toml": "application/toml",
                          ".txt": "text/plain", ".yaml": "application/yaml"}.get(p.suffix.lower(),
                                                                                   "application/octet-stream")
        return self._attachment(p.name, data, media_type)

    @staticmethod
    def _base_metadata(scenario: str | None, run_id: str | None, extra: dict[str, Any] | None) -> dict[str, str]:
        now = time.time_ns()
        meta = {
            "start_time": datetime.fromtimestamp(now / 1e9, timezone.utc).isoformat(timespec="microseconds"),
            "start_time_ns": str(now),
            "host": socket.gethostname(),
            "pid": str(os.getpid()),
            "argv": " ".join(sys.argv),
            "python": platform.python_version(),
            "numpy": _package_version("numpy"),
            "python-can": _package_version("python-can"),
            "mcap": _package_version("mcap"),
            "mr-damper-hil": _package_version("mr-damper-hil"),
            "schema_version": str(logschemas.SCHEMA_VERSION),
            "scenario": scenario or "",
            "run_id": run_id or "",
        }
        for k, v in (extra or {}).items():
            meta[str(k)] = str(v)
        return meta

    # ---------------------------------------------------------------- writer thread

    def _run(self) -> None:
        q = self._q
        sleep = time.sleep
        while True:
            if not q:
                self._housekeeping()
                sleep(self._poll_s)
                continue
            for i in range(_BATCH):
                if not q:
                    break
                topic, payload, t_ns, seq = q.popleft()
                if topic is not None:
                    self._message(topic, payload, t_ns, seq)
                elif self._handle_control(*payload):
                    return
                if i % _SLICE == _SLICE - 1 and len(q) < self._max // 2:
                    # Really sleep (not sleep(0)) between short slices of work: a loop thread waking
                    # from its own sleep then finds the GIL free instead of waiting for the 5 ms switch
                    # interval. Skipped when the queue is half full, to catch up rather than drop.
                    sleep(_SLICE_SLEEP_S)
            self._housekeeping()

    def _message(self, topic: str, msg: Any, t_ns: int, seq: int) -> None:
        if self._thread_error is not None:
            self._dropped += 1
            return
        try:
            data = encode_message(msg)
        except (TypeError, ValueError):
            self._bad += 1
            return
        try:
            self._add(topic, data, t_ns, seq)
        except Exception as e:  # disk full, closed fd, ...: keep the thread alive, count the rest as drops
            self._fail(e)

    def _add(self, topic: str, data: bytes, t_ns: int, seq: int) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._register(topic)
        self._writer.add_message(channel_id=ch, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        self._written += 1
        self._file_messages += 1
        self._pending += 1
        if t_ns > self._last_log_time:
            self._last_log_time = t_ns

    def _register(self, topic: str) -> int:
        schema_name, schema = self._registry[topic]
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding=_SCHEMA_ENCODING,
                data=json.dumps(schema, separators=(",", ":")).encode())
            self._schemas[schema_name] = sid
        ch = self._writer.register_channel(topic=topic, message_encoding=_MESSAGE_ENCODING, schema_id=sid,
                                           metadata={"schema_version": str(logschemas.SCHEMA_VERSION)})
        self._channels[topic] = ch
        return ch

    def _event(self, level: str, kind: str, code: str, message: str, counters: dict[str, Any]) -> None:
        t_ns = self._last_log_time or time.time_ns()
        ev = {"level": level, "kind": kind, "code": code, "message": message, "counters": counters}
        self._add(logschemas.TOPIC_EVENTS, encode_message(ev), t_ns, next(self._seq))

    def _housekeeping(self) -> None:
        """After a batch or when idle: hand finished chunks to the OS, close stale chunks, report drops;
        after a failure, retry in a new file every retry_interval_s."""
        if self._thread_error is not None:
            if not self._closed and time.monotonic() >= self._next_retry:
                self._try_resume()
            return
        try:
            now = time.monotonic()
            if self._dropped > self._dropped_reported and now - self._last_drop_event >= self._drop_event_interval_s:
                new = self._dropped - self._dropped_reported
                self._dropped_reported = self._dropped
                self._last_drop_event = now
                self._event("warning", "log_drop", "LOG_QUEUE_FULL",
                            f"log queue full: dropped {new} messages (total {self._dropped})",
                            {"dropped_new": new, "dropped_total": self._dropped, "queue_size": self._max})
            pos = self._fh.tell()
            if pos != self._chunk_pos:  # the mcap writer finished a chunk (size reached)
                self._fh.flush()
                self._chunk_pos = self._fh.tell()
                self._chunk_t = now
                self._pending = 1  # messages after the chunk boundary may be open; a spare flush is free
            elif self._pending and now - self._chunk_t >= self._flush_interval_s:
                self._writer.flush()  # finishes the open chunk and flushes the stream
                self._chunk_pos = self._fh.tell()
                self._chunk_t = now
                self._pending = 0
        except Exception as e:
            self._fail(e)

    def _handle_control(self, kind: str, payload: Any) -> bool:
        """Run one control item on the writer thread; True when the thread must end."""
        try:
            if kind == "close":
                if self._thread_error is None:
                    self._housekeeping()
                    self._event("info", "log_close", "LOG_CLOSE",
                                f"log closed: {self._written + 1} written, {self._dropped} dropped",
                                {"written_total": self._written + 1, "dropped_total": self._dropped,
                                 "bad_total": self._bad})
                    self._finish_file()
                return True
            if self._thread_error is not None:
                if kind == "rotate":          # a rotation while failing is a retry into that file
                    self._try_resume(*payload)
                return False
            if kind == "attach":
                self._attachments.append(payload)
                name, data, media_type, t_ns = payload
                self._writer.add_attachment(create_time=t_ns, log_time=t_ns, name=name,
                                            media_type=media_type, data=data)
                self._fh.flush()
                self._chunk_pos = self._fh.tell()
            elif kind == "metadata":
                self._writer.add_metadata(*payload)
                self._fh.flush()
                self._chunk_pos = self._fh.tell()
            elif kind == "rotate":
                new_path, new_fh = payload
                old_path = self._paths[self._paths.index(new_path) - 1]
                self._event("info", "rotation", "LOG_ROTATE", f"log continues in {new_path.name}",
                            {"messages_in_file": self._file_messages + 1})
                self._finish_file()
                self._fh = new_fh
                self._writer = self._start_file(new_fh, new_path, rotated_from=old_path)
                self._event("info", "rotation", "LOG_ROTATE", f"log continued from {old_path.name}",
                            {"written_total": self._written})
        except Exception as e:
            self._fail(e)
            return kind == "close"
        return False

    def _fail(self, e: BaseException) -> None:
        if self._thread_error is None:
            self._thread_error = f"log writer for {self._paths[-1]} failed: {type(e).__name__}: {e}"
            self._failures += 1
            self._next_retry = time.monotonic() + self._retry_interval_s
            print(self._thread_error + f"; messages are dropped and counted, retrying every "
                  f"{self._retry_interval_s:g} s", file=sys.stderr)
            try:
                self._fh.close()
            except Exception:
                pass

    @staticmethod
    def _discard_file(fh: IO[bytes] | None, path: Path) -> None:
        try:
            if fh is not None:
                fh.close()
        except Exception:
            pass
        try:
            path.unlink()
        except OSError:
            pass

    def _try_resume(self, path: Path | None = None, fh: IO[bytes] | None = None) -> bool:
        """Writer thread, while failing: continue in a new file; True when logging works again."""
        self._next_retry = time.monotonic() + self._retry_interval_s
        if path is None:
            first = self._paths[0]
            path = first if not first.exists() else self._path_for(f"{first.stem}-resumed-{self._failures:03d}")
            if path.exists() or (path in self._paths and path != first):
                path = self._path_for(f"{first.stem}-resumed-{self._failures:03d}-{int(time.time())}")
            try:
                fh = self._open_file(path)
            except LogError:
                return False
            if path not in self._paths:
                self._paths.append(path)
        prev = self._paths[-2] if len(self._paths) > 1 else None
        try:
            writer = self._start_file(fh, path, rotated_from=prev)
        except OSError:
            self._discard_file(fh, path)
            return False
        lost = self._dropped - self._dropped_reported
        self._fh, self._writer = fh, writer
        self._thread_error = None
        self._resumed += 1
        self._dropped_reported = self._dropped
        _log.warning("log writing resumed in %s (%d messages lost while failing)", path, lost)
        try:
            self._event("warning", "log_resumed", "LOG_RESUMED",
                        f"log resumed in {path.name} after a write failure; {lost} messages were lost",
                        {"dropped_new": lost, "dropped_total": self._dropped, "failures": self._failures})
        except Exception as e:  # noqa: BLE001
            self._fail(e)
            return False
        return True


class LogRotator:
    """Runs `McapLog.rotate()` on a thread of its own, so that opening the new file stays off the loop.

    rotate() opens the new file on the calling thread (mkdir + open: 0.1-0.25 ms measured here, more
    on a slow disk), which would delay the sample that arrives meanwhile. `request()` is one
    SimpleQueue put (about a microsecond). The boundary between the two files is wherever the writer
    queue sees the rotation item: no message is lost and MCAP sequence numbers continue. `stop()`
    waits for a pending rotation, so call it before closing the log.
    """

    def __init__(self, sink) -> None:
        self.sink = sink
        self.open_us: list[float] = []           # time rotate() took for each rotation
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="mrd-log-rotate", daemon=True)
        self._thread.start()

    def request(self, name: str) -> None:
        self._q.put(name)

    def stop(self, timeout_s: float = 10.0) -> None:
        self._q.put(None)
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            name = self._q.get()
            if name is None:
                return
            t0 = time.perf_counter_ns()
            try:
                path = self.sink.rotate(name)
            except Exception as e:  # noqa: BLE001 - a failed rotation keeps the old file going
                _log.warning("log rotation failed, still writing %s: %s", self.sink.path, e)
                continue
            us = (time.perf_counter_ns() - t0) / 1e3
            self.open_us.append(us)
            _log.info("log rotated to %s (new file opened in %.0f us, off the control loop)", path, us)


# --------------------------------------------------------------------------------------------------
# reading

@dataclass
class LogReadReport:
    """What a read of one file found; filled in as the iteration proceeds, final once it ends."""
    path: str = ""
    messages: int = 0              # messages yielded (after the topic filter)
    messages_in_file: int = 0      # messages readable in the file, any topic
    complete: bool = False         # the footer was reached: the file was closed properly
    truncated: bool = False        # the file ends early (killed writer, cut copy) or is damaged there
    error: str | None = None       # what stopped the read of a truncated file
    bad_json: int = 0              # messages whose payload was not valid JSON (skipped)
    statistics_message_count: int | None = None  # the writer's own count, from a complete file
    topics: dict[str, int] = field(default_factory=dict)  # readable messages per topic
    damaged: bool = False          # some records failed their CRC or could not be parsed and were skipped
    damaged_chunks: int = 0        # chunks skipped (bad CRC, bad compression, bad records)
    skipped_messages: int = 0      # messages inside skipped chunks, where they could still be counted
    skipped_bytes: int = 0         # bytes skipped while resynchronising after a damaged record length
    damage: list[str] = field(default_factory=list)   # what was skipped, where (first 20)

    def note_damage(self, why: str) -> None:
        self.damaged = True
        if len(self.damage) < 20:
            self.damage.append(why)

    def damage_text(self) -> str:
        """One line: what was skipped, for the tools' warnings."""
        more = f" (+{len(self.damage) - 3} more)" if len(self.damage) > 3 else ""
        return (f"{self.damaged_chunks} damaged chunk(s) skipped ({self.skipped_messages} messages in them), "
                f"{self.skipped_bytes} bytes skipped to resynchronise: " + "; ".join(self.damage[:3]) + more)


class LogMessage(tuple):
    """(topic, log_time_ns, data, sequence, schema_name): one decoded message."""
    __slots__ = ()

    def __new__(cls, topic: str, log_time_ns: int, data: dict, sequence: int, schema_name: str):
        return tuple.__new__(cls, (topic, log_time_ns, data, sequence, schema_name))

    topic = property(lambda s: s[0])
    log_time_ns = property(lambda s: s[1])
    data = property(lambda s: s[2])
    sequence = property(lambda s: s[3])
    schema_name = property(lambda s: s[4])


@dataclass
class LogAttachment:
    name: str
    media_type: str
    data: bytes
    log_time_ns: int


def _truncation_errors() -> tuple[type[BaseException], ...]:
    errs: list[type[BaseException]] = [struct.error, McapError, EOFError, ValueError, UnicodeDecodeError,
                                       KeyError, IndexError, MemoryError]
    try:
        import zstandard
        errs.append(zstandard.ZstdError)
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401  lz4 raises RuntimeError on a cut frame
        errs.append(RuntimeError)
    except ImportError:
        pass
    return tuple(errs)


_TRUNCATION_ERRORS = _truncation_errors()


def _is_file(src: Any) -> bool:
    return hasattr(src, "read") and not isinstance(src, (str, os.PathLike))


def _source_name(src: Any) -> str:
    return str(getattr(src, "name", "<file object>")) if _is_file(src) else str(src)


def _open_checked(src: Any) -> IO[bytes]:
    """Open `src` (a path, or a binary file object: rewound when seekable) after checking the MCAP magic.

    LogError (one line) otherwise. A file object is returned as it is (positioned after the magic) and
    left open on error; the caller closes only what this opened.
    """
    p = _source_name(src)
    if _is_file(src):
        f = src
        if getattr(f, "closed", False):
            raise LogError(f"cannot read log {p}: the file object is closed")
        if f.seekable():
            f.seek(0)
    else:
        import stat

        try:
            st = os.stat(src)
            if stat.S_ISDIR(st.st_mode):
                raise LogError(f"{p} is a folder, not an MCAP log; pass a .mcap file")
            if not stat.S_ISREG(st.st_mode):
                raise LogError(f"{p} is not a regular file (a device, FIFO or socket); pass a .mcap log")
            f = open(src, "rb")
        except OSError as e:
            raise LogError(f"cannot read log {p}: {e.strerror or e}") from None
    try:
        head = f.read(8)
    except OSError as e:
        if not _is_file(src):
            f.close()
        raise LogError(f"cannot read log {p}: {e.strerror or e}") from None
    if isinstance(head, str):
        raise LogError(f"cannot read log {p}: the file object is in text mode; open it with 'rb'")
    if head != b"\x89MCAP0\r\n":
        if not _is_file(src):
            f.close()
        if len(head) < 8:
            raise LogError(f"{p} is not an MCAP file ({len(head)} bytes, too short for the magic); "
                           "was the writer killed before it started?")
        raise LogError(f"{p} is not an MCAP file (bad magic {head!r}); pass a .mcap log")
    return f


_MAGIC = b"\x89MCAP0\r\n"
_REC_HEAD = struct.Struct("<BQ")            # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")       # start, end, uncompressed size, uncompressed crc, compression len
_MSG_HEAD = struct.Struct("<HIQQ")          # channel id, sequence, log time, publish time
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_ATTACHMENT, _OP_STATISTICS, _OP_METADATA, _OP_DATA_END = 0x07, 0x09, 0x0B, 0x0C, 0x0F
_RECORD_LIMIT = 1 << 30                     # a damaged length field must not make us allocate gigabytes


def _parse(cls: Any, body: bytes) -> Any:
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    return cls.read(ReadDataStream(BytesIO(body)))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise McapError(f"unsupported chunk compression {compression!r}")


def _chunk_data(body: bytes) -> tuple[bytes, str | None]:
    """(uncompressed records, None) of one Chunk record body, or (what could be decompressed, why the
    CRC check failed). Raises for a chunk that cannot even be decompressed."""
    import zlib

    _, _, size, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
    if size > _RECORD_LIMIT or clen > 64:
        raise McapError(f"chunk header is damaged (size {size}, compression name of {clen} bytes)")
    compression = body[32:32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    data = _decompress(compression, body[40 + clen:40 + clen + rlen], size)
    if crc and zlib.crc32(data) != crc:
        return data, f"chunk CRC mismatch (expected {crc:#010x}, got {zlib.crc32(data):#010x})"
    return data, None


def _count_messages(data: bytes) -> int:
    """Message records in (possibly damaged) chunk records, counted as far as they parse."""
    pos, n, count = 0, len(data), 0
    try:
        while pos + 9 <= n:
            op, ln = _REC_HEAD.unpack_from(data, pos)
            pos += 9 + ln
            if pos > n:
                break
            count += op == _OP_MESSAGE
    except struct.error:
        pass
    return count


def _chunk_records(body: bytes) -> Iterator[Any]:
    """The Schema, Channel and Message records of one Chunk record body (CRC checked)."""
    data, bad = _chunk_data(body)
    if bad:
        raise McapError(bad)
    return _records_of(data)


def _records_of(data: bytes) -> Iterator[Any]:
    head, msg_head = _REC_HEAD.unpack_from, _MSG_HEAD.unpack_from
    pos, n = 0, len(data)
    while pos < n:
        op, ln = head(data, pos)
        pos += 9
        if op == _OP_MESSAGE:
            ch, seq, lt, pt = msg_head(data, pos)
            yield Message(channel_id=ch, sequence=seq, log_time=lt, publish_time=pt, data=data[pos + 22:pos + ln])
        elif op == _OP_CHANNEL:
            yield _parse(Channel, data[pos:pos + ln])
        elif op == _OP_SCHEMA:
            yield _parse(Schema, data[pos:pos + ln])
        pos += ln
    if pos != n:
        raise McapError("chunk records overrun the chunk")


def _resync(f: IO[bytes], start: int, size: int, report: LogReadReport) -> int | None:
    """After a record whose length field is damaged: the offset of the next chunk record at or after
    `start` that decompresses and passes its CRC, or None when there is none. Reads the file from
    `start` in blocks; only runs on damage."""
    block = 1 << 20
    pos = start
    while pos < size:
        f.seek(pos)
        buf = f.read(block + 9)
        i = buf.find(bytes((_OP_CHUNK,)))
        while i != -1 and i + 9 <= len(buf):
            (ln,) = struct.unpack_from("<Q", buf, i + 1)
            at = pos + i
            if 40 <= ln <= size - at - 9:
                f.seek(at + 9)
                body = f.read(ln)
                try:
                    _, bad = _chunk_data(body)
                except _TRUNCATION_ERRORS:
                    bad = "bad"
                if not bad:
                    report.skipped_bytes += at - start
                    f.seek(at)
                    return at
            i = buf.find(bytes((_OP_CHUNK,)), i + 1)
        pos += block
    report.skipped_bytes += size - start
    return None


def _summary_channels(f: IO[bytes], size: int) -> tuple[list[Any], bool]:
    """(Schema and Channel records of the summary section, whether the file ends with a footer) of a
    closed file, so that messages whose channel was defined in a damaged chunk still get their topic,
    and a record running past the footer is known to be damage, not a cut. ([], False) when absent."""
    try:
        if size < 8 + 9 + 20 + 8:
            return [], False
        f.seek(size - 8 - 20 - 9)
        tail = f.read(9 + 20 + 8)
        op, ln = _REC_HEAD.unpack_from(tail, 0)
        if op != _OP_FOOTER or ln != 20 or tail[-8:] != _MAGIC:
            return [], False
        summary_start, _, _ = struct.unpack_from("<QQI", tail, 9)
        if not 8 < summary_start < size:
            return [], True
        f.seek(summary_start)
        data = f.read(min(size - summary_start, _RECORD_LIMIT))
        out, pos = [], 0
        while pos + 9 <= len(data):
            op, ln = _REC_HEAD.unpack_from(data, pos)
            body = data[pos + 9:pos + 9 + ln]
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                out.append(_parse(_PARSED[op], body))
            elif op == _OP_FOOTER:
                break
            pos += 9 + ln
        return out, True
    except _TRUNCATION_ERRORS:
        return [], False
    finally:
        f.seek(8)


def _records(path: str | os.PathLike | IO[bytes], report: LogReadReport) -> Iterator[Any]:
    """Yield the MCAP records of `path` in file order; stop quietly at a cut end, skip damage.

    `path` may be an open binary file object (rewound when seekable; left open): every reader here
    takes one, like python-can's readers.

    Chunk contents come out as their Schema, Channel and Message records; message indexes and other
    summary-only records are skipped. LogError (one line) when the file is missing, empty or not
    MCAP. Sets report.complete when the footer (and trailing magic) is reached, report.truncated and
    report.error when the file ends early. CRCs are checked: a chunk that fails its CRC, its
    decompression or its parse is skipped and counted (report.damaged, damaged_chunks, skipped_messages,
    damage), and the read goes on with the next record; a record whose length field is damaged makes the
    reader resynchronise on the next chunk that passes its CRC (report.skipped_bytes). The Schema and
    Channel records of a closed file's summary are yielded first, so a damaged chunk does not take the
    topics of later messages with it.
    A small struct-based parser rather than mcap's StreamReader, which costs ~40 us per message
    record in pure Python (replay reads ~5 records per controller step).
    """
    import zlib
    import contextlib

    report.path = _source_name(path)
    f = _open_checked(path)

    def cut(why: str) -> None:
        report.truncated, report.error = True, why

    with (contextlib.nullcontext(f) if _is_file(path) else f):
        try:
            size = f.seek(0, 2) if f.seekable() else None
            f.seek(8)
        except (OSError, ValueError):
            size = None
        summary, footer_ok = _summary_channels(f, size) if size is not None else ([], False)
        yield from summary
        read = f.read
        crc = zlib.crc32(_MAGIC)
        crc_valid = True
        data_section = True
        offset = 8
        while True:
            head = read(9)
            if len(head) < 9:
                cut(f"file ends at byte {offset + len(head)} without a footer (writer killed or file cut)")
                return
            op, length = _REC_HEAD.unpack(head)
            if length > _RECORD_LIMIT or (op not in _KNOWN_OPS and data_section) or \
                    (footer_ok and offset + 9 + length > size - 8):
                # a damaged length or opcode: find the next intact chunk
                report.note_damage(f"record at byte {offset}: damaged header (opcode {op:#04x}, length {length})")
                nxt = _resync(f, offset + 1, size, report) if size is not None else None
                crc_valid = False
                if nxt is None:
                    cut(f"no intact record after the damage at byte {offset}")
                    return
                offset = nxt
                continue
            body = read(length)
            if len(body) < length:
                cut(f"record at byte {offset} is cut ({len(body)} of {length} bytes; writer killed or file cut)")
                return
            try:
                if op == _OP_DATA_END:
                    (want,) = struct.unpack_from("<I", body, 0)
                    if want and want != crc and crc_valid and not report.damaged:
                        report.note_damage(f"data section CRC mismatch (expected {want:#010x}, got {crc:#010x})")
                    data_section = False
                elif data_section:
                    crc = zlib.crc32(body, zlib.crc32(head, crc))
                if op == _OP_CHUNK:
                    try:
                        data, bad = _chunk_data(body)
                    except _TRUNCATION_ERRORS as e:
                        data, bad = b"", f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                    if bad is None:
                        try:
                            recs = list(_records_of(data))
                        except _TRUNCATION_ERRORS as e:
                            bad = f"records do not parse ({type(e).__name__})"
                    if bad is not None:
                        report.damaged_chunks += 1
                        report.skipped_messages += _count_messages(data)
                        report.note_damage(f"chunk at byte {offset} skipped: {bad}")
                        recs = ()
                elif op == _OP_MESSAGE:
                    ch, seq, lt, pt = _MSG_HEAD.unpack_from(body, 0)
                    recs = [Message(channel_id=ch, sequence=seq, log_time=lt, publish_time=pt, data=body[22:])]
                elif op in _PARSED:
                    recs = [_parse(_PARSED[op], body)]
                else:
                    recs = ()
            except _TRUNCATION_ERRORS as e:
                report.note_damage(f"record at byte {offset} (opcode {op:#04x}) skipped: "
                                   + (f"{type(e).__name__}: {e}" if str(e) else type(e).__name__))
                recs = ()
            yield from recs
            offset += 9 + length
            if op == _OP_FOOTER:
                tail = read(8)
                if tail != _MAGIC:
                    cut(f"trailing magic after the footer is damaged ({tail!r})")
                    return
                report.complete = True
                return


_KNOWN_OPS = frozenset(range(0x01, 0x10))


_PARSED = {_OP_FOOTER: Footer, _OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_ATTACHMENT: Attachment,
           _OP_STATISTICS: Statistics, _OP_METADATA: Metadata}


def iter_messages(path: str | os.PathLike | IO[bytes], topics: Iterable[str] | None = None, *,
                  report: LogReadReport | None = None, order: str = "file",
                  reorder_window_ns: int = 1_000_000_000,
                  on_record: Callable[[Any], None] | None = None) -> Iterator[LogMessage]:
    """Yield the decoded messages of `path` (see `iter_log`) as `LogMessage` tuples, with sequence.

    on_record: called with every mcap `Attachment` and `Metadata` record met on the way, in file order
    (this writer puts attachments before the first message), so one pass reads both.
    """
    if order not in ("file", "log_time"):
        raise LogError(f"iter_log order {order!r} must be 'file' or 'log_time'")
    rep = report if report is not None else LogReadReport()
    wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
    f = _open_checked(path)  # a missing or non-MCAP file fails here, not at the first next()
    if not _is_file(path):
        f.close()
    gen = _decoded(path, wanted, rep, on_record)
    if order == "log_time":
        gen = _reordered(gen, reorder_window_ns)
    return gen


def _decoded(path: str | os.PathLike | IO[bytes], wanted: set[str] | None, rep: LogReadReport,
             side: Callable[[Any], None] | None = None) -> Iterator[LogMessage]:
    """Decode the messages of `path`; `side` receives every Attachment and Metadata record."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    loads = orjson.loads           # ~2 us per message against ~12 us for the standard library
    for rec in _records(path, rep):
        if isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue  # a channel record lost with a damaged chunk
            topic, schema_name = ch
            rep.messages_in_file += 1
            rep.topics[topic] = rep.topics.get(topic, 0) + 1
            if wanted is not None and topic not in wanted:
                continue
            try:
                data = loads(rec.data)
            except ValueError:   # orjson.JSONDecodeError is a ValueError
                rep.bad_json += 1
                continue
            rep.messages += 1
            yield LogMessage(topic, rec.log_time, data, rec.sequence, schema_name)
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Statistics):
            rep.statistics_message_count = rec.message_count
        elif side is not None and isinstance(rec, (Attachment, Metadata)):
            side(rec)


def _reordered(gen: Iterator[LogMessage], window_ns: int) -> Iterator[LogMessage]:
    """Sort by log time with a bounded window: exact when no message is later than `window_ns` in file order."""
    heap: list[tuple[int, int, LogMessage]] = []
    newest = None
    for i, m in enumerate(gen):
        heapq.heappush(heap, (m[1], i, m))
        newest = m[1] if newest is None or m[1] > newest else newest
        while heap and heap[0][0] < newest - window_ns:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def iter_log(path: str | os.PathLike | IO[bytes], topics: Iterable[str] | None = None, *,
             report: LogReadReport | None = None, order: str = "file",
             reorder_window_ns: int = 1_000_000_000) -> Iterator[tuple[str, int, dict]]:
    """Yield `(topic, log_time_ns, message_dict)` for every readable message of `path`.

    Works on complete files, files still being written and truncated files (a killed writer): it
    streams the file and stops quietly at the first incomplete or damaged record, so it yields
    every message of every complete chunk. Pass a `LogReadReport` as `report` to learn afterwards
    whether the file was complete, truncated (and why) and how many messages were readable.
    topics: only these topics (None: all). order: "file" (as written) or "log_time" (sorted within
    `reorder_window_ns`, exact for any file whose log times are never out of order by more).
    Raises LogError (one line) for a missing, empty or non-MCAP file, at the call (not at first next()).
    """
    msgs = iter_messages(path, topics, report=report, order=order, reorder_window_ns=reorder_window_ns)
    return ((m[0], m[1], m[2]) for m in msgs)


@dataclass
class LogReadResult:
    """Everything readable in one file (see `read_log`)."""
    messages: list[LogMessage]
    attachments: list[LogAttachment]
    metadata: dict[str, dict[str, str]]
    report: LogReadReport


def read_log(path: str | os.PathLike | IO[bytes], topics: Iterable[str] | None = None) -> LogReadResult:
    """Read a whole file (messages in file order, attachments, metadata) in one pass; tolerant of cuts.

    For large files prefer `iter_log`, which does not hold every message in memory.
    """
    rep = LogReadReport()
    wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
    atts: list[LogAttachment] = []
    meta: dict[str, dict[str, str]] = {}
    msgs: list[LogMessage] = []

    def side(rec: Any) -> None:
        if isinstance(rec, Attachment):
            atts.append(LogAttachment(rec.name, rec.media_type, bytes(rec.data), rec.log_time))
        elif isinstance(rec, Metadata):
            meta[rec.name] = dict(rec.metadata)

    msgs.extend(_decoded(path, wanted, rep, side))
    return LogReadResult(msgs, atts, meta, rep)


def read_attachments(path: str | os.PathLike | IO[bytes], report: LogReadReport | None = None) -> list[LogAttachment]:
    """Every readable attachment of `path` (the DBC, config.json, ...), in file order; tolerant of cuts."""
    rep = report if report is not None else LogReadReport()
    return [LogAttachment(r.name, r.media_type, bytes(r.data), r.log_time)
            for r in _records(path, rep) if isinstance(r, Attachment)]


def read_metadata(path: str | os.PathLike | IO[bytes], report: LogReadReport | None = None) -> dict[str, dict[str, str]]:
    """Metadata records of `path` by name (e.g. "mrd.run", "mrd.log_close"); tolerant of cuts.

    A name that occurs twice keeps its last record.
    """
    rep = report if report is not None else LogReadReport()
    return {r.name: dict(r.metadata) for r in _records(path, rep) if isinstance(r, Metadata)}
