"""Cost of the loop's own timing instruments (mrd/timing.py), which run inside the 1 kHz loops. Prints
figures, asserts nothing.

    .venv/bin/python bench/bench_timing.py [--n N]

Per call, median and p99 in microseconds (each figure the median of 100 calls timed together, so the
clock's own cost is divided out): `Histogram.add`, `Histogram.reset` (once a second in the controller's
housekeeping), `Histogram.percentile_us`, `PhaseTimes.add`, `RxClock.to_mono`.
"""
from __future__ import annotations

import argparse
import statistics
import time

from _env import print_header  # noqa: E402  (bench/ is on sys.path when a script runs)

from mrd.timing import Histogram, PhaseTimes, RxClock


def per_call_us(fn, n: int, batch: int = 100) -> tuple[float, float]:
    t = time.perf_counter_ns
    xs = []
    for _ in range(n):
        a = t()
        for _ in range(batch):
            fn()
        xs.append((t() - a) / batch / 1e3)
    xs.sort()
    return statistics.median(xs), xs[min(len(xs) - 1, int(0.99 * len(xs)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000, help="timed batches per figure")
    args = ap.parse_args()
    print_header("bench_timing: the loop's timing instruments")
    h, full = Histogram(), Histogram()
    for i in range(10_000):
        full.add(50_000 + 37 * i)       # a second of samples spread over the bins: percentile reads them
    ph = PhaseTimes(("receive", "decode", "step"))
    rx = RxClock()
    stamp = time.time()
    cases = [
        ("Histogram.add", lambda: h.add(123_456)),
        ("Histogram.reset", h.reset),
        ("Histogram.percentile_us(0.99)", lambda: full.percentile_us(0.99)),
        ("PhaseTimes.add", lambda: ph.add(1, 4_321)),
        ("RxClock.to_mono", lambda: rx.to_mono(stamp, time.monotonic_ns())),
    ]
    print(f"{'per call (us)':<34} {'median':>8} {'p99':>8}")
    for name, fn in cases:
        med, p99 = per_call_us(fn, args.n)
        print(f"  {name:<32} {med:8.3f} {p99:8.3f}")


if __name__ == "__main__":
    main()
