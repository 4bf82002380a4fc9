"""MCAP as a python-can log format, and the can.Message <-> `can.frame` dict mapping.

Registered through the `can.io.message_reader` / `can.io.message_writer` entry points (key `.mcap`,
see pyproject.toml), so `can.Logger("x.mcap")`, `can.LogReader("x.mcap")`, `python -m can.logger -f
x.mcap` and `python -m can.player x.mcap` work on this project's logs.

- `MCAPWriter` writes each received frame to `/can/rx` and each frame with `is_rx=False` to `/can/tx`
  (schema `can.frame`), log time = the frame's timestamp (clamped at 0).
- `MCAPReader` yields the `/can/rx` and `/can/tx` frames of any MCAP written by `mrd.log.writer`, in log
  time order, and stops quietly at the end of a truncated file (a warning names the cut).

Both follow python-can's file conventions, checked by python-can's own `ReaderWriterTest`
(tests/test_canio_conformance.py): they take a path (written exactly as given) or an open binary
file object, expose it as `.file`, and close it in `stop()`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Iterable, Iterator

import can
from can.io.generic import MessageReader, SizedMessageWriter

from mrd import logschemas
from mrd.logschemas import frame_to_dict
from mrd.log.format import LogError
from mrd.log.reader import LogReadReport, iter_messages
from mrd.log.records import open_checked
from mrd.log.writer import McapLog

__all__ = ["frame_to_dict", "dict_to_frame", "MCAPWriter", "MCAPReader", "CAN_TOPICS"]

log = logging.getLogger("mrd.canio")

CAN_TOPICS = (logschemas.TOPIC_CAN_RX, logschemas.TOPIC_CAN_TX)


def dict_to_frame(d: dict[str, Any]) -> can.Message:
    """The python-can Message of a `can.frame` dict (inverse of frame_to_dict).

    Raises ValueError (one line) naming the missing or malformed field.
    """
    try:
        data = bytes.fromhex(d["data"])
        return can.Message(
            timestamp=float(d["timestamp_s"]),
            arbitration_id=int(d["arbitration_id"]),
            is_extended_id=bool(d["is_extended"]),
            is_rx=bool(d.get("is_rx", True)),
            dlc=int(d["dlc"]),
            data=data,
            channel=d.get("channel"),
            is_remote_frame=bool(d.get("is_remote", False)),
            is_error_frame=bool(d.get("is_error", False)),
            is_fd=bool(d.get("is_fd", False)),
            bitrate_switch=bool(d.get("bitrate_switch", False)),
            error_state_indicator=bool(d.get("error_state_indicator", False)),
            check=False,
        )
    except KeyError as e:
        raise ValueError(f"can.frame message lacks field {e.args[0]!r}: {d!r:.120}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"malformed can.frame message ({e}): {d!r:.120}") from None


class MCAPWriter(SizedMessageWriter):
    """python-can writer for `.mcap` files: a `McapLog` whose messages are the frames.

    `file`: a path, written exactly as given (overwritten, like every python-can writer; `overwrite=False`
    refuses an existing file), or a file object opened in binary mode ("wb"). `.file` is the open file;
    `stop()` finishes the MCAP and closes it.
    Blocks (instead of dropping) when its queue is full, since a bus logger is not a real-time loop.
    kwargs: `append` must be False (MCAP files cannot be appended to); `rx_topic`/`tx_topic` override
    the topics; any other McapLog keyword (chunk_size, compression, flush_interval_s, ...) is passed on.
    """

    def __init__(self, file: Any, append: bool = False, rx_topic: str = logschemas.TOPIC_CAN_RX,
                 tx_topic: str = logschemas.TOPIC_CAN_TX, **kwargs: Any) -> None:
        if append:
            raise ValueError("MCAP logs cannot be appended to: write a new file (drop --append)")
        for k in ("channel", "encoding"):  # python-can generic kwargs other formats use
            kwargs.pop(k, None)
        kwargs.setdefault("on_full", "block")
        overwrite = kwargs.pop("overwrite", True)
        if isinstance(file, (str, os.PathLike)):
            p = Path(file)
            try:
                fh = open(p, "wb" if overwrite else "xb")
            except FileExistsError:
                raise LogError(f"{p} already exists: choose another name or remove it") from None
            except OSError as e:
                raise LogError(f"cannot write {p}: {e.strerror or e}; choose a writable path") from None
        elif hasattr(file, "write"):
            fh = file
            p = Path(str(getattr(file, "name", "") or "stream.mcap"))
        else:
            raise TypeError(f"MCAPWriter needs a path or a binary file object, not {type(file).__name__}")
        self._rx, self._tx = rx_topic, tx_topic
        self.file = fh
        try:
            self.log = McapLog(p.parent, p.name, fileobj=fh, **kwargs)
        except BaseException:
            if fh is not file:
                fh.close()
            raise

    def on_message_received(self, msg: can.Message) -> None:
        t = msg.timestamp
        self.log.write(self._rx if msg.is_rx else self._tx, msg, max(0, round(t * 1e9)))

    def file_size(self) -> int:
        try:
            return self.log.path.stat().st_size
        except OSError:
            return 0

    def stop(self) -> None:
        self.log.close()


class MCAPReader(MessageReader):
    """python-can reader for `.mcap` files: the frames of `topics`, in log time order.

    `file`: a path or a binary file object ("rb"); `.file` is the open file, closed by `stop()`.
    Order is exact when no frame was logged more than `reorder_window_ns` after a later-stamped one.
    Tolerates truncated files (reads every complete chunk, then logs a warning). `report` holds the
    LogReadReport after iteration.
    """

    def __init__(self, file: Any, topics: Iterable[str] = CAN_TOPICS,
                 reorder_window_ns: int = 1_000_000_000, **kwargs: Any) -> None:
        self.topics = tuple(topics)
        self.reorder_window_ns = int(reorder_window_ns)
        self.report = LogReadReport()
        if isinstance(file, (str, os.PathLike)):
            self.name = str(file)
            self.file = open_checked(Path(file))  # fails now (one line) for a missing or non-MCAP file
        elif hasattr(file, "read"):
            self.name = str(getattr(file, "name", "<file object>"))
            self.file = open_checked(file)
        else:
            raise TypeError(f"MCAPReader needs a path or a binary file object, not {type(file).__name__}")

    def __iter__(self) -> Iterator[can.Message]:
        self.report = LogReadReport()
        for m in iter_messages(self.file, self.topics, report=self.report, order="log_time",
                               reorder_window_ns=self.reorder_window_ns):
            if m.schema_name != "can.frame":
                continue
            try:
                yield dict_to_frame(m.data)
            except ValueError as e:
                log.warning("%s: skipping a frame on %s: %s", self.name, m.topic, e)
        if self.report.truncated:
            log.warning("%s is truncated (%s); read %d frames up to the cut",
                        self.name, self.report.error, self.report.messages)

    def stop(self) -> None:
        self.file.close()


__all__ += ["LogError"]
