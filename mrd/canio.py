"""MCAP as a python-can log format, and the can.Message <-> `can.frame` dict mapping.

Registered through the `can.io.message_reader` / `can.io.message_writer` entry points (key `.mcap`,
see pyproject.toml), so `can.Logger("x.mcap")`, `can.LogReader("x.mcap")`, `python -m can.logger -f
x.mcap` and `python -m can.player x.mcap` work on this project's logs.

- `MCAPWriter` writes each received frame to `/can/rx` and each frame with `is_rx=False` to `/can/tx`
  (schema `can.frame`), log time = the frame's timestamp (host time now when it has none).
- `MCAPReader` yields the `/can/rx` and `/can/tx` frames of any MCAP written by `mrd.mcaplog`, in log
  time order, and stops quietly at the end of a truncated file (a warning names the cut).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

import can
from can.io.generic import MessageReader, SizedMessageWriter

from . import logschemas
from .mcaplog import LogError, LogReadReport, McapLog, iter_messages

__all__ = ["frame_to_dict", "dict_to_frame", "MCAPWriter", "MCAPReader", "CAN_TOPICS"]

log = logging.getLogger("mrd.canio")

CAN_TOPICS = (logschemas.TOPIC_CAN_RX, logschemas.TOPIC_CAN_TX)


def frame_to_dict(msg: can.Message) -> dict[str, Any]:
    """The `can.frame` dict of a python-can Message (data as lower-case hex).

    Optional flags (is_remote, is_error, is_fd, bitrate_switch) appear only when set, and `channel`
    only when the message has one, so a classical frame stays small.
    """
    d: dict[str, Any] = {
        "timestamp_s": float(msg.timestamp or 0.0),
        "arbitration_id": msg.arbitration_id,
        "is_extended": msg.is_extended_id,
        "is_rx": msg.is_rx,
        "dlc": msg.dlc,
        "data": bytes(msg.data).hex() if msg.data else "",
    }
    if msg.channel is not None:
        d["channel"] = str(msg.channel)
    if msg.is_remote_frame:
        d["is_remote"] = True
    if msg.is_error_frame:
        d["is_error"] = True
    if msg.is_fd:
        d["is_fd"] = True
        if msg.bitrate_switch:
            d["bitrate_switch"] = True
    return d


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
            check=False,
        )
    except KeyError as e:
        raise ValueError(f"can.frame message lacks field {e.args[0]!r}: {d!r:.120}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"malformed can.frame message ({e}): {d!r:.120}") from None


class MCAPWriter(SizedMessageWriter):
    """python-can writer for `.mcap` files: a `McapLog` whose messages are the frames.

    Blocks (instead of dropping) when its queue is full, since a bus logger is not a real-time loop.
    kwargs: `append` must be False (MCAP files cannot be appended to); `rx_topic`/`tx_topic` override
    the topics; any other McapLog keyword (chunk_size, compression, flush_interval_s, ...) is passed on.
    """

    def __init__(self, file: Any, append: bool = False, rx_topic: str = logschemas.TOPIC_CAN_RX,
                 tx_topic: str = logschemas.TOPIC_CAN_TX, **kwargs: Any) -> None:
        if append:
            raise ValueError("MCAP logs cannot be appended to: write a new file (drop --append)")
        if not isinstance(file, (str, os.PathLike)):
            raise TypeError("MCAPWriter needs a file path, not an open file object")
        p = Path(file)
        for k in ("channel", "encoding"):  # python-can generic kwargs other formats use
            kwargs.pop(k, None)
        kwargs.setdefault("on_full", "block")
        kwargs.setdefault("overwrite", True)  # like every python-can writer
        self._rx, self._tx = rx_topic, tx_topic
        self.log = McapLog(p.parent, p.name, **kwargs)

    def on_message_received(self, msg: can.Message) -> None:
        t = msg.timestamp
        self.log.write(self._rx if msg.is_rx else self._tx, msg,
                       int(t * 1e9) if t else time.time_ns())

    def file_size(self) -> int:
        try:
            return self.log.path.stat().st_size
        except OSError:
            return 0

    def stop(self) -> None:
        self.log.close()


class MCAPReader(MessageReader):
    """python-can reader for `.mcap` files: the frames of `topics`, in log time order.

    Order is exact when no frame was logged more than `reorder_window_ns` after a later-stamped one.
    Tolerates truncated files (reads every complete chunk, then logs a warning). `report` holds the
    LogReadReport after iteration.
    """

    def __init__(self, file: Any, topics: Iterable[str] = CAN_TOPICS,
                 reorder_window_ns: int = 1_000_000_000, **kwargs: Any) -> None:
        if not isinstance(file, (str, os.PathLike)):
            raise TypeError("MCAPReader needs a file path, not an open file object")
        self.file = Path(file)
        self.topics = tuple(topics)
        self.reorder_window_ns = int(reorder_window_ns)
        self.report = LogReadReport()
        # fail now (one line) for a missing or non-MCAP file
        iter_messages(self.file, self.topics, report=LogReadReport()).close()

    def __iter__(self) -> Iterator[can.Message]:
        self.report = LogReadReport()
        for m in iter_messages(self.file, self.topics, report=self.report, order="log_time",
                               reorder_window_ns=self.reorder_window_ns):
            if m.schema_name != "can.frame":
                continue
            try:
                yield dict_to_frame(m.data)
            except ValueError as e:
                log.warning("%s: skipping a frame on %s: %s", self.file, m.topic, e)
        if self.report.truncated:
            log.warning("%s is truncated (%s); read %d frames up to the cut",
                        self.file, self.report.error, self.report.messages)

    def stop(self) -> None:
        pass


__all__ += ["LogError"]
