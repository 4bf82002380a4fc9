"""Logging that cannot disturb the loop (issue 13): A/B of the log writers in the real daemons, one run.

    .venv/bin/python bench/bench_logging.py [--seconds 30] [--floor-seconds 15] [--lock-seconds 5]
                                            [--rounds 2] [--variants mcap,shm,...] [--write-docs]

Through `mrd-rig` (controller and plant as processes over udp_multicast in a private namespace, or
vcan0), realtime, iso-c, adaptive controller, in this order in one run:
  echo floor     mrd-echo answering every sample (docs/timing.md), plant logging off (--floor-seconds)
  logging off    both daemons, log.enabled=false
  mcap           today's writer: the `mcap` package's Python writer on a thread of each daemon
  foxglove       foxglove-sdk's compiled MCAP writer on that thread (log.backend=foxglove)
  shm            shared-memory ring drained by a logger process per daemon (log.backend=shm; Python writer
                 in the logger process)
  shm-foxglove   the same, foxglove's writer in the logger process (log.backend=shm-foxglove)
  compact        mcap writer thread, the controller's compact per-step record (log.record=compact: raw
                 frames plus one /controller/step_compact a step instead of sample + step)
  shm+compact, shm-foxglove+compact   the combinations (the last is the default)
  logging off+python-rx, shm-foxglove+compact+python-rx   the controller on python-can's recv (bus.receive)
  logging off+plant-python-rx, shm-foxglove+compact+plant-python-rx   the plant on python-can's recv
  shm-foxglove+compact+idle, +nice19   the default with its logger processes under SCHED_IDLE
                 (log.shm_sched=idle) or at niceness 19 instead of 5
  logging off+spin, shm-foxglove+compact+spin   the controller with a 150 us spin window (timing.spin_us):
                 it polls its socket around each sample's due time instead of sleeping (its CPU share is printed)
For each: the plant's round trip p50/p99/p99.9/max and late share, and the ratios the issue sets as
targets: p99 / echo p99 <= 1.3, late share / max(echo late share, 0.1 %) <= 2, p99 / logging-off
p99 <= 1.15; then lockstep throughput (bump) with each writer against logging off (target >= 0.8).
The controller's loop phases (p50/p99/max us) are printed for each run. Asserts nothing; the machine is
shared, so the load average is printed at the start, after the realtime runs and at the end.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_rig import fmt, phases_line, plant_summary, rig  # noqa: E402

OFF = ["--set-controller", "log.enabled=false", "--set-plant", "log.enabled=false"]


def _both(key: str, value: str) -> list[str]:
    return ["--set-controller", f"{key}={value}", "--set-plant", f"{key}={value}"]


COMPACT = ["--set-controller", "log.record=compact"]
# the defaults are spelled out, so that a run measures what its label says whatever the defaults become
VARIANTS = {
    "logging off": OFF,
    "mcap": _both("log.backend", "mcap") + ["--set-controller", "log.record=full"],
    "foxglove": _both("log.backend", "foxglove") + ["--set-controller", "log.record=full"],
    "shm": _both("log.backend", "shm") + ["--set-controller", "log.record=full"],
    "shm-foxglove": _both("log.backend", "shm-foxglove") + ["--set-controller", "log.record=full"],
    "compact": _both("log.backend", "mcap") + COMPACT,
    "shm+compact": _both("log.backend", "shm") + COMPACT,
    "shm-foxglove+compact": _both("log.backend", "shm-foxglove") + COMPACT,
    "logging off+python-rx": OFF + ["--set-controller", "bus.receive=python"],
    "logging off+plant-python-rx": OFF + ["--set-plant", "bus.receive=python"],
    "shm-foxglove+compact+plant-python-rx": _both("log.backend", "shm-foxglove") + COMPACT
                                            + ["--set-plant", "bus.receive=python"],
    "shm-foxglove+compact+python-rx": _both("log.backend", "shm-foxglove") + COMPACT
                                      + ["--set-controller", "bus.receive=python"],
    "shm-foxglove+compact+idle": _both("log.backend", "shm-foxglove") + COMPACT + _both("log.shm_sched", "idle"),
    "shm-foxglove+compact+nice19": _both("log.backend", "shm-foxglove") + COMPACT + _both("log.shm_nice", "19"),
    "logging off+spin": OFF + ["--set-controller", "timing.spin_us=150"],
    "shm-foxglove+compact+spin": _both("log.backend", "shm-foxglove") + COMPACT
                                 + ["--set-controller", "timing.spin_us=150"],
}


from _env import docs_section, print_header  # noqa: E402  (bench/ is on sys.path when a script runs)

def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def logger_cpu_s(mcap: Path) -> float | None:
    """CPU seconds of the logger process of a log.backend=shm log (its mrd.loggerd metadata), else None."""
    from mrd.log.reader import read_metadata

    try:
        return float(read_metadata(mcap).get("mrd.loggerd", {})["cpu_s"])
    except (KeyError, ValueError, OSError, Exception):  # noqa: BLE001 - absent for the thread backends
        return None


def sched_line(res: dict | None) -> str:
    """What the run's two loops got (mrd-rig's `scheduling`), one line."""
    sch = (res or {}).get("scheduling") or {}
    return f"plant {sch.get('plant', '?')}; controller {sch.get('controller', '?')}"


def verdict(x: float, limit: float, le: bool = True) -> str:
    ok = x <= limit if le else x >= limit
    return f"{x:5.2f} {'met' if ok else 'MISSED':<6}"


def run_realtime(logs: Path, rid: str, label: str, seconds: float, extra: list[str]) -> dict | None:
    """One realtime rig run; prints its line and returns the plant summary (+ "cpu"), None when it failed."""
    if label == "echo floor":
        out = rig(logs, rid, "--scenario", "iso-c", "--duration", str(seconds), "--controllers", "echo",
                  "--set-plant", "log.enabled=false", "--no-report", *extra)
        ps = plant_summary(logs, rid, "echo")
        if ps:
            print(f"  {label:<21} {fmt(ps['round_trip_us'])}   {100 * ps['late_share']:5.2f} %")
            print(f"  {'':<21} plant phases p50/p99/max us: {phases_line(ps)}")
            print(f"  {'':<21} {sched_line(out.get('echo'))}; receive path: plant {ps.get('receive_path')}")
        return ps or None
    out = rig(logs, rid, "--scenario", "iso-c", "--duration", str(seconds), "--controllers", "adaptive",
              "--no-report", *extra)
    ps = plant_summary(logs, rid, "adaptive")
    if not out or not ps:
        print(f"  {label:<21} (run failed)")
        return None
    cf = logs / rid / "adaptive" / "controller-summary.json"
    csum = json.loads(cf.read_text()) if cf.exists() else {}
    counters = csum.get("counters") or {}
    wall = out["adaptive"].get("wall_s") or seconds
    share = out["adaptive"].get("controller_cpu_share")
    lc = [logger_cpu_s(logs / rid / "adaptive" / f"{n}.mcap") for n in ("controller", "plant")]
    print(f"  {label:<21} {fmt(ps['round_trip_us'])}   {100 * ps['late_share']:5.2f} %   "
          f"{ps['missing_commands']:5d} (stale {counters.get('stale_samples')}, log drops {counters.get('log_dropped')})")
    extra_cpu = "".join(f", {n} logger process {100 * c / wall:4.1f} %" for n, c in zip(("controller", "plant"), lc)
                        if c is not None)
    print(f"  {'':<21} CPU of one core: controller {100 * share if share is not None else float('nan'):4.1f} %{extra_cpu}")
    print(f"  {'':<21} controller phases p50/p99/max us: {phases_line(csum)}")
    print(f"  {'':<21} plant phases p50/p99/max us: {phases_line(ps)}")
    print(f"  {'':<21} {sched_line(out.get('adaptive'))}; receive path: controller {csum.get('receive_path')}, "
          f"plant {ps.get('receive_path')}")
    return ps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="realtime seconds per variant")
    ap.add_argument("--floor-seconds", type=float, default=15.0, help="realtime seconds of the echo floor")
    ap.add_argument("--lock-seconds", type=float, default=5.0, help="lockstep seconds simulated per variant")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of every run, the order rotated each round (the "
                    "ratios are taken within a round, against that round's echo floor and logging off; the "
                    "summary gives their median)")
    ap.add_argument("--variants", default=",".join(v for v in VARIANTS if v != "logging off"),
                    help="comma-separated subset of: " + ", ".join(v for v in VARIANTS if v != "logging off"))
    ap.add_argument("--no-replay", action="store_true", help="skip replaying each variant's controller log")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the lockstep throughput runs")
    ap.add_argument("--fifo", action="store_true",
                    help="every run with both loops under SCHED_FIFO, the default (realtime.sched_fifo=true, as the "
                         "systemd units run them; the echo floor too); the logger processes stay on the normal "
                         "scheduler. Needs CAP_SYS_NICE or an rtprio limit (docs/realtime.md); where refused, each "
                         "run's scheduling line says so")
    ap.add_argument("--no-fifo", action="store_true", help="both loops on the normal scheduler")
    args = ap.parse_args()
    chosen = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in chosen if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant(s) {', '.join(bad)}: choose from {', '.join(VARIANTS)}")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    variants = {k: VARIANTS[k] for k in ["logging off", *chosen]}
    fifo = _both("realtime.sched_fifo", "false" if args.no_fifo else "true")
    variants = {k: v + fifo for k, v in variants.items()}
    print_header("bench_logging: logging backends A/B in the real daemons")
    logs = Path(tempfile.mkdtemp(prefix="mrd-benchlog-"))
    t0 = time.time()
    print(f"load average at start: {load()} (2 shared cores; other jobs move these figures)")
    print("both loops (and the echo floor) " + ("on the normal scheduler" if args.no_fifo else
          "ask for SCHED_FIFO on CPUs of their own; logger processes on the normal scheduler"))
    print(f"realtime, iso-c, {args.seconds:g} s each (echo floor {args.floor_seconds:g} s); plant round trip (us) "
          "p50 / p99 / p99.9 / max   late   missing")
    order = ["echo floor", *variants]
    ratios: dict[str, list[tuple]] = {k: [] for k in variants}
    last_rid: dict[str, str] = {}
    for rnd in range(args.rounds):
        res: dict[str, dict] = {}
        turn = order[rnd % len(order):] + order[:rnd % len(order)]
        print(f"round {rnd + 1} of {args.rounds} (load average {load()}): {', '.join(turn)}")
        for label in turn:
            rid = f"r{rnd}-" + label.replace(" ", "-").replace("+", "-")
            secs = args.floor_seconds if label == "echo floor" else args.seconds
            ps = run_realtime(logs, rid, label, secs, variants.get(label, fifo))
            if ps:
                res[label] = ps
                last_rid[label] = rid
        if "echo floor" not in res:
            continue
        e = res["echo floor"]
        e99, elate = e["round_trip_us"]["p99_us"], max(e["late_share"], 0.001)
        off99 = res.get("logging off", {}).get("round_trip_us", {}).get("p99_us")
        for label in variants:
            if label in res:
                r = res[label]
                p99 = r["round_trip_us"]["p99_us"]
                ratios[label].append((p99 / e99, r["late_share"] / elate,
                                      p99 / off99 if off99 and label != "logging off" else None,
                                      p99, r["late_share"]))
    print(f"load average after the realtime runs: {load()}")

    def med(xs: list) -> float | None:
        xs = sorted(x for x in xs if x is not None)
        if not xs:
            return None
        n = len(xs)
        return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])

    print(f"targets, median over {args.rounds} round(s) of the ratios within each round:")
    print(f"  {'':<21} p99/echo <= 1.3   late/floor <= 2   p99/off <= 1.15   moonshot p99/echo <= 1.1   "
          "(p99 us, late %)")
    for label, rs in ratios.items():
        if not rs:
            continue
        a, b, c = (med([r[k] for r in rs]) for k in range(3))
        line = f"  {label:<21} {verdict(a, 1.3)}       {verdict(b, 2.0)}       "
        line += verdict(c, 1.15) if c is not None else " " * 12
        line += f"      {verdict(a, 1.1)}"
        line += f"   ({' / '.join(f'{r[3]:.0f}' for r in rs)}; {' / '.join(f'{100 * r[4]:.2f}' for r in rs)})"
        print(line)
    if not args.no_replay:
        from mrd.tools.replay import replay
        print("replay of each variant's last controller log (bit for bit)")
        for label in variants:
            f = logs / last_rid.get(label, "-") / "adaptive" / "controller.mcap"
            if f.exists():
                try:
                    r = replay(f)
                    print(f"  {label:<21} {r.steps} steps, {'match' if r.matched else 'MISMATCH'}"
                          f"{' (truncated)' if r.truncated else ''}{'; gap: ' + r.gap if r.gap else ''}")
                except Exception as ex:  # noqa: BLE001 - a bench reports, it does not stop
                    print(f"  {label:<21} replay failed: {ex}")
    if args.no_lockstep:
        print(f"load average at end: {load()}; logs in {logs}; {time.time() - t0:.0f} s")
        return
    print(f"lockstep throughput, bump, {args.lock_seconds:g} s simulated (steps/s; the ratio within each round)")
    lock: dict[str, list[float]] = {k: [] for k in variants}
    for rnd in range(args.rounds):
        names = list(variants)
        names = names[rnd % len(names):] + names[:rnd % len(names)]
        got = {}
        for label in names:
            rid = f"lock{rnd}-" + label.replace(" ", "-").replace("+", "-")
            rig(logs, rid, "--scenario", "bump", "--duration", str(args.lock_seconds), "--controllers", "adaptive",
                "--mode", "lockstep", "--no-report", *variants[label])
            ps = plant_summary(logs, rid, "adaptive")
            if ps:
                got[label] = ps["steps_per_s"]
        for label, v in got.items():
            lock[label].append((v, v / got["logging off"] if "logging off" in got else None))
    for label, vs in lock.items():
        if not vs:
            continue
        steps = " / ".join(f"{v:.0f}" for v, _ in vs)
        r = med([x for _, x in vs])
        ratio = f"   on/off {verdict(r, 0.8, le=False)} (target >= 0.8)" if r is not None and label != "logging off" else ""
        print(f"  {label:<21} {steps}{ratio}")
    print(f"load average at end: {load()}; logs in {logs}; {time.time() - t0:.0f} s")


if __name__ == "__main__":
    with docs_section("timing.md"):    # --write-docs: the figures into docs/timing.md
        main()
