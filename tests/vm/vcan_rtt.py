"""Round trip of one python-can frame over a socketcan interface: median and p90 in microseconds.

``python tests/vm/vcan_rtt.py [CHANNEL] [N]``: a pinger sends ID 0x700, an echo process answers each
frame with ID 0x701 and the same payload; the time is taken from just before send() to the echo's
recv(). Measured twice: echo in a thread of the same process, and echo in a second process (the
daemons' case). Unpaced ping-pong, a figure for orientation, not a timing test.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import sys
import threading
import time

import can

PING, PONG, STOP = 0x700, 0x701, 0x702


def echo(channel: str, ready) -> None:
    """Answer every PING with a PONG carrying the same data, until STOP."""
    bus = can.Bus(interface="socketcan", channel=channel,
                  can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (PING, STOP)])
    try:
        ready.set()
        while True:
            msg = bus.recv(10.0)
            if msg is None or msg.arbitration_id == STOP:
                return
            if msg.arbitration_id == PING:
                bus.send(can.Message(arbitration_id=PONG, data=msg.data, is_extended_id=False))
    finally:
        bus.shutdown()


def ping(channel: str, n: int) -> list[float]:
    bus = can.Bus(interface="socketcan", channel=channel,
                  can_filters=[{"can_id": PONG, "can_mask": 0x7FF, "extended": False}])
    rtts = []
    try:
        for i in range(n):
            data = i.to_bytes(4, "little")
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=PING, data=data, is_extended_id=False))
            while True:
                msg = bus.recv(5.0)
                if msg is None:
                    raise RuntimeError(f"no echo for frame {i}")
                if bytes(msg.data) == data:
                    break
            rtts.append(time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=STOP, is_extended_id=False))
    finally:
        bus.shutdown()
    return rtts


def report(label: str, rtts: list[float]) -> None:
    rtts = sorted(rtts)
    print(f"vcan round trip, {label}: n={len(rtts)} median={statistics.median(rtts) * 1e6:.0f} us "
          f"p90={rtts[int(0.9 * len(rtts))] * 1e6:.0f} us")


def main() -> int:
    channel = sys.argv[1] if len(sys.argv) > 1 else "vcan0"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 500
    ready = threading.Event()
    t = threading.Thread(target=echo, args=(channel, ready))
    t.start()
    ready.wait(10)
    report("echo thread, same process", ping(channel, n))
    t.join(10)
    ready = mp.Event()
    p = mp.Process(target=echo, args=(channel, ready))
    p.start()
    ready.wait(30)
    report("echo in a second process", ping(channel, n))
    p.join(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
