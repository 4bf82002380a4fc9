"""Soak benchmark (issues 14 and 28): a long realtime iso-c run with periodic log rotation, both loops under
SCHED_FIFO on CPUs of their own, with or without a fault burst every minute. Prints, per window: the share
of commands the plant saw late or never, the round trip's p99, safe-state entries, memory slope of both
processes, the longest gap between WATCHDOG=1 pings, log drops and the load average. Asserts nothing.

    .venv/bin/python bench/bench_soak.py                      # 60 min, fault bursts, windows of 5 min
    .venv/bin/python bench/bench_soak.py --no-faults          # the same without faults (the late-share target)
    .venv/bin/python bench/bench_soak.py --minutes 10 --no-faults --stress 2   # beside stress-ng --cpu 2
    .venv/bin/python bench/bench_soak.py --minutes 20 --no-faults --spin-us 150   # with the spin window
    .venv/bin/python bench/bench_soak.py --short              # CI: 3 min, rotation every 30 s, windows of 30 s
    .venv/bin/python bench/bench_soak.py --analyse DIR        # print the table again from a kept run folder

Runs mrd-controller and mrd-plant as real processes over udp_multicast inside a private network
namespace (mrd.netns); the controller's sd_notify goes to a socket of this script (WATCHDOG_USEC=200 ms,
so a ping is due every 100 ms from the control loop). RSS is read from /proc every second. Late/missing
commands and the round trip come from the plant's own log (/can/tx sample frames against /can/rx commands
echoing their counter; late: more than one period), log drops from MCAP sequence gaps (plant) and the
controller's /controller/status counters. Before the soak, `--floor-seconds` of the echo floor (mrd-echo
under the same scheduling) give the reference for the targets: late share at most 2x the floor's (taken
as at least 0.1 %) in every window of a fault-free run, p99 against the floor's.

`--md docs/timing.md` writes the table into that file between the markers of its variant (a generated
section: commit, CPU, load and the command that made it).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mrd.log.reader import iter_messages  # noqa: E402
from mrd.netns import DEFAULT_MCAST_GROUP_V4, netns_argv, netns_available  # noqa: E402
from mrd.wire.codec import Codec  # noqa: E402

SPEC = f"udp_multicast:{DEFAULT_MCAST_GROUP_V4}"
WATCHDOG_USEC = 200_000
PERIOD_S = 1e-3
FIFO_PRIORITY = {"plant": 60, "controller": 50}


from _env import docs_section, header  # noqa: E402  (bench/ is on sys.path when a script runs)


def scenario_toml(duration_s: float, fault_every_s: float | None) -> str:
    desc = "with a fault burst every period" if fault_every_s else "without faults"
    lines = [f'description = "soak: ISO 8608 class C at 45 km/h {desc}"',
             'plant = "quarter_car"', f"duration_s = {duration_s}", "",
             "[road]", 'kind = "iso8608"', 'class = "C"', "speed_kmh = 45.0", "seed = 1", ""]
    if not fault_every_s:
        return "\n".join(lines)
    t = fault_every_s
    i = 0
    while t < duration_s - 1.0:
        for kind, dur, extra in (("corrupt_crc", 0.1, 'frame = "damper"\nprobability = 0.2\nseed = 4'),
                                 ("drop", 0.1, 'frame = "body"\nprobability = 0.2\nseed = 3'),
                                 ("counter_jump", 0.001, 'frame = "both"\njump = 3'),
                                 ("silence", 0.02, ""),
                                 ("delay", 0.05, 'frame = "both"\ndelay_ms = 2.0'),
                                 ("flood", 0.2, "rate_hz = 5000.0\narbitration_id = 16")):
            lines += ["[[faults]]", f'kind = "{kind}"', f"start_s = {t + 0.4 * i:.3f}", f"duration_s = {dur}"]
            lines += [extra, ""] if extra else [""]
            i += 1                                  # one after the other within the burst
        i = 0
        t += fault_every_s
    return "\n".join(lines)


class Watchdog(threading.Thread):
    """Receives the controller's sd_notify datagrams; keeps the times of WATCHDOG=1."""

    def __init__(self, path: str):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.2)
        self.pings: list[float] = []
        self.stop = False

    def run(self):
        while not self.stop:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            if b"WATCHDOG=1" in data:
                self.pings.append(time.time())


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def slope_mb_per_h(pts: list[tuple[float, float]]) -> float | None:
    if len(pts) < 3:
        return None
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mv = sum(v for _, v in pts) / n
    den = sum((t - mt) ** 2 for t, _ in pts)
    return sum((t - mt) * (v - mv) for t, v in pts) / den * 3600 if den else None


def p99(values) -> float | None:
    if not len(values):
        return None
    v = sorted(values)
    return v[min(len(v) - 1, int(0.99 * len(v)))]


SKIPPED: list[str] = []          # log files that could not be read (said under the table)


def log_files(folder: Path, stem: str) -> list[Path]:
    """The run's MCAP files of one process in rotation order; empty ones (a rotation at shutdown) are skipped
    and said."""
    out = []
    for p in sorted(folder.glob(f"{stem}*.mcap"), key=lambda p: (len(p.name), p.name)):
        if p.stat().st_size == 0:
            SKIPPED.append(f"{p.name} (empty)")
            continue
        out.append(p)
    return out


def messages(f: Path, topics=None):
    """iter_messages of one file; a damaged one ends where it is damaged, and is said."""
    from mrd.log.format import LogError

    try:
        yield from iter_messages(f, topics)
    except LogError as e:
        SKIPPED.append(f"{f.name} ({e})")


def plant_windows(folder: Path, t0: float, window_s: float, codec: Codec) -> dict[int, dict]:
    """Per window: samples sent, commands late (round trip > 1 ms) and missing, plant log drops, round
    trips (us, array of floats: an hour's 3.6 million fit in 15 MB)."""
    files = log_files(folder, "plant")
    sent: dict[int, float] = {}
    answered: dict[int, bool] = {}
    win: dict[int, dict] = {}
    last_seq = None

    def w(t):
        return win.setdefault(int((t - t0) // window_s), {"samples": 0, "late": 0, "missing": 0, "log_drops": 0,
                                                          "rtt_us": array("f")})
    for f in files:
        for m in messages(f):                           # every topic: sequence numbers are log-wide
            if last_seq is not None and m.sequence > last_seq + 1:
                w(m.log_time_ns / 1e9)["log_drops"] += m.sequence - last_seq - 1
            last_seq = m.sequence if last_seq is None or m.sequence > last_seq else last_seq
            if m.topic not in ("/can/tx", "/can/rx"):
                continue
            d = m.data
            fid, ts = d["arbitration_id"], d["timestamp_s"]
            if m.topic == "/can/tx" and fid == codec.BODY_SENSORS_ID:
                c = bytes.fromhex(d["data"])[6] & 0x0F
                if c in sent and not answered.get(c, True):
                    w(sent[c])["missing"] += 1
                sent[c], answered[c] = ts, False
                w(ts)["samples"] += 1
            elif m.topic == "/can/rx" and fid == codec.CURRENT_COMMAND_ID:
                try:
                    v = codec.decode_values(fid, bytes.fromhex(d["data"]))
                except Exception:  # noqa: BLE001 - a corrupted frame of a fault burst
                    continue
                c = v["EchoCounter"]
                if v["Mode"] == codec.Mode.FALLBACK or c not in sent or answered.get(c, True):
                    continue
                answered[c] = True
                rtt = ts - sent[c]
                w(sent[c])["rtt_us"].append(rtt * 1e6)
                if rtt > PERIOD_S:
                    w(sent[c])["late"] += 1
    return win


def controller_windows(folder: Path, t0: float, window_s: float) -> dict[int, dict]:
    files = log_files(folder, "controller")
    win: dict[int, dict] = {}
    prev = {"log_dropped": 0, "safe_entries": 0, "overruns": 0}
    for f in files:
        for m in messages(f, ["/controller/status"]):
            c = m.data.get("counters", {})
            k = int((m.log_time_ns / 1e9 - t0) // window_s)
            e = win.setdefault(k, {"log_drops": 0, "safe_entries": 0, "overruns": 0})
            for key, name in (("log_dropped", "log_drops"), ("safe_entries", "safe_entries"), ("overruns", "overruns")):
                v = c.get(key, 0) or 0
                e[name] += max(0, v - prev[key])
                prev[key] = v
    return win


def echo_floor(seconds: float, fifo: bool, work: Path) -> dict | None:
    """The transport floor under the soak's scheduling: mrd-echo answering every sample (mrd-rig)."""
    sets = ["--set-plant", "log.enabled=false"]
    if fifo:
        sets += ["--set-plant", "realtime.sched_fifo=true", "--set-controller", "realtime.sched_fifo=true"]
    else:
        sets += ["--set-plant", "realtime.sched_fifo=false", "--set-controller", "realtime.sched_fifo=false"]
    cmd = [sys.executable, "-m", "mrd.tools.rig", "--logs", str(work), "--run-id", "floor", "--json", "--no-report",
           "--scenario", "iso-c", "--duration", str(seconds), "--controllers", "echo", *sets]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    f = work / "floor" / "echo" / "plant-summary.json"
    if p.returncode != 0 or not f.exists():
        print(f"bench_soak: echo floor failed ({p.returncode}): {p.stderr[-800:]}")
        return None
    s = json.loads(f.read_text())
    return {"p99_us": s["round_trip_us"].get("p99_us"), "late_share": s["late_share"] or 0.0,
            "realtime": s.get("realtime")}


def fmt(v, spec: str, width: int) -> str:
    return f"{'-':>{width}}" if v is None or v != v else f"{v:{width}{spec}}"


def table(run: dict, work: Path) -> list[str]:
    """The soak's table from a run folder and its soak.json."""
    t0, t_end, window = run["t0"], run["t_end"], run["window_s"]
    codec = Codec()
    pw = plant_windows(work, t0, window, codec)
    cw = controller_windows(work, t0, window)
    rss = {k: [tuple(x) for x in v] for k, v in run["rss"].items()}
    pings, loads = run["pings"], run.get("loads", [])
    floor = run.get("floor")
    floor_late = max(floor["late_share"], 1e-3) if floor else None
    nwin = max(1, int(round((t_end - t0) / window)))
    out = [f"{'window':>11} {'late':>6} {'missing':>7} {'p99':>5} {'safe':>5} {'overruns':>8} {'ctrl RSS':>8} "
           f"{'slope':>6} {'plant RSS':>9} {'slope':>6} {'WD gap':>6} {'log drops':>10} {'load':>5}",
           f"{'min':>11} {'%':>6} {'%':>7} {'us':>5} {'':>5} {'':>8} {'MB':>8} {'MB/h':>6} {'MB':>9} {'MB/h':>6} "
           f"{'ms':>6} {'ctrl/plant':>10} {'':>5}"]
    worst_late = 0.0
    all_rtt = array("f")
    for k in range(nwin):
        lo, hi = t0 + k * window, t0 + (k + 1) * window
        cells = []
        for name in ("controller", "plant"):
            pts = [(t, v) for t, v in rss.get(name, []) if lo <= t < hi]
            cells += [fmt(pts[-1][1] if pts else None, ".1f", 8 if name == "controller" else 9),
                      fmt(slope_mb_per_h(pts), ".1f", 6)]
        wp = [t for t in pings if lo <= t < hi]
        gap = max((b - a for a, b in zip(wp, wp[1:])), default=None)
        ld = [v for t, v in loads if lo <= t < hi]
        pwk, cwk = pw.get(k, {}), cw.get(k, {})
        n = pwk.get("samples", 0)
        late = 100 * pwk.get("late", 0) / n if n else None
        miss = 100 * pwk.get("missing", 0) / n if n else None
        rtt = pwk.get("rtt_us", array("f"))
        all_rtt.extend(rtt)
        if late is not None:
            worst_late = max(worst_late, late)
        out.append(f"{k * window / 60:5.0f}-{(k + 1) * window / 60:<5.0f} {fmt(late, '.2f', 6)} {fmt(miss, '.2f', 7)} "
                   f"{fmt(p99(rtt), '.0f', 5)} {cwk.get('safe_entries', 0):5d} {cwk.get('overruns', 0):8d} "
                   f"{cells[0]} {cells[1]} {cells[2]} {cells[3]} {fmt(gap * 1e3 if gap else None, '.0f', 6)} "
                   f"{cwk.get('log_drops', 0):>5}/{pwk.get('log_drops', 0):<4} "
                   f"{fmt(sum(ld) / len(ld) if ld else None, '.1f', 5)}")
    out.append("")
    if SKIPPED:
        out.append(f"log files not read: {'; '.join(SKIPPED)}")
    for name in ("controller", "plant"):
        pts = rss.get(name, [])
        s = slope_mb_per_h(pts)
        out.append(f"{name}: RSS {pts[0][1] if pts else float('nan'):.1f} -> {pts[-1][1] if pts else float('nan'):.1f} MB, "
                   f"slope over the run {s if s is not None else float('nan'):.1f} MB/h")
    gaps = sorted(b - a for a, b in zip(pings, pings[1:]))
    if gaps:
        out.append(f"WATCHDOG=1 pings: {len(pings)}, gap median {gaps[len(gaps) // 2] * 1e3:.0f} ms, "
                   f"max {gaps[-1] * 1e3:.0f} ms (due every {WATCHDOG_USEC / 2e3:.0f} ms)")
    for name in ("plant", "controller"):
        f = work / f"{name}-summary.json"
        if not f.exists():
            err = work / f"{name}.stderr"
            out.append(f"{name}: no summary ({err.read_text()[-300:].strip() if err.exists() else 'no stderr'})")
            continue
        s = json.loads(f.read_text())
        rt = s.get("realtime") or {}
        sched = (f"SCHED_FIFO on CPU {rt.get('cpu')}" if rt.get("sched_fifo")
                 else "normal scheduler: timing not representative")
        if name == "plant":
            out.append(f"plant ({sched}): {s['samples']} samples, late share {100 * (s['late_share'] or 0):.3f} %, "
                       f"{s['missing_commands']} missing commands, {s['deadline_slips']} deadline slips, "
                       f"round trip p99 {s['round_trip_us'].get('p99_us')} us, coil fallback periods "
                       f"{s['coil_fallback_periods']}, faults {s['faults_injected']}")
        else:
            c = s["counters"]
            out.append(f"controller ({sched}): {s['samples']} samples, {c['safe_entries']} safe-state entries, "
                       f"{c['overruns']} overruns, log dropped {c.get('log_dropped')}, log {s['log']['state']}, "
                       f"rotations {c['rotations']}")
    if floor:
        fp = floor["p99_us"]
        out.append(f"echo floor ({run.get('floor_seconds'):g} s before the soak, same scheduling): p99 {fp:.0f} us, "
                   f"late share {100 * floor['late_share']:.3f} %")
        rp = p99(all_rtt)
        if rp is not None and fp:
            out.append(f"target p99 <= 1.3x the floor's: soak p99 {rp:.0f} us = {rp / fp:.2f}x "
                       f"{'met' if rp / fp <= 1.3 else 'MISSED'}")
        if not run.get("faults"):
            ratio = worst_late / (100 * floor_late)
            out.append(f"target late share <= 2x the floor's (taken as at least 0.1 %) in every window: worst window "
                       f"{worst_late:.3f} % = {ratio:.2f}x {'met' if ratio <= 2 else 'MISSED'}")
    return out


def write_md(md: Path, variant: str, text: str) -> None:
    begin, end = f"<!-- bench_soak {variant}: begin (generated) -->", f"<!-- bench_soak {variant}: end -->"
    doc = md.read_text() if md.exists() else ""
    block = f"{begin}\n```\n{text.rstrip()}\n```\n{end}"
    if begin in doc and end in doc:
        doc = doc[:doc.index(begin)] + block + doc[doc.index(end) + len(end):]
    else:
        doc = doc.rstrip("\n") + "\n\n" + block + "\n"
    md.write_text(doc)


def variant_name(run: dict) -> str:
    name = "fifo" if run["fifo"] else "normal"
    name += "-faults" if run["faults"] else "-nofaults"
    if run.get("stress"):
        name += f"-stress{run['stress']}"
    if run.get("spin_us"):
        name += f"-spin{run['spin_us']:g}"
    return f"{name}-{run['minutes']:g}min"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="CI mode: 3 min, rotation every 30 s, windows of 30 s")
    ap.add_argument("--minutes", type=float, default=None, help="run length (default 60, --short 3)")
    ap.add_argument("--rotate-minutes", type=float, default=None, help="log rotation period (default 5, --short 0.5)")
    ap.add_argument("--fault-every-s", type=float, default=None, help="fault burst period (default 60, --short 20)")
    ap.add_argument("--no-faults", action="store_true", help="no fault bursts (the late-share target's variant)")
    ap.add_argument("--window-s", type=float, default=None, help="reporting window (default 300, --short 30)")
    ap.add_argument("--no-fifo", action="store_true", help="both loops on the normal scheduler (the old soak)")
    ap.add_argument("--stress", type=int, default=0, metavar="N", help="run `stress-ng --cpu N` beside the soak")
    ap.add_argument("--spin-us", type=float, default=0.0, metavar="US", help="the controller's spin window "
                    "(timing.spin_us; default 0, off, as deployed by default)")
    ap.add_argument("--floor-seconds", type=float, default=30.0, help="echo floor before the soak (0: none)")
    ap.add_argument("--dir", default=None, help="run folder (default: a new temporary one, removed unless --keep)")
    ap.add_argument("--keep", action="store_true", help="keep the run folder")
    ap.add_argument("--analyse", default=None, metavar="DIR", help="print the table of a kept run folder; run nothing")
    ap.add_argument("--md", default=None, metavar="FILE", help="also write the table into FILE (docs/timing.md) "
                    "between its variant's markers")
    a = ap.parse_args()
    if a.analyse:
        work = Path(a.analyse)
        run = json.loads((work / "soak.json").read_text())
        lines = table(run, work)
        text = "\n".join([run["header"], run["what"], *lines])
        print(text)
        if a.md:
            write_md(Path(a.md), variant_name(run), text)
        return 0
    title = "bench_soak: long realtime soak with rotation" + ("" if a.no_faults else " and fault bursts")
    head = header(title)            # at the start: the commit that runs and the load before the run
    print(head, flush=True)
    minutes = a.minutes or (3.0 if a.short else 60.0)
    rotate = a.rotate_minutes or (0.5 if a.short else 5.0)
    every = None if a.no_faults else (a.fault_every_s or (20.0 if a.short else 60.0))
    window = a.window_s or (30.0 if a.short else 300.0)
    fifo = not a.no_fifo
    ok, why = netns_available()
    if not ok:
        print(f"bench_soak: SKIPPED: no private network namespace ({why})")
        return 0
    if a.stress and shutil.which("stress-ng") is None:
        print("bench_soak: --stress needs stress-ng (apt-get install stress-ng)", file=sys.stderr)
        return 2
    work = (Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="mrd-soak-"))).resolve()   # NOTIFY_SOCKET: absolute
    work.mkdir(parents=True, exist_ok=True)
    keep = a.keep or a.dir is not None
    stress = None
    if a.stress:          # beside the soak from the floor on, at normal priority, like other work
        stress = subprocess.Popen(["stress-ng", "--cpu", str(a.stress), "--quiet"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        time.sleep(2.0)
    floor = echo_floor(a.floor_seconds, fifo, work) if a.floor_seconds > 0 else None
    (work / "soak.toml").write_text(scenario_toml(minutes * 60, every))
    notify = str(work / "notify.sock")
    dog = Watchdog(notify)
    dog.start()
    py = sys.executable
    ncpu = len(os.sched_getaffinity(0))
    rt = {}
    for name, cpu in (("plant", 0), ("controller", 1)):
        sets = [f"realtime.sched_fifo={'true' if fifo else 'false'}", f"realtime.priority={FIFO_PRIORITY[name]}"]
        if fifo and ncpu >= 2:
            sets.append(f"realtime.cpu={sorted(os.sched_getaffinity(0))[cpu]}")
        if name == "controller" and a.spin_us:
            sets.append(f"timing.spin_us={a.spin_us:g}")
        rt[name] = " ".join(f"--set {s}" for s in sets)
    script = f"""
{py} -m mrd.service --bus {SPEC} --log-dir {work} --summary-json {work}/controller-summary.json --log-level warning \
   --set log.rotate_minutes={rotate} {rt['controller']} 2> {work}/controller.stderr &
echo $! > {work}/controller.pid
env -u NOTIFY_SOCKET -u WATCHDOG_USEC {py} -m mrd.plant_emulator --bus {SPEC} --scenario {work}/soak.toml --log-dir {work} \
   --set log.rotate_minutes={rotate} {rt['plant']} --summary-json {work}/plant-summary.json --log-level warning \
   2> {work}/plant.stderr &
echo $! > {work}/plant.pid
wait $!
kill -TERM $(cat {work}/controller.pid)
wait
"""
    env = dict(os.environ, NOTIFY_SOCKET=notify, WATCHDOG_USEC=str(WATCHDOG_USEC))
    what = (f"bench_soak: {minutes:g} min realtime iso-c, {'SCHED_FIFO' if fifo else 'normal scheduler'} "
            f"(plant {rt['plant']}; controller {rt['controller']}), rotation every {rotate:g} min, "
            + (f"a fault burst every {every:g} s" if every else "no faults")
            + (f", beside stress-ng --cpu {a.stress}" if a.stress else "")
            + (f", the controller's spin window {a.spin_us:g} us" if a.spin_us else "")
            + f", windows of {window:g} s; command: bench/bench_soak.py {shlex.join(sys.argv[1:])}")
    print(what + f"; run folder {work}", flush=True)
    t0 = time.time()
    p = subprocess.Popen(netns_argv(["sh", "-c", script]), env=env, cwd=REPO)
    pids: dict[str, int] = {}
    rss: dict[str, list[tuple[float, float]]] = {"controller": [], "plant": []}
    loads: list[tuple[float, float]] = []
    try:
        while p.poll() is None:
            time.sleep(1.0)
            now = time.time()
            loads.append((now, os.getloadavg()[0]))
            for name in ("controller", "plant"):
                if name not in pids and (work / f"{name}.pid").exists():
                    try:
                        pids[name] = int((work / f"{name}.pid").read_text())
                    except ValueError:
                        pass
                if name in pids:
                    v = rss_mb(pids[name])
                    if v is not None:
                        rss[name].append((now, v))
    finally:
        if stress is not None:
            stress.terminate()
            stress.wait()
    dog.stop = True
    run = {"header": head, "what": what, "t0": t0, "t_end": time.time(), "window_s": window,
           "minutes": minutes, "faults": bool(every), "fifo": fifo, "stress": a.stress, "spin_us": a.spin_us, "rss": rss,
           "pings": dog.pings, "loads": loads, "floor": floor, "floor_seconds": a.floor_seconds}
    (work / "soak.json").write_text(json.dumps(run))
    lines = table(run, work)
    print("\n".join(lines))
    if a.md:
        write_md(Path(a.md), variant_name(run), "\n".join([run["header"], what, *lines]))
    if not keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    with docs_section("timing.md"):    # --write-docs: the figures into docs/timing.md
        sys.exit(main())
