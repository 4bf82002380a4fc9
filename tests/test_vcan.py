"""Behaviour of python-can's ``socketcan`` interface on a real kernel vcan device.

Guards what the daemons rely on and cannot be seen over ``udp_multicast``: kernel receive filters,
the errors a send/recv raises when the transmit queue overflows or the link goes down, and that a
``candump -L`` recording reads back through ``can.io.CanutilsLogReader``. No test here depends on
tight timing (inside the TCG VM Python runs ~14x slower); every wait is a bounded poll.

Needs a kernel with SocketCAN: on this workplace's hosts run ``tests/vm/run_vcan_suite.sh``, which
boots a VM (docs/vcan.md). Tests that change link state or the qdisc do so only on a private
interface they create (needs root); the rest use that interface too when they can, else ``vcan0``.
"""

from __future__ import annotations

import errno
import shutil
import socket
import subprocess
import threading
import time

import can
import pytest

try:
    import _vcan
except ImportError:  # tests/ became a package
    from tests import _vcan

pytestmark = pytest.mark.vcan

_SOCKETCAN = _vcan.socketcan_reason()
if _SOCKETCAN:
    pytest.skip(f"vcan tests: {_SOCKETCAN}", allow_module_level=True)

WAIT_S = 5.0  # upper bound for any single expected frame; generous for the TCG VM


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def admin():
    reason = _vcan.admin_reason()
    return reason  # None when we may create interfaces


@pytest.fixture(scope="module")
def channel(admin):
    """A vcan interface for tests that only send and receive: a private one if we may create it."""
    if admin is None:
        with _vcan.PrivateVcan() as dev:
            yield dev.name
        return
    reason = _vcan.vcan_reason(_vcan.DEFAULT_CHANNEL)
    if reason:
        pytest.skip(f"no private vcan ({admin}) and {reason}")
    yield _vcan.DEFAULT_CHANNEL


@pytest.fixture
def private_vcan(admin):
    """A fresh interface that the test may take down, re-qdisc or delete."""
    if admin is not None:
        pytest.skip(f"needs a private vcan interface: {admin}")
    with _vcan.PrivateVcan() as dev:
        yield dev


@pytest.fixture
def buses():
    """Factory ``buses(channel, **kw)`` for socketcan buses, all shut down at teardown."""
    opened: list[can.BusABC] = []

    def make(chan: str, **kw) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=chan, **kw)
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.shutdown()


def recv_id(bus: can.BusABC, arbitration_id: int, timeout_s: float = WAIT_S) -> can.Message | None:
    """First frame with this ID within timeout_s, ignoring others (a shared vcan0 may carry traffic)."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == arbitration_id:
            return msg
    return None


def std(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


# ----------------------------------------------------------------------------- send / receive


FRAMES = [
    can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDE0, data=b"\x01\x02\x03", is_extended_id=True),
    can.Message(arbitration_id=0x124, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x125, is_remote_frame=True, dlc=4, is_extended_id=False),
]


def test_two_buses_send_recv(channel, buses):
    """Frames sent on one socketcan bus arrive intact on another; the sender does not hear itself."""
    tx, rx = buses(channel), buses(channel)
    for frame in FRAMES:
        tx.send(frame)
    for frame in FRAMES:
        got = recv_id(rx, frame.arbitration_id)
        assert got is not None, f"0x{frame.arbitration_id:X} not received"
        assert got.equals(frame, timestamp_delta=None, check_channel=False, check_direction=False)
        assert got.channel == channel
        # is_rx is False: python-can derives it from MSG_DONTROUTE ("created on this host"), which is
        # set for every frame on vcan, so it cannot tell another process's frame from our own
        assert not got.is_rx
    # receive_own_messages defaults to False: the kernel loops the frame to other sockets only
    assert recv_id(tx, FRAMES[0].arbitration_id, timeout_s=0.2) is None


def test_receive_own_messages(channel, buses):
    """With receive_own_messages=True the sender gets its own frame back (is_rx False, as for all)."""
    tx = buses(channel, receive_own_messages=True)
    tx.send(std(0x321, b"own"))
    got = recv_id(tx, 0x321)
    assert got is not None and got.data == b"own"
    assert not got.is_rx


def test_can_fd_frame(channel, buses):
    """vcan's default MTU is CANFD_MTU (72): a 64-byte FD frame with BRS goes through."""
    tx, rx = buses(channel, fd=True), buses(channel, fd=True)
    frame = can.Message(arbitration_id=0x130, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                        is_extended_id=False)
    tx.send(frame)
    got = recv_id(rx, 0x130)
    assert got is not None and got.is_fd and got.bitrate_switch and got.data == frame.data


# ----------------------------------------------------------------------------- kernel filters


WANTED, OTHER = 0x123, 0x124


def leaked_ids(channel: str, buses, can_filters) -> set[int]:
    """Send OTHER then WANTED; return the IDs other than WANTED that reached user space.

    Reads via ``_recv_internal`` so python-can's software filter (which it skips once the kernel
    filter is installed) cannot hide a frame the kernel let through.
    """
    tx, unfiltered = buses(channel), buses(channel)
    filtered = buses(channel, can_filters=can_filters)
    tx.send(std(OTHER, b"x"))
    tx.send(std(WANTED, b"y"))
    # both frames really were on the bus
    assert recv_id(unfiltered, OTHER) is not None and recv_id(unfiltered, WANTED) is not None
    seen: set[int] = set()
    deadline = time.monotonic() + WAIT_S
    while WANTED not in seen and time.monotonic() < deadline:
        msg, kernel_filtered = filtered._recv_internal(0.1)
        if msg is not None:
            assert kernel_filtered, "python-can says the filter is not applied in the kernel"
            seen.add(msg.arbitration_id)
    assert WANTED in seen, "the wanted frame did not pass the filter"
    # OTHER was sent first, so anything leaking has arrived by now; read whatever is left
    while (msg := filtered._recv_internal(0.2)[0]) is not None:
        seen.add(msg.arbitration_id)
    return seen - {WANTED}


def test_kernel_filter_drops_other_ids(channel, buses):
    """A can_filters entry for one standard ID lets that ID through and nothing else."""
    assert leaked_ids(channel, buses, [{"can_id": WANTED, "can_mask": 0x7FF, "extended": False}]) == set()


def test_kernel_filter_negative_control(channel, buses):
    """Control: with a too-wide mask the same check does see the other ID, so it can fail."""
    assert OTHER in leaked_ids(channel, buses, [{"can_id": WANTED, "can_mask": 0x7F0, "extended": False}])


def test_kernel_filter_extended_flag(channel, buses):
    """'extended': False matches only the 11-bit frame, not the 29-bit frame with the same number."""
    tx = buses(channel)
    rx = buses(channel, can_filters=[{"can_id": WANTED, "can_mask": 0x7FF, "extended": False}])
    tx.send(can.Message(arbitration_id=WANTED, data=b"e", is_extended_id=True))
    tx.send(std(WANTED, b"s"))
    got = recv_id(rx, WANTED)
    assert got is not None and not got.is_extended_id and got.data == b"s"
    assert rx.recv(0.2) is None


# ----------------------------------------------------------------------------- queue overflow


def _qdisc(dev: _vcan.PrivateVcan, kind: str, *args: str) -> None:
    try:
        dev.tc("qdisc", "add", "dev", dev.name, "root", kind, *args)
    except RuntimeError as exc:
        pytest.skip(f"cannot install a {kind} qdisc (sch_{kind} module?): {exc}")


def test_enobufs_when_tx_queue_full(private_vcan, buses):
    """A full transmit queue gives CanOperationError(error_code=ENOBUFS) from send().

    vcan itself never queues (qdisc noqueue; txqueuelen or a tiny SO_SNDBUF alone never give
    ENOBUFS), so a netem qdisc holding one frame stands in for a controller whose queue is full:
    the next frame is dropped at enqueue and the kernel returns ENOBUFS, as on a real bus-off/no-ACK
    interface. The bus stays usable once the queue drains.
    """
    _qdisc(private_vcan, "netem", "delay", "1s", "limit", "1")
    tx, rx = buses(private_vcan.name), buses(private_vcan.name)
    tx.send(std(0x200, b"1"))  # held by the qdisc for 1 s
    with pytest.raises(can.CanOperationError) as info:
        tx.send(std(0x201, b"2"))
    assert info.value.error_code == errno.ENOBUFS
    assert isinstance(info.value.__cause__, OSError) and info.value.__cause__.errno == errno.ENOBUFS
    assert "No buffer space available" in str(info.value)
    private_vcan.tc("qdisc", "del", "dev", private_vcan.name, "root")
    tx.send(std(0x202, b"3"))
    assert recv_id(rx, 0x202) is not None


def test_send_buffer_full_is_timeout_not_errno(private_vcan, buses):
    """When the socket's send buffer is full, send() raises CanOperationError('Transmit buffer full').

    error_code is None (python-can's own timeout, not a kernel errno). Without a timeout argument
    send() only polls, so it fails at once rather than blocking the control loop.
    """
    # tbf keeps queued frames charged to the socket (netem with a delay orphans them, so the
    # buffer would never fill): 16-byte frames at 1 kbit/s drain at ~8 frames/s
    _qdisc(private_vcan, "tbf", "rate", "1kbit", "burst", "16", "limit", "100000")
    tx = buses(private_vcan.name)
    tx.socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 0)  # kernel rounds up to its minimum
    with pytest.raises(can.CanOperationError) as info:
        for i in range(1000):
            tx.send(std(0x210, bytes([i & 0xFF])))
    assert i > 0, "the first frame should fit"
    assert info.value.error_code is None
    assert "Transmit buffer full" in str(info.value)
    started = time.monotonic()
    with pytest.raises(can.CanOperationError):
        tx.send(std(0x211), timeout=0.05)
    assert time.monotonic() - started < 1.5  # waited about the timeout, not for the queue


# ----------------------------------------------------------------------------- link down / gone


def test_link_down_then_up(private_vcan, buses):
    """Link down: send raises ENETDOWN (100); each bound socket's next recv raises ENETDOWN once.

    After ``ip link set up`` the same bus objects work again: no reopen needed. A bus opened while
    the link is down opens fine, but its first recv raises ENETDOWN (the kernel flags the socket at
    bind time), even when the link is up again by then.
    """
    tx, rx = buses(private_vcan.name), buses(private_vcan.name)
    private_vcan.set_up(False)
    with pytest.raises(can.CanOperationError) as info:
        tx.send(std(0x300))
    assert info.value.error_code == errno.ENETDOWN
    assert str(info.value).startswith("Failed to transmit: Network is down")
    with pytest.raises(can.CanOperationError) as info:
        rx.recv(WAIT_S)
    assert info.value.error_code == errno.ENETDOWN
    assert str(info.value).startswith("Error receiving: Network is down")
    assert rx.recv(0.1) is None  # the socket error is reported once, then recv just times out
    opened_while_down = buses(private_vcan.name)  # binding to a down interface is allowed
    private_vcan.set_up(True)
    tx.send(std(0x301, b"up"))
    assert recv_id(rx, 0x301) is not None
    with pytest.raises(can.CanOperationError) as info:
        opened_while_down.recv(WAIT_S)
    assert info.value.error_code == errno.ENETDOWN
    tx.send(std(0x302, b"up"))
    assert recv_id(opened_while_down, 0x302) is not None


def test_link_down_wakes_blocked_recv(private_vcan, buses):
    """A recv() blocked in select() is woken by the link going down and raises ENETDOWN."""
    rx = buses(private_vcan.name)
    outcome: dict = {}

    def reader():
        try:
            outcome["msg"] = rx.recv(3 * WAIT_S)
        except can.CanOperationError as exc:
            outcome["error"] = exc

    t = threading.Thread(target=reader)
    t.start()
    time.sleep(0.3)
    private_vcan.set_up(False)
    t.join(4 * WAIT_S)
    assert not t.is_alive()
    assert "error" in outcome, f"recv returned {outcome.get('msg')!r} instead of raising"
    assert outcome["error"].error_code == errno.ENETDOWN


def test_link_deleted_needs_reopen(private_vcan, buses):
    """Interface deleted: send raises ENXIO (6), recv raises ENODEV (19) once; opening raises OSError.

    Re-creating an interface of the same name does not revive old buses (they are bound to the old
    ifindex, send keeps raising ENXIO): the daemon must shut the bus down and open it again.
    """
    name = private_vcan.name
    tx, rx = buses(name), buses(name)
    private_vcan.ip("link", "del", "dev", name)
    with pytest.raises(can.CanOperationError) as info:
        tx.send(std(0x310))
    assert info.value.error_code == errno.ENXIO
    with pytest.raises(can.CanOperationError) as info:
        rx.recv(WAIT_S)
    assert info.value.error_code == errno.ENODEV
    with pytest.raises(OSError) as opening:  # plain OSError from bind(), not a CanError
        buses(name)
    assert opening.value.errno == errno.ENODEV
    assert not isinstance(opening.value, can.CanError)
    private_vcan.ip("link", "add", "dev", name, "type", "vcan")
    private_vcan.set_up(True)
    with pytest.raises(can.CanOperationError) as info:
        tx.send(std(0x311))
    assert info.value.error_code == errno.ENXIO
    fresh_tx, fresh_rx = buses(name), buses(name)
    fresh_tx.send(std(0x312))
    assert recv_id(fresh_rx, 0x312) is not None


# ----------------------------------------------------------------------------- candump


SYNC_ID, END_ID = 0x7F0, 0x7F1


def _wait_for_line(path, needle: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if needle in path.read_text():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(shutil.which("candump") is None, reason="candump not found (Debian package can-utils)")
def test_candump_log_reads_back(channel, buses, tmp_path):
    """``candump -L`` records the frames we send; CanutilsLogReader parses them back identical."""
    log = tmp_path / "candump.log"
    tx = buses(channel)
    with open(log, "w") as out:
        proc = subprocess.Popen(["candump", "-L", channel], stdout=out, stderr=subprocess.PIPE)
    try:
        # candump has no readiness signal: send a sync frame until it shows up in the log
        deadline = time.monotonic() + 20.0
        while not _wait_for_line(log, f"{SYNC_ID:03X}#", 0.3):
            assert proc.poll() is None, f"candump exited: {proc.stderr.read().decode()}"
            assert time.monotonic() < deadline, "candump never recorded the sync frame"
            tx.send(std(SYNC_ID))
        sent = [f for f in FRAMES if not f.is_remote_frame] + [
            can.Message(arbitration_id=0x7E0 + i, data=bytes([i] * (i % 9)), is_extended_id=False)
            for i in range(10)]
        t_first = time.time()
        for frame in sent:
            tx.send(frame)
        tx.send(std(END_ID))
        assert _wait_for_line(log, f"{END_ID:03X}#", 20.0), "candump did not record the end marker"
    finally:
        proc.terminate()
        proc.wait(10)
    with can.io.CanutilsLogReader(str(log)) as reader:
        recorded = list(reader)
    ids = [m.arbitration_id for m in recorded]
    first = max(i for i, a in enumerate(ids) if a == SYNC_ID) + 1  # after the last sync frame
    body = [m for m in recorded[first:ids.index(END_ID, first)]
            if m.arbitration_id not in (SYNC_ID,)]
    if channel != _vcan.DEFAULT_CHANNEL:
        assert len(body) == len(sent)
    wanted = {m.arbitration_id for m in sent}
    body = [m for m in body if m.arbitration_id in wanted]  # a shared vcan0 may carry other traffic
    assert [m.arbitration_id for m in body] == [m.arbitration_id for m in sent]
    for got, frame in zip(body, sent):
        assert got.is_extended_id == frame.is_extended_id
        assert bytes(got.data) == bytes(frame.data)
        assert got.channel == channel
        assert t_first - 5.0 < got.timestamp < time.time() + 5.0  # candump stamps wall-clock time
    stamps = [m.timestamp for m in body]
    assert stamps == sorted(stamps)


# ----------------------------------------------------------------------------- project wiring


def _traffic_module():
    return pytest.importorskip("mrd.wire.traffic", reason="mrd.wire.traffic not importable yet")


def _bus_module():
    return pytest.importorskip("mrd.wire.bus", reason="mrd.wire.bus not importable yet")


def test_open_bus_on_vcan(channel):
    """mrd.wire.bus.open_bus('socketcan:<if>') gives a working bus; send_frame counts the frame."""
    wire = _bus_module()
    traffic = _traffic_module()
    tx, rx = wire.open_bus(f"socketcan:{channel}"), wire.open_bus(f"socketcan:{channel}")
    try:
        stats = traffic.TxStats()
        assert traffic.send_frame(tx, 0x140, b"\x01\x02", stats)
        assert stats.sent == 1 and stats.dropped == 0
        got = recv_id(rx, 0x140)
        assert got is not None and bytes(got.data) == b"\x01\x02"
    finally:
        tx.shutdown()
        rx.shutdown()


def test_open_bus_missing_interface_message():
    """On a real SocketCAN kernel a missing interface gives BusOpenError naming the vcan commands."""
    wire = _bus_module()
    with pytest.raises(wire.BusOpenError) as info:
        wire.open_bus("socketcan:mrdtnone0")
    assert "ip link add dev mrdtnone0 type vcan" in str(info.value)


def test_send_frame_drops_on_real_enobufs(private_vcan):
    """send_frame turns the kernel's ENOBUFS into a counted drop, never an exception."""
    wire = _bus_module()
    traffic = _traffic_module()
    _qdisc(private_vcan, "netem", "delay", "1s", "limit", "1")
    bus = wire.open_bus(f"socketcan:{private_vcan.name}")
    try:
        stats = traffic.TxStats()
        assert traffic.send_frame(bus, 0x150, b"1", stats)
        assert not traffic.send_frame(bus, 0x151, b"2", stats, max_retries=2, backoff_s=1e-4)
        assert stats.enobufs == 3 and stats.retries == 2 and stats.dropped == 1
    finally:
        bus.shutdown()


def test_send_frame_on_link_down(private_vcan):
    """With the link down send_frame drops the frame and records 'Network is down'."""
    wire = _bus_module()
    traffic = _traffic_module()
    bus = wire.open_bus(f"socketcan:{private_vcan.name}")
    try:
        private_vcan.set_up(False)
        stats = traffic.TxStats()
        assert not traffic.send_frame(bus, 0x160, b"", stats)
        assert stats.errors == 1 and "Network is down" in stats.last_error
    finally:
        bus.shutdown()


def test_open_bus_on_down_interface_opens(private_vcan):
    """Opening a down interface succeeds (bind is allowed); the first recv raises ENETDOWN."""
    wire = _bus_module()
    private_vcan.set_up(False)
    bus = wire.open_bus(f"socketcan:{private_vcan.name}")
    try:
        with pytest.raises(can.CanOperationError) as info:
            bus.recv(WAIT_S)
        assert info.value.error_code == errno.ENETDOWN
    finally:
        bus.shutdown()
