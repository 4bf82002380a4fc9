"""Bus specs, opening each form (or the promised error), ENOBUFS-safe sending, own-frame filtering,
and two processes over udp_multicast inside a private network namespace the test creates."""
from __future__ import annotations

import errno
import socket

import can
import pytest

from mrd.netns import DEFAULT_MCAST_GROUP_V4, in_private_netns, netns_argv
from mrd.wire.bus import BusOpenError, BusSpec, BusSpecError, open_bus, parse_bus_spec
from mrd.wire.traffic import OwnFrameFilter, TxStats, send_frame
from mrd.wire.codec import Codec
from mrd.wire.frames import Sample

from _netns import run_in_netns  # tests/ is on sys.path (rootdir-relative, no package)


@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    """Isolate from the user's python-can configuration and $MRD_BUS."""
    for var in ("MRD_BUS", "CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.chdir(tmp_path)


@pytest.mark.parametrize("spec,iface,channel,opts", [
    ("socketcan:vcan0", "socketcan", "vcan0", {}),
    ("socketcan:can1,fd=true,bitrate=1000000", "socketcan", "can1", {"fd": True, "bitrate": 1000000}),
    ("udp_multicast:239.74.163.2,hop_limit=1", "udp_multicast", "239.74.163.2", {"hop_limit": 1}),
    ("udp_multicast", "udp_multicast", DEFAULT_MCAST_GROUP_V4, {"hop_limit": 1}),
    ("virtual:rig", "virtual", "rig", {}),
    ("pcan:PCAN_USBBUS1,bitrate=500000", "pcan", "PCAN_USBBUS1", {"bitrate": 500000}),
])
def test_parse_forms(spec, iface, channel, opts):
    bs = parse_bus_spec(spec)
    assert (bs.interface, bs.channel, bs.options) == (iface, channel, opts)
    assert parse_bus_spec(str(bs)) == bs   # str() is a spec again


@pytest.mark.parametrize("spec,match", [
    ("nosuch:x", "unknown bus interface 'nosuch'; use one of"),
    ("udp_multicast:10.1.2.3", "not a multicast group"),
    ("udp_multicast:rig", "not an IP address"),
    ("socketcan:vcan0,bitrate", "not KEY=VALUE"),
    (":vcan0", "no interface"),
])
def test_parse_errors_are_one_line(spec, match):
    with pytest.raises(BusSpecError, match=match) as e:
        parse_bus_spec(spec)
    assert "\n" not in str(e.value)


def test_no_spec_uses_env_then_python_can_config_then_default(no_can_config, monkeypatch):
    assert parse_bus_spec(None) == BusSpec("socketcan", "vcan0", {}, "default")
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "fromenv")
    bs = parse_bus_spec(None)
    assert (bs.interface, bs.channel, bs.source) == ("virtual", "fromenv", "can-config")
    monkeypatch.setenv("MRD_BUS", "virtual:mrdbus")
    assert parse_bus_spec("").channel == "mrdbus"


def test_virtual_round_trip_with_codec():
    codec = Codec()
    a, b = open_bus("virtual:test_bus_rt"), open_bus("virtual:test_bus_rt")
    try:
        stats = TxStats()
        for fid, data in codec.encode_sample(Sample(2, 0.01, 0.1, 100.0, 0.02, 0.2, 1.0)):
            assert send_frame(a, fid, data, stats)
        asm = codec.sample_assembler()
        results = [asm.feed_message(b.recv(1.0)) for _ in range(2)]
        assert results[0] is None and results[1].counter == 2 and stats.sent == 2
    finally:
        a.shutdown(), b.shutdown()


def test_socketcan_on_this_kernel_fails_with_the_promised_message():
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        have_can = True
    except (OSError, AttributeError):
        have_can = False
    if have_can and "vcan0" in [n for _, n in socket.if_nameindex()]:
        pytest.skip("this kernel has CAN and vcan0: the error path cannot be provoked")
    with pytest.raises(BusOpenError) as e:
        open_bus("socketcan:vcan0")
    msg = str(e.value)
    if have_can:
        assert "modprobe vcan" in msg and "ip link add dev vcan0 type vcan" in msg
    else:
        assert "no CAN support" in msg and "udp_multicast" in msg and "mrd.netns" in msg


@pytest.mark.parametrize("code,expect", [
    (errno.EAFNOSUPPORT, "no CAN support"),
    (errno.ENODEV, "sudo ip link add dev vcan0 type vcan"),
    (errno.ENETDOWN, "ip link set up vcan0"),
    (errno.EPERM, "CAP_NET_RAW"),
])
def test_socketcan_error_messages(monkeypatch, code, expect):
    def fake_bus(**kw):
        raise OSError(code, "fake")
    monkeypatch.setattr(can, "Bus", fake_bus)
    with pytest.raises(BusOpenError, match=expect):
        open_bus("socketcan:vcan0")


def test_udp_multicast_refused_outside_private_namespace():
    if in_private_netns():
        pytest.skip("already inside a private namespace")
    with pytest.raises(BusOpenError, match="mrd.netns"):
        open_bus("udp_multicast")


class FlakyBus:
    """send() raises like python-can's SocketCAN on a full TX queue, `fails` times."""

    def __init__(self, fails: int, error=None):
        self.fails, self.sent, self.error = fails, [], error

    def send(self, msg, timeout=None):
        if self.fails:
            self.fails -= 1
            raise self.error or can.CanOperationError("Failed to transmit: No buffer space available",
                                                      errno.ENOBUFS)
        self.sent.append(msg)


def test_send_frame_retries_enobufs_then_sends():
    stats, b = TxStats(), FlakyBus(2)
    assert send_frame(b, 0x110, bytes(8), stats, backoff_s=0)
    assert (stats.sent, stats.enobufs, stats.retries, stats.dropped) == (1, 2, 2, 0)
    assert b.sent[0].arbitration_id == 0x110 and not b.sent[0].is_extended_id


def test_send_frame_gives_up_without_raising():
    stats = TxStats()
    assert not send_frame(FlakyBus(100), 0x110, bytes(8), stats, max_retries=3, backoff_s=0)
    assert (stats.sent, stats.enobufs, stats.retries, stats.dropped) == (0, 4, 3, 1)
    other = FlakyBus(1, can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN))
    assert not send_frame(other, 0x110, bytes(8), stats, backoff_s=0)
    assert stats.errors == 1 and "Network is down" in stats.last_error


def test_own_frame_filter():
    f = OwnFrameFilter({0x110, 0x200})
    mine = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    theirs = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    ext = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True)
    assert [f.keep(m) for m in (mine, theirs, ext)] == [False, True, True] and f.dropped == 1


def test_netns_argv_shape():
    argv = netns_argv(["python", "-c", "pass"])
    assert argv[0] == "unshare" and "224.0.0.0/4" in argv[argv.index("-c") + 1]
    assert argv[-3:] == ["python", "-c", "pass"]
    with pytest.raises(ValueError):
        netns_argv([])


@pytest.mark.netns
def test_udp_multicast_two_processes_in_private_namespace(tmp_path):
    """Plant-like child sends 30 samples; the parent assembles them and answers each with a command;
    both ignore their own echoed frames. Runs only inside a namespace this test creates."""
    result = run_in_netns('''
        import json, subprocess, sys, textwrap
        from mrd.netns import in_private_netns
        from mrd.wire.bus import open_bus
        from mrd.wire.traffic import send_frame, recv_foreign, OwnFrameFilter, TxStats
        from mrd.wire.codec import Codec
        from mrd.wire.frames import Sample, Command
        assert in_private_netns()
        N = 30
        child = textwrap.dedent("""
            import json, sys
            from mrd.wire.bus import open_bus
            from mrd.wire.traffic import send_frame, recv_foreign, OwnFrameFilter, TxStats
            from mrd.wire.codec import Codec
            from mrd.wire.frames import Sample, Command
            c = Codec(); bus = open_bus("udp_multicast"); st = TxStats()
            own = OwnFrameFilter([c.DAMPER_SENSORS_ID, c.BODY_SENSORS_ID])
            dec = c.command_decoder(); echoes = []
            print("ready", flush=True); sys.stdin.readline()
            for k in range(%d):
                for fid, d in c.encode_sample(Sample(k %% 16, 0.001 * k, 0.0, 10.0 * k, 0.0, 0.0, 1.0)):
                    send_frame(bus, fid, d, st)
                m = recv_foreign(bus, own, 5.0)
                r = dec.feed_message(m) if m is not None else None
                echoes.append(r.echo_counter if isinstance(r, Command) else None)
            print(json.dumps({"echoes": echoes, "own_dropped": own.dropped, "sent": st.sent}))
            bus.shutdown()
        """ % N)
        p = subprocess.Popen([sys.executable, "-c", child], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        c = Codec(); bus = open_bus("udp_multicast"); st = TxStats()
        own = OwnFrameFilter([c.CURRENT_COMMAND_ID, c.CONTROLLER_STATUS_ID])
        asm = c.sample_assembler()
        assert p.stdout.readline().strip() == "ready"
        p.stdin.write("go\\n"); p.stdin.flush()
        forces = []
        while len(forces) < N:
            m = recv_foreign(bus, own, 5.0)
            if m is None:
                break
            s = asm.feed_message(m)
            if isinstance(s, Sample):
                forces.append(s.f_d_n)
                send_frame(bus, *c.encode_command(0.5, c.Mode.PASSIVE, s.counter), st)
        out = json.loads(p.stdout.readline())
        p.wait(10)
        bus.shutdown()
        print(json.dumps({"forces": forces, "rejected": asm.stats.rejected, "own_dropped": own.dropped,
                          **{"child_" + k: v for k, v in out.items()}}))
    ''', tmp_path)
    assert result["forces"] == [10.0 * k for k in range(30)]
    assert result["rejected"] == 0
    assert result["child_echoes"] == [k % 16 for k in range(30)]
    # multicast echoes every frame to its sender (the last echo may arrive after the loop ended)
    assert result["own_dropped"] >= 29 and result["child_own_dropped"] >= 59


def test_own_frame_filter_tells_own_echoes_from_a_foreign_sender_over_long_periodic_runs():
    """Commands repeat their bytes every 16 frames (alive and echo counters); an echo must still be
    recognised after any number of sends (a FIFO of 1024 once forgot one, as 16 divides 1024)."""
    import can as _can
    from mrd.wire.traffic import OwnFrameFilter
    f = OwnFrameFilter((0x110,), memory=1024)
    for i in range(20000):
        data = bytes([i % 16, 0, 0, 0, 0, 0, i % 16, 0])
        f.note_sent(0x110, data)
        assert not f.keep(_can.Message(arbitration_id=0x110, data=data, is_extended_id=False))
    assert f.foreign == 0
    assert not f.keep(_can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False))
    assert f.foreign == 1 and f.first_foreign == [(0x110, "00" * 8)]
