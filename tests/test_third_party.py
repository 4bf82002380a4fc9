"""The logs, exports and live view read by the tools HIL engineers use, through those tools' own clients
(issue 27), not the project's readers:

- Foxglove's published WebSocket client (`@foxglove/ws-protocol`'s FoxgloveClient over `ws`, node)
  against both daemons' live views during a lockstep bump: the channels and their schemas, a message
  count per channel that holds live.rate_hz by the documented rule, each message equal to the log
  record with the same log time, clients connecting and going away all the while (the run's commands
  still equal `mrd-sim --quantize`), and a client that offers only the legacy subprotocol refused with
  one log line, not one per try;
- Foxglove's MCAP readers (`@mcap/core`'s indexed and stream readers, `@mcap/support`'s decompression,
  node) over a controller log of every backend and record kind, rotated: CRCs, the statistics against
  the messages read, every message valid against its schema (ajv), the sequence numbers as
  docs/daemon.md says for each backend;
- the shipped Foxglove layout: every path it plots resolves in a compact log, a full log and live;
- `/plant/truth` on the time line of the plant's own frames (the `mcap` package's reader);
- asammdf and python-can's readers on the exports: frames in bus-time order in every format, MDF4 value
  tables and monotonic time in every group, ASC dated by the recording, absolute times within 1 us.

The node clients are pinned in tests/js/package.json and package-lock.json (`npm ci` there; .ci/run does
it). Without node or the installed packages these tests skip and say so; with MRD_REQUIRE_NODE=1 (CI) they
fail instead.
"""
from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from mrd import live, logschemas

ROOT = Path(__file__).resolve().parents[1]
JS = ROOT / "tests" / "js"
sys.path.insert(0, str(ROOT / "tests"))

BACKENDS = ("mcap", "foxglove", "shm", "shm-foxglove")
RECORDS = ("compact", "full")
RUN_S = 0.4
ROTATE_AFTER = 900          # controller log writes before the rotation (about 40% of the run)


def node() -> str:
    """The node binary, with tests/js's packages installed; skip (fail under MRD_REQUIRE_NODE) otherwise."""
    exe = shutil.which("node")
    why = None
    if exe is None:
        why = "node is not installed (Debian: apt install nodejs npm; then npm ci in tests/js)"
    elif not (JS / "node_modules" / "@mcap" / "core").is_dir() or not (JS / "node_modules" / "ws").is_dir():
        why = "tests/js/node_modules is missing: run `npm ci` in tests/js"
    if why is not None:
        if os.environ.get("MRD_REQUIRE_NODE"):
            pytest.fail(f"{why} (MRD_REQUIRE_NODE is set: CI must run the third-party clients)")
        pytest.skip(why)
    return exe


def mcap_check(paths: list[Path]) -> dict:
    p = subprocess.run([node(), str(JS / "mcap_check.js"), *map(str, paths)], capture_output=True, text=True,
                       timeout=300, cwd=JS)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


# ------------------------------------------------------------------------------------------------ logs

class _RotateAfter:
    """A controller log sink that rotates itself (as SIGHUP does) after `n` writes."""

    def __init__(self, sink, n: int) -> None:
        self.sink, self.left = sink, n

    def write(self, topic, msg, log_time_ns=None, lossy=False):
        self.left -= 1
        if self.left == 0:
            self.sink.rotate("controller-001")
        return self.sink.write(topic, msg, log_time_ns, lossy)

    def __getattr__(self, name):
        return getattr(self.sink, name)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """{(backend, record): [controller.mcap, controller-001.mcap]} of lockstep bumps, and the plant log of
    the default (shm-foxglove, compact) run under the key "plant"."""
    import importlib.util

    from mrd.log.shmlog import ShmLog
    from mrd.log.writer import McapLog

    spec = importlib.util.spec_from_file_location("golden_regenerate", ROOT / "tests" / "golden" / "regenerate.py")
    regen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(regen)
    out: dict = {}
    for backend in BACKENDS:
        for record in RECORDS:
            def sink(folder, config, attach_files, metadata, backend=backend):
                if backend.startswith("shm"):
                    s = ShmLog(folder, "controller", backend=backend, config=config, metadata=metadata,
                               attach_files=attach_files)
                else:
                    s = McapLog(folder, "controller", backend=backend, config=config, attach_files=attach_files,
                                on_full="block", metadata=metadata)
                return _RotateAfter(s, ROTATE_AFTER)

            folder = tmp_path_factory.mktemp(f"{backend}-{record}")
            default = (backend, record) == ("shm-foxglove", "compact")
            _, plant, _ = regen.lockstep_run(folder, RUN_S, plant_log=default, controller_sink=sink,
                                             controller_overrides=[f"log.record={record}"])
            out[(backend, record)] = [folder / "controller.mcap", folder / "controller-001.mcap"]
            if default:
                out["plant"] = plant
    return out


def test_mcap_readers_accept_every_backend_record_kind_and_rotation(logs):
    files = [p for k, ps in logs.items() if k != "plant" for p in ps] + [logs["plant"]]
    res = mcap_check(files)
    for path in files:
        for kind in ("indexed", "stream"):
            r = res[str(path)][kind]
            assert "error" not in r, (path, kind, r.get("error"))
            assert r["invalid"] == 0 and r["messages"] > 0, (path, kind, r["errors"])
            st = r["statistics"]
            assert st is not None and st["message_count"] == r["messages"], (path, kind, st, r["messages"])
        ix, sm = res[str(path)]["indexed"], res[str(path)]["stream"]
        assert ix["summary_crc_checked"] and ix["chunk_indexes"] > 0, path
        assert {t: v["count"] for t, v in ix["topics"].items()} == {t: v["count"] for t, v in sm["topics"].items()}
        per_channel = {ix["channels"][cid]: n for cid, n in ix["statistics"]["channel_message_counts"].items()}
        assert per_channel == {t: v["count"] for t, v in ix["topics"].items()}, path
        assert sm["done"], path      # the stream reader reached a valid footer
    for (backend, record), (first, second) in ((k, v) for k, v in logs.items() if k != "plant"):
        topics = set(res[str(first)]["indexed"]["topics"]) | set(res[str(second)]["indexed"]["topics"])
        per_step = {"/controller/step_compact"} if record == "compact" else {"/controller/step", "/controller/sample"}
        assert per_step | {"/controller/view", "/can/rx", "/can/tx", "/events"} <= topics, (backend, record, topics)


def _documented_sequences() -> dict[str, str]:
    """The sequence rule docs/daemon.md states for each log.backend (its table under "MCAP sequence")."""
    text = (ROOT / "docs" / "daemon.md").read_text()
    rules = {}
    for backend in BACKENDS:
        m = re.search(rf"^\| `{re.escape(backend)}`[^|]*\| ([^|]+) \|", text, re.M)
        assert m, f"docs/daemon.md does not say how log.backend={backend} numbers MCAP sequences"
        rules[backend] = m.group(1).strip()
    return rules


def test_sequence_numbers_across_rotation_are_as_documented_for_each_backend(logs):
    """docs/daemon.md says per backend what MCAP sequence numbers do across a rotation; @mcap/core reads
    the two files of each rotated log and finds exactly that."""
    rules = _documented_sequences()
    res = mcap_check([p for k, ps in logs.items() if k != "plant" for p in ps])
    for (backend, record), (first, second) in ((k, v) for k, v in logs.items() if k != "plant"):
        a, b = res[str(first)]["indexed"], res[str(second)]["indexed"]
        if "continue" in rules[backend]:
            # one log-wide counter that goes on in the second file: the two files hold every number from
            # the first to the last once, no repeat (a restart would repeat) and no gap (on_full=block: no
            # drop); the records of the switch itself (/events) are numbered as they were written
            both = sorted(a["seqs"] + b["seqs"])
            assert both == list(range(both[0], both[0] + len(both))), (backend, record, a["seq_max"], b["seq_min"])
            assert b["seq_max"] > a["seq_max"] and b["seq_min"] > a["seq_min"], (backend, record)
        else:
            assert "restart" in rules[backend] and "per channel" in rules[backend], rules[backend]
            for r in (a, b):
                for t, v in r["topics"].items():
                    assert v["seq_first"] == 1 and v["seq_last"] == v["count"], (backend, record, t, v)


def test_plant_truth_is_stamped_when_its_sample_was_sent(logs):
    """Each /plant/truth record has the log time of its sample's last frame (the /can/tx record before it):
    truth and the plant's own frames are one time line (issue 27: it carried the planned sample time)."""
    from mcap.reader import make_reader

    n = 0
    last_tx = None
    with open(logs["plant"], "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == "/can/tx":
                last_tx = message.log_time
            elif channel.topic == "/plant/truth":
                assert message.log_time == last_tx, (json.loads(message.data)["sample"], message.log_time, last_tx)
                n += 1
    assert n >= RUN_S * 1000


# ------------------------------------------------------------------------------------------------ layout

def _layout_paths() -> list[str]:
    def walk(node):
        if isinstance(node, dict):
            out = [node["value"]] if isinstance(node.get("value"), str) and node["value"].startswith("/") else []
            return out + [p for v in node.values() for p in walk(v)]
        if isinstance(node, list):
            return [p for v in node for p in walk(v)]
        return []
    return walk(json.loads((ROOT / "deploy" / "foxglove" / "mr-damper.json").read_text()))


def _resolve(path: str, messages: dict[str, list[dict]]):
    """The value `path` (Foxglove message path: topic.field[index]...) names in the first message of its
    topic that has it; raises AssertionError naming what is missing."""
    topic = max((t for t in messages if path.startswith(t + ".")), key=len, default=None)
    assert topic is not None, f"{path}: no such topic (there are {sorted(messages)})"
    parts = re.findall(r"\.([A-Za-z_]\w*)|\[(\d+)\]", path[len(topic):])
    for msg in messages[topic]:
        v = msg
        for name, index in parts:
            if name:
                v = v.get(name) if isinstance(v, dict) else None
            else:
                v = v[int(index)] if isinstance(v, list) and int(index) < len(v) else None
            if v is None:
                break
        if v is not None:
            return v
    raise AssertionError(f"{path}: no message of {topic} has it")


def _log_messages(paths) -> dict[str, list[dict]]:
    from mrd.log.reader import iter_messages

    out: dict[str, list[dict]] = {}
    for p in paths:
        for m in iter_messages(p, expand=False):
            lst = out.setdefault(m.topic, [])
            if len(lst) < 50:
                lst.append(m.data)
    return out


def _check_layout(messages: dict[str, list[dict]], where: str) -> None:
    paths = _layout_paths()
    assert len(paths) >= 20
    for p in paths:
        try:
            v = _resolve(p, messages)
        except AssertionError as e:
            raise AssertionError(f"layout path in {where}: {e}") from None
        assert isinstance(v, (int, float, str)) and not isinstance(v, bool), (where, p, v)


@pytest.mark.parametrize("record", RECORDS)
def test_layout_paths_resolve_in_compact_and_full_logs(logs, record):
    """Every path of deploy/foxglove/mr-damper.json resolves in the controller and plant logs of either
    log.record, as stored (what Foxglove reads: no expansion of the compact record)."""
    _check_layout(_log_messages([logs[("shm-foxglove", record)][0], logs["plant"]]), f"a {record} log")


# ------------------------------------------------------------------------------------------------ live

DRIVER = r'''
import json, os, signal, subprocess, sys, time
sys.path.insert(0, %(tests)r)
from _foxglove_client import wait_for_port
P = json.loads(%(params)r)
BUS = "udp_multicast:239.74.163.3"
out, js, node = P["out"], P["js"], P["node"]
py = sys.executable
stop = out + "/stop"

def client(mode, port, arg, protocols=None):
    argv = [node, js + "/live_client.js", mode, "ws://127.0.0.1:%%d" %% port, str(arg), stop]
    if protocols:
        argv.append(protocols)
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=js)

def ready(path, timeout=30):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not os.path.exists(path):
        time.sleep(0.05)
    return os.path.exists(path)

ctl = subprocess.Popen([py, "-m", "mrd.service", "--bus", BUS, "--log-dir", out + "/c", "--live-port", str(P["cport"]),
                        "--summary-json", out + "/controller-summary.json", "--log-level", "info",
                        "--set", "log.record=" + P["record"]], stderr=open(out + "/controller.stderr", "w"))
ok_c = wait_for_port("127.0.0.1", P["cport"], 60)
cl = client("listen", P["cport"], out + "/controller.jsonl")
ok_cl = ready(out + "/controller.jsonl.ready")
plant = subprocess.Popen([py, "-m", "mrd.plant_emulator", "--bus", BUS, "--scenario", "bump", "--mode", "lockstep",
                          "--duration", str(P["duration"]), "--log-dir", out + "/p", "--live-port", str(P["pport"]),
                          "--summary-json", out + "/plant-summary.json", "--commands-out", out + "/commands.json",
                          "--log-level", "info"], stderr=open(out + "/plant.stderr", "w"))
ok_p = wait_for_port("127.0.0.1", P["pport"], 60)
pl = client("listen", P["pport"], out + "/plant.jsonl")
ok_pl = ready(out + "/plant.jsonl.ready")
# while the run goes on: Foxglove clients that connect and go away at once, on both servers, and a client
# that offers only the legacy subprotocol name, retrying
churn = [client("churn", P["cport"], P["churn"]), client("churn", P["pport"], P["churn"]),
         client("churn", P["cport"], P["churn"], "foxglove.websocket.v1")]
prc = plant.wait(300)
open(stop, "w").close()
res = {"ok": [ok_c, ok_cl, ok_p, ok_pl], "plant_rc": prc}
for name, p in (("controller", cl), ("plant", pl), ("churn_c", churn[0]), ("churn_p", churn[1]),
                ("legacy", churn[2])):
    o, e = p.communicate(timeout=60)
    res[name] = json.loads(o.strip().splitlines()[-1]) if o.strip() else {"stderr": e[-2000:], "rc": p.returncode}
ctl.send_signal(signal.SIGTERM)
res["controller_rc"] = ctl.wait(60)
print(json.dumps(res))
'''


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A lockstep bump over udp_multicast in a private namespace, both daemons serving their live views
    to Foxglove's client (the controller with its default log.record=compact)."""
    exe = node()
    from _netns import run_in_netns

    tmp = tmp_path_factory.mktemp("live")
    duration = 3.0
    params = {"out": str(tmp), "js": str(JS), "node": exe, "cport": 8765, "pport": 8766, "duration": duration,
              "churn": 30, "record": "compact"}
    res = run_in_netns(DRIVER % {"tests": str(ROOT / "tests"), "params": json.dumps(params)}, tmp, timeout_s=400)
    res["dir"], res["duration"] = tmp, duration
    return res


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _slots(times: list[int], period_ns: int) -> list[int]:
    """The log times mrd.live passes at one topic's rate: slots one period apart, a message taken when it
    is at most half a period before its slot, the next slot counted from the planned one, re-anchored on a
    message a period or more late (docs/daemon.md)."""
    out, nxt, half = [], 0, period_ns // 2
    for t in times:
        if t < nxt - half:
            continue
        out.append(t)
        nxt += period_ns
        if nxt - half <= t:
            nxt = t + period_ns
    return out


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_foxglove_client_on_both_live_views_during_a_lockstep_run(live_run):
    from test_two_process import sim_commands

    from mrd.log.reader import iter_messages, read_metadata

    d = live_run["dir"]
    stderr = {n: (d / f"{n}.stderr").read_text() for n in ("controller", "plant")}
    assert all(live_run["ok"]), (live_run["ok"], stderr)
    assert live_run["plant_rc"] == 0 and live_run["controller_rc"] == 0, stderr
    # the lockstep run is not disturbed by the viewers
    assert json.loads((d / "commands.json").read_text()) == sim_commands("bump", live_run["duration"])
    for name, folder, log_name in (("controller", "c", "controller"), ("plant", "p", "plant")):
        s = live_run[name]
        assert s.get("opened") and not s["errors"] and s["invalid"] == 0, (name, s)
        assert s["server_info"]["name"] == f"mrd-{name}", s["server_info"]
        # channels and schemas: the log's own
        chans = {c["topic"]: c for c in s["channels"]}
        assert sorted(chans) == sorted(live.LIVE_TOPICS[name]), (name, sorted(chans))
        for t, c in chans.items():
            schema_name, schema = logschemas.REGISTRY[t]
            assert (c["encoding"], c["schemaEncoding"], c["schemaName"]) == ("json", "jsonschema", schema_name)
            assert json.loads(c["schema"]) == schema
        # each message equals the log record with the same log time (a compact log's records expanded,
        # as the live view serves them)
        got = _jsonl(d / f"{name}.jsonl")
        assert {t: sum(1 for m in got if m["topic"] == t) for t in chans} == s["counts"], name
        log_path = d / folder / f"{log_name}.mcap"
        recs: dict[str, dict[int, dict]] = {}
        for m in iter_messages(log_path, list(chans)):
            recs.setdefault(m.topic, {})[m.log_time_ns] = json.loads(json.dumps(m.data))   # NaN -> null, as live
        for m in got:
            t = int(m["log_time"])
            assert recs.get(m["topic"], {}).get(t) == m["data"], (name, m["topic"], t)
        # the count per channel: live.rate_hz by its rule over the log's records from the client's first
        # message to its last, less what the publisher's queue dropped (counted in the log's metadata)
        meta = read_metadata(log_path)["mrd.live"]
        dropped = int(meta["dropped"])
        period = int(1e9 / float(meta["rate_hz"]))
        for t in chans:
            mine = sorted(int(m["log_time"]) for m in got if m["topic"] == t)
            if t == logschemas.TOPIC_STATUS:
                assert len(mine) >= 5, (name, t, len(mine))        # 10 Hz, below the rate: all of them
                continue
            want = [x for x in _slots(sorted(recs[t]), period) if mine[0] <= x <= mine[-1]]
            assert len(mine) >= 50 and set(mine) <= set(want), (name, t, len(mine), len(want))
            assert len(want) - dropped <= len(mine), (name, t, len(mine), len(want), dropped)
    # clients that came and went: every one got the server's serverInfo
    for k in ("churn_c", "churn_p"):
        c = live_run[k]
        assert c["tries"] >= 10 and c["connects"] == c["server_infos"] == c["tries"], (k, c)
    # a viewer that offers only the legacy name: refused, and the daemon says so once, not once a try
    lg = live_run["legacy"]
    assert lg["tries"] >= 10 and lg["handshake_errors"] == {"HTTP 400": lg["tries"]}, lg
    lines = stderr["controller"].splitlines()
    refused = [ln for ln in lines if "refused the WebSocket handshake" in ln]
    assert refused and all(live.LEGACY_SUBPROTOCOL in ln and "docs/daemon.md" in ln for ln in refused), refused
    # at most one line per client address and REFUSED_LOG_PERIOD_S (a slow run may span more than one)
    when = [dt.datetime.strptime(ln[:23], "%Y-%m-%d %H:%M:%S.%f") for ln in refused]
    assert all((b - a).total_seconds() >= live.REFUSED_LOG_PERIOD_S - 1 for a, b in zip(when, when[1:])), refused
    assert all("more refused since the last line" in ln for ln in refused[1:]), refused
    assert not [ln for ln in lines if "handshake failed" in ln], "foxglove-sdk's own line per refused try"
    # counted in the log's metadata (with the test's own port probe, a TCP connect without a handshake)
    assert int(read_metadata(d / "c" / "controller.mcap")["mrd.live"]["refused_handshakes"]) >= lg["tries"]


@pytest.mark.netns
@pytest.mark.slow
def test_layout_paths_resolve_in_the_live_view(live_run):
    msgs: dict[str, list[dict]] = {}
    for name in ("controller", "plant"):
        for m in _jsonl(live_run["dir"] / f"{name}.jsonl"):
            lst = msgs.setdefault(m["topic"], [])
            if len(lst) < 50:
                lst.append(m["data"])
    _check_layout(msgs, "the live view")


def test_live_rate_holds_on_average():
    """100 Hz out of a topic logged every 3 ms for 10 s: the first message, then one a 10 ms slot (issue 27:
    834, since the next slot counted from the message sent, up to 3 ms after its slot)."""
    pub = live.LivePublisher([logschemas.TOPIC_TRUTH], port=0, rate_hz=100.0)
    try:
        pub._stop.set()
        pub._thread.join(5)
        t0 = 10**12
        for k in range(3334):
            pub.offer(logschemas.TOPIC_TRUTH, {}, t0 + k * 3_000_000)
        assert pub.offered == 1001
        # a topic logged at the rate itself, with up to +-4 ms of jitter, passes whole
        pub2 = live.LivePublisher([logschemas.TOPIC_TRUTH], port=0, rate_hz=100.0)
        pub2._stop.set()
        pub2._thread.join(5)
        jitter = [0, 4, -4, 3, -3, 2, -2, 1, -1]
        for k in range(1000):
            pub2.offer(logschemas.TOPIC_TRUTH, {}, t0 + k * 10_000_000 + jitter[k % 9] * 1_000_000)
        assert pub2.offered == 1000
        pub2.stop()
    finally:
        pub.stop()


def test_a_client_offering_only_the_legacy_subprotocol_is_refused_with_one_line(caplog):
    """Foxglove's client offering only `foxglove.websocket.v1` (older viewers) retrying 20 times: HTTP 400
    each time, and one WARNING naming the cause, not foxglove-sdk's ERROR line per try (issue 27: 615 lines
    in 10 s)."""
    import logging

    exe = node()
    pub = live.LivePublisher([logschemas.TOPIC_STATUS], port=0)
    try:
        with caplog.at_level(logging.INFO):
            p = subprocess.run([exe, str(JS / "live_client.js"), "churn", f"ws://127.0.0.1:{pub.port}", "20",
                                "/nonexistent-stop-file", "foxglove.websocket.v1"], capture_output=True, text=True,
                               timeout=120, cwd=JS)
            s = json.loads(p.stdout)
            time.sleep(0.5)        # the server's threads log the last refusals
        assert s["tries"] == 20 and s["handshake_errors"] == {"HTTP 400": 20}, s
        recs = [r for r in caplog.records if "handshake" in r.getMessage()]
        assert len(recs) == 1, [r.getMessage() for r in recs][:5]
        assert recs[0].name == "mrd.live" and recs[0].levelname == "WARNING"
        assert "foxglove.websocket.v1" in recs[0].getMessage() and "docs/daemon.md" in recs[0].getMessage()
        assert pub.stats()["refused_handshakes"] == 20
    finally:
        pub.stop()


@pytest.mark.xfail(strict=True, reason="foxglove-sdk 0.30.3 (the newest) drops the connection on a client's "
                   "close frame without answering it, in its Rust server; nothing in the Python API changes "
                   "that (docs/daemon.md). strict: this fails once an upgrade answers, so the note goes too")
def test_the_live_view_answers_a_close_frame(tmp_path):
    exe = node()
    pub = live.LivePublisher([logschemas.TOPIC_STATUS], port=0)
    try:
        stop = tmp_path / "stop"
        p = subprocess.Popen([exe, str(JS / "live_client.js"), "listen", f"ws://127.0.0.1:{pub.port}",
                              str(tmp_path / "out.jsonl"), str(stop)], stdout=subprocess.PIPE, text=True, cwd=JS)
        end = time.monotonic() + 30
        while not (tmp_path / "out.jsonl.ready").exists() and time.monotonic() < end:
            time.sleep(0.05)
        stop.touch()
        s = json.loads(p.communicate(timeout=30)[0])
        assert s["close"]["by"] == "client" and s["close"]["code"] == 1000 and s["close"]["clean"], s["close"]
    finally:
        pub.stop()


# ------------------------------------------------------------------------------------------------ exports

try:
    import asammdf as _asammdf
except ImportError:      # the mf4 extra
    _asammdf = None


def _mcap_frames(path) -> list[can.Message]:
    from mrd.canio import MCAPReader

    return list(MCAPReader(path))


def _bus_order(frames):
    return sorted(frames, key=lambda m: m.timestamp)       # stable: equal times keep the log's order


@pytest.fixture(scope="module")
def exported(logs, tmp_path_factory):
    from mrd.tools import export

    log = logs[("shm-foxglove", "compact")][0]
    return log, _export_all(export, log, tmp_path_factory.mktemp("exports"))


def _export_all(export, log, out) -> dict:
    """{extension: file} of `log` exported to every format this machine can write."""
    files = {}
    for ext in (".blf", ".asc", ".log") + ((".mf4",) if _asammdf is not None else ()):
        files[ext] = out / f"run{ext}"
        export.export(log, files[ext])
    return files


@pytest.fixture(scope="module")
def exported_out_of_order(tmp_path_factory):
    """A log written on purpose with frames logged after later-stamped ones, as the daemon's logs have them
    at times (a frame that waited in the socket while the loop sent and logged a later one; a lockstep run's
    log may have none, and then the run log's case below cannot judge the order): received frames of a
    sample whose records are held until its command is written, one stamped before that command but read
    after it, and a sent status frame in between."""
    from mrd.log.writer import McapLog
    from mrd.logschemas import sent_frame
    from mrd.tools import export
    from mrd.wire.codec import Codec

    from _fakebus import frames_of_sample, smooth_sample

    codec = Codec()
    folder = tmp_path_factory.mktemp("out-of-order")
    log = McapLog(folder, "controller", on_full="block")
    t0 = 1_766_000_000_000_000_000
    order = []                                        # (log time ns, topic, message) in the order written
    for k in range(20):
        t = t0 + k * 1_000_000
        a, b = frames_of_sample(codec, smooth_sample(k))
        a.timestamp, b.timestamp = t / 1e9, (t + 30_000) / 1e9
        fid, data = codec.encode_command(0.5, codec.Mode.ADAPTIVE, k % 16)
        late = can.Message(arbitration_id=0x7E0, data=bytes([k]), is_extended_id=False,
                           timestamp=(t + 60_000) / 1e9)      # stamped before the status frame, read after it
        order += [(t + 40_000, "/can/tx", sent_frame(fid, data, t + 40_000)), (t + 40_000, "/can/rx", a),
                  (t + 40_000, "/can/rx", b), (t + 80_000, "/can/tx", sent_frame(codec.CONTROLLER_STATUS_ID, bytes(8), t + 80_000)),
                  (t + 90_000, "/can/rx", late)]
    for when, topic, msg in order:
        log.write(topic, msg, when)
    log.close()
    path = folder / "controller.mcap"
    return path, _export_all(export, path, tmp_path_factory.mktemp("exports-out-of-order"))


READERS = {".blf": lambda p: can.BLFReader(str(p)),
           ".asc": lambda p: can.ASCReader(str(p), relative_timestamp=False),
           ".log": lambda p: can.CanutilsLogReader(str(p)),
           ".mf4": lambda p: can.MF4Reader(str(p))}


@pytest.mark.parametrize("which", ["run", "out-of-order"])
@pytest.mark.parametrize("ext", sorted(READERS))
def test_exports_read_back_in_bus_time_order_within_a_microsecond(request, ext, which):
    """python-can's reader of each format: the frames in the order of their bus times (never backwards),
    each at its MCAP time within 1 us, absolute. On a lockstep run's log, and on a log written out of bus
    order on purpose (which always has frames to judge the order by)."""
    log, files = request.getfixturevalue("exported" if which == "run" else "exported_out_of_order")
    if ext not in files:
        pytest.skip("asammdf not installed: pip install -e '.[mf4]'")
    orig = _mcap_frames(log)
    if not any(b.timestamp < a.timestamp for a, b in zip(orig, orig[1:])):
        assert which == "run", "the out-of-order log lost its disorder: fix the fixture"
        # which frames land after a later-stamped one depends on the turn a received frame is written in
        pytest.skip("this run's log has no frame logged after a later-stamped one: nothing to judge the order by "
                    "(the out-of-order case judges it)")
    want = _bus_order(orig)
    back = [m for m in READERS[ext](files[ext]) if not m.is_error_frame]
    assert len(back) == len(want)
    assert all(b.timestamp >= a.timestamp for a, b in zip(back, back[1:])), ext
    worst = max(abs(b.timestamp - a.timestamp) for a, b in zip(want, back))
    assert worst <= 1e-6, (ext, worst)
    for a, b in zip(want, back):
        assert (b.arbitration_id, bytes(b.data), b.is_rx) == (a.arbitration_id, bytes(a.data), a.is_rx)


def test_asc_is_dated_by_the_recording(exported):
    log, files = exported
    head = files[".asc"].read_text().splitlines()[:5]
    start = math.floor(min(m.timestamp for m in _mcap_frames(log)) * 1000) / 1000
    when = dt.datetime.fromtimestamp(start)
    stamp = when.strftime("%a %b %d %H:%M:%S.") + f"{when.microsecond // 1000:03d}" + when.strftime(" %Y")
    assert head[0] == f"date {stamp}", head
    assert f"Begin Triggerblock {stamp}" in head, head


@pytest.mark.skipif(_asammdf is None, reason="asammdf not installed: pip install -e '.[mf4]'")
def test_mf4_value_tables_monotonic_groups_and_cut(exported):
    import numpy as np

    log, files = exported
    mdf = _asammdf.MDF(files[".mf4"])
    try:
        # every group's time runs forwards
        for gi, g in enumerate(mdf.groups):
            t = mdf.get_master(gi)
            assert len(t) == 0 or bool(np.all(np.diff(t) >= 0)), (gi, g.channel_group.acq_name)
        # the DBC's value descriptions show as names, as asammdf's own DBC decoding shows them
        names = {}
        for sig_name, group, choices in (("Mode", "CurrentCommand", {"Passive", "Skyhook", "Adaptive", "Off"}),
                                         ("State", "ControllerStatus", {"Init", "Running", "Safe"}),
                                         ("StatusSlot", "ControllerStatus", {"Excitation", "LatencyP99"})):
            gi = next(i for i, g in enumerate(mdf.groups) if g.channel_group.acq_name == group)
            s = mdf.get(sig_name, group=gi)
            names[sig_name] = {v.decode() if isinstance(v, bytes) else str(v) for v in s.samples}
            assert names[sig_name] and names[sig_name] <= choices | {"Fallback", "Stopping"} | \
                {"W1_1", "W1_2", "W1_3", "W2", "yI", "c0", "k0", "ComputeP99", "Overruns"}, (sig_name, names)
            raw = mdf.get(sig_name, group=gi, raw=True)
            assert raw.samples.dtype.kind in "iu", (sig_name, raw.samples.dtype)
        assert "Running" in names["State"] and "Adaptive" in names["Mode"], names
        # asammdf's cut() takes the frames of its window, as the MCAP has them
        t0 = mdf.header.start_time.timestamp()
        frames = _mcap_frames(log)
        a = min(m.timestamp for m in frames) - t0 + 0.1
        b = a + 0.1
        want = sum(1 for m in frames if not m.is_error_frame and not m.is_remote_frame and a <= m.timestamp - t0 <= b)
        cut = mdf.cut(start=a, stop=b, include_ends=False)   # the frames in the window, none interpolated
        t = cut.get("CAN_DataFrame").timestamps
        assert len(t) == want, (len(t), want)
        cut.close()
    finally:
        mdf.close()
