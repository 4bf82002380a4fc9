"""Benchmark of mrd.mcaplog: what logging costs the 1 kHz loop, and what a run costs on disk.

    .venv/bin/python bench/bench_mcaplog.py [--seconds 5] [--out-dir /tmp]

Prints (figures swing run to run on a shared 2-core VM; compare within one run):
1. caller-thread cost of McapLog.write() (median / p99 / max, us) at 1 kHz with 5 messages per ms
   (2 rx frames + 1 tx frame as can.Message, sample and step dicts, status at 10 Hz) while the
   writer thread runs, beside the cost of json-encoding the same step dict on the caller;
2. wake-up lateness of the paced loop with and without the log (the writer thread shares the GIL);
3. drops at that sustained rate, and the writer thread's unpaced throughput;
4. bytes per minute of such a controller file for zstd / lz4 / none at 64 KiB chunks;
5. the writers A/B (issue 13), interleaved in two rounds: for `backend="mcap"` (the `mcap` package's
   Python writer) and `backend="foxglove"` (foxglove-sdk's compiled writer, same writer thread), the
   paced loop's wake-up lateness p50/p99/max, the process CPU the run took beyond the loop without a
   log (the writer thread's cost), and the writer thread's unpaced throughput.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from mrd.log.reader import LogReadReport, iter_log  # noqa: E402
from mrd.log.writer import McapLog


from _env import print_header  # noqa: E402  (bench/ is on sys.path when a script runs)

def pct(xs: list[int], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def messages(k: int, t_ns: int):
    """The messages of control period k: (topic, msg) pairs, as the controller daemon logs them."""
    rx1 = can.Message(timestamp=t_ns / 1e9, arbitration_id=0x101, is_extended_id=False,
                      data=bytes([k & 0xFF, 1, 2, 3, 4, 5, 6, 7]), channel="vcan0")
    rx2 = can.Message(timestamp=t_ns / 1e9, arbitration_id=0x102, is_extended_id=False,
                      data=bytes([k & 0xFF, 9, 8, 7, 6, 5, 4, 3]), channel="vcan0")
    tx = can.Message(timestamp=t_ns / 1e9, arbitration_id=0x201, is_extended_id=False,
                     data=bytes([k & 0xFF, 0, 0, 0, 0, 0, 0, 0]), channel="vcan0", is_rx=False)
    x = (k % 1000) * 1e-4
    sample = {"counter": k & 0xF, "z_def_m": 0.01 + x, "v_def_mps": 0.123456 - x, "f_d_n": 812.25 + 10 * x,
              "z_s_m": 0.004 * x, "dz_s_mps": 0.02 + x, "i_meas_a": 1.234}
    step = {"step": k, "counter": k & 0xF, "s1": 0.0512345 + x, "current_cmd_a": 1.5, "current_applied_a": 1.499,
            "theta_hat": [457.0312 + x, 810.7712, 620.7981], "W_hat": [-31.0351, -5.5182 + x, -1.6667, -0.7617],
            "excitation": 1.234e-3 + x, "excitation_control": 2.1e-6, "frozen_damper": False,
            "frozen_control": True, "mode": "adaptive", "state": "run",
            "timing": {"t_rx_ns": t_ns, "compute_ns": 41000 + k % 97, "latency_ns": 95000 + k % 89}}
    out = [("/can/rx", rx1), ("/can/rx", rx2), ("/controller/sample", sample), ("/controller/step", step),
           ("/can/tx", tx)]
    if k % 100 == 0:
        out.append(("/controller/status", {"state": "run", "faults": 0,
                                           "timing": {"latency_p50_us": 180.0, "latency_p99_us": 612.5},
                                           "counters": {"samples": k, "crc_errors": 0}}))
    return out


def paced_run(seconds: float, log: McapLog | None) -> tuple[list[int], list[int]]:
    """1 kHz loop on absolute deadlines; returns (write costs ns, wake-up lateness ns)."""
    costs: list[int] = []
    late: list[int] = []
    period = 1_000_000
    n = int(seconds * 1000)
    t = time.monotonic_ns() + period
    pc = time.perf_counter_ns
    for k in range(n):
        delay = t - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        late.append(time.monotonic_ns() - t)
        batch = messages(k, time.time_ns())  # built outside the timed section: the daemon has them anyway
        if log is not None:
            for topic, msg in batch:
                a = pc()
                log.write(topic, msg, t)
                costs.append(pc() - a)
        t += period
    return costs, late


def backends_ab(seconds: float, out: Path, rounds: int = 2) -> None:
    """Section 5: the two writers under the same paced load, interleaved so that load drift hits both."""
    print(f"  writers A/B, {rounds} interleaved rounds of {seconds:g} s paced (lateness p50/p99/max us, "
          "extra CPU %) and a 2 s unpaced burst (writer msg/s)")
    cpu0 = time.process_time()
    _, late = paced_run(seconds, None)
    base_cpu = (time.process_time() - cpu0) / seconds
    print(f"    {'no log':<9} lateness {pct(late, .5) / 1e3:4.0f} / {pct(late, .99) / 1e3:5.0f} / "
          f"{max(late) / 1e3:6.0f}   loop CPU {100 * base_cpu:5.1f} %")
    for r in range(rounds):
        for backend in ("mcap", "foxglove"):
            log = McapLog(out, f"ab-{backend}-{r}-{time.time_ns()}", overwrite=True, backend=backend)
            cpu0 = time.process_time()
            _, late = paced_run(seconds, log)
            cpu = (time.process_time() - cpu0) / seconds
            st = log.close()
            log = McapLog(out, f"abburst-{backend}-{r}-{time.time_ns()}", overwrite=True, backend=backend,
                          on_full="block", queue_size=5000)
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 2.0:
                for topic, msg in messages(k, k * 1_000_000):
                    log.write(topic, msg, k * 1_000_000)
                k += 1
            bst = log.close()
            el = time.monotonic() - t0
            print(f"    {backend:<9} lateness {pct(late, .5) / 1e3:4.0f} / {pct(late, .99) / 1e3:5.0f} / "
                  f"{max(late) / 1e3:6.0f}   extra CPU {100 * (cpu - base_cpu):5.1f} %   dropped {st.dropped}   "
                  f"burst {bst.written / el:7.0f} msg/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each paced run (default 5)")
    ap.add_argument("--compression", default="auto", help="compression of the paced run (default auto = zstd)")
    ap.add_argument("--switch-interval-ms", type=float, default=None,
                    help="sys.setswitchinterval for the run (default: Python's 5 ms)")
    ap.add_argument("--out-dir", default=None, help="folder for the files (default: a temporary one)")
    ap.add_argument("--ab-only", action="store_true", help="only section 5, the writers A/B")
    a = ap.parse_args()
    print_header("bench_mcaplog: MCAP writer cost on a 1 kHz loop")
    if a.switch_interval_ms is not None:
        sys.setswitchinterval(a.switch_interval_ms / 1e3)
    out = Path(a.out_dir) if a.out_dir else Path(tempfile.mkdtemp(prefix="bench_mcaplog_"))
    print(f"bench_mcaplog: python {sys.version.split()[0]}, switch interval {sys.getswitchinterval() * 1e3:.1f} ms, "
          f"files in {out}")

    if a.ab_only:
        backends_ab(a.seconds, out)
        return
    # json encoding on the caller, for comparison (what write() avoids)
    step = messages(1, time.time_ns())[3][1]
    enc = json.JSONEncoder(separators=(",", ":")).encode
    xs = []
    for _ in range(20000):
        a0 = time.perf_counter_ns()
        enc(step).encode()
        xs.append(time.perf_counter_ns() - a0)
    print(f"  json-encoding one step dict on the caller: median {statistics.median(xs) / 1e3:.2f} us, "
          f"p99 {pct(xs, 0.99) / 1e3:.2f} us (write() does this on the writer thread)")

    _, late0 = paced_run(a.seconds, None)
    log = McapLog(out, f"paced-{time.time_ns()}", overwrite=True, compression=a.compression)
    costs, late1 = paced_run(a.seconds, log)
    st = log.close()
    rep = LogReadReport()
    n_read = sum(1 for _ in iter_log(log.path, report=rep))
    print(f"  paced run: compression {a.compression}")
    print(f"  write() on the caller, {len(costs)} calls at 1 kHz x {len(costs) / len(late1):.2f}/ms: "
          f"median {statistics.median(costs) / 1e3:.2f} us, p99 {pct(costs, 0.99) / 1e3:.2f} us, "
          f"p99.9 {pct(costs, 0.999) / 1e3:.2f} us, max {max(costs) / 1e3:.1f} us")
    print(f"  loop wake-up lateness without log: p50 {pct(late0, .5) / 1e3:.0f} us, p99 {pct(late0, .99) / 1e3:.0f} us, "
          f"max {max(late0) / 1e3:.0f} us")
    print(f"  loop wake-up lateness with log:    p50 {pct(late1, .5) / 1e3:.0f} us, p99 {pct(late1, .99) / 1e3:.0f} us, "
          f"max {max(late1) / 1e3:.0f} us")
    print(f"  sustained: dropped {st.dropped} of {len(costs)}; written {st.written}, read back {n_read} "
          f"(complete={rep.complete})")

    # unpaced throughput of the writer thread (drops expected once the queue is full)
    log = McapLog(out, f"burst-{time.time_ns()}", overwrite=True, queue_size=20000)
    k = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        for topic, msg in messages(k, k * 1_000_000):
            log.write(topic, msg, k * 1_000_000)
        k += 1
    offered = log.stats()
    st = log.close()
    el = time.monotonic() - t0
    print(f"  unpaced 2 s burst: offered {k * 5 + k // 100} msgs, written {st.written}, dropped {st.dropped} "
          f"(queue 20000); writer thread about {st.written / el:.0f} msg/s incl. drain ({el:.1f} s), "
          f"queued at end of burst {offered.queued}")

    # bytes per minute of run (synthetic time, no pacing; on_full=block so nothing is dropped)
    minute = 60_000
    for comp in ("zstd", "lz4", "none"):
        log = McapLog(out, f"size-{comp}", overwrite=True, compression=comp, on_full="block")
        t0 = time.monotonic()
        for k in range(minute):
            t = 1_700_000_000_000_000_000 + k * 1_000_000
            for topic, msg in messages(k, t):
                log.write(topic, msg, t)
        log.close()
        size = log.path.stat().st_size
        print(f"  one minute of controller log, {comp:>4}, 64 KiB chunks: {size / 1e6:.2f} MB "
              f"({size / 1e6 * 60:.0f} MB/h), written in {time.monotonic() - t0:.1f} s")
    backends_ab(a.seconds, out)


if __name__ == "__main__":
    main()
