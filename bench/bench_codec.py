"""Per-frame cost of the wire codec beside plain cantools, in one run (printed, not asserted).

    .venv/bin/python bench/bench_codec.py [--frames 4000] [--repeats 7]

Figures: microseconds per frame, median and p99 over batches (each batch times `--frames` calls and
divides; the p99 is over batches, so it shows machine noise rather than single-call tails). Decode
rows: codec = full receive check (ID, DLC, CRC, counter, plausibility, join into a Sample);
cantools = decode_message only (no CRC, no checks). Encode rows: codec = payload + counter + CRC;
cantools = encode_message of the same values (CRC signal given precomputed). Every frame is first
checked bit-identical between the two.
"""
from __future__ import annotations

import argparse
import random
import statistics
import time

from mrd.wire.codec import Codec

from mrd.wire.frames import Sample


from _env import print_header  # noqa: E402  (bench/ is on sys.path when a script runs)

def _batches(fn, items, repeats: int, rounds: int) -> list[float]:
    out = []
    for _ in range(repeats * rounds):
        t0 = time.perf_counter_ns()
        fn(items)
        out.append((time.perf_counter_ns() - t0) / 1e3 / len(items))
    return out


def _fmt(name: str, xs: list[float]) -> str:
    xs = sorted(xs)
    p99 = xs[min(len(xs) - 1, int(0.99 * len(xs)))]
    return f"{name:<44} median {statistics.median(xs):7.2f} us   p99 {p99:7.2f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000, help="frames per timed batch")
    ap.add_argument("--repeats", type=int, default=7, help="batches per row (x5 rounds)")
    args = ap.parse_args()
    print_header("bench_codec: frame codec cost")

    codec = Codec()
    db = codec.db
    rng = random.Random(1)
    samples = [Sample(k % 16, rng.uniform(-0.3, 0.3), rng.uniform(-3, 3), rng.uniform(-1e4, 1e4),
                      rng.uniform(-0.3, 0.3), rng.uniform(-3, 3), rng.uniform(0, 2))
               for k in range(args.frames // 2)]
    frames = [f for s in samples for f in codec.encode_sample(s)]
    decoded = [db.decode_message(fid, d, decode_choices=False) for fid, d in frames]
    for (fid, d), want in zip(frames, decoded):
        assert codec.decode_values(fid, d) == want, "codec and cantools disagree"
        assert db.encode_message(fid, want) == d, "cantools re-encodes differently"

    def codec_decode(fr):
        asm = codec.sample_assembler()
        feed = asm.feed
        for fid, d in fr:
            feed(fid, d, False, 8)
        assert asm.stats.samples_ok == len(fr) // 2

    def cantools_decode(fr):
        dm = db.decode_message
        for fid, d in fr:
            dm(fid, d, decode_choices=False)

    from crccheck.crc import Crc8SaeJ1850
    heads = {fid: bytes([lay.data_id & 0xFF, lay.data_id >> 8]) for fid, lay in codec.by_id.items()}
    limits = {fid: [(sig.name, sig.minimum, sig.maximum) for sig in db.get_message_by_frame_id(fid).signals]
              for fid in codec.by_id}

    def cantools_checked(fr):
        """What a receiver built on plain cantools needs for the same checks (CRC via crccheck,
        plausibility by [min|max]); counter and join omitted, so this favours cantools."""
        dm, calc = db.decode_message, Crc8SaeJ1850.calc
        for fid, d in fr:
            if calc(heads[fid] + d[:7]) != d[7]:
                continue
            v = dm(fid, d, decode_choices=False)
            for name, lo, hi in limits[fid]:
                if not lo <= v[name] <= hi:
                    break

    def codec_encode(ss):
        enc = codec.encode_sample
        for s in ss:
            enc(s)

    pairs = list(zip([f[0] for f in frames], decoded))

    def cantools_encode(pp):
        em = db.encode_message
        for fid, vals in pp:
            em(fid, vals)

    rounds = 5
    rows = []
    for _ in range(1):
        dec_c, dec_t, dec_tc, enc_c, enc_t = [], [], [], [], []
        for _r in range(rounds):  # interleave so that machine noise hits both sides alike
            dec_c += _batches(codec_decode, frames, args.repeats, 1)
            dec_t += _batches(cantools_decode, frames, args.repeats, 1)
            dec_tc += _batches(cantools_checked, frames, args.repeats, 1)
            enc_c += [x / 2 for x in _batches(codec_encode, samples, args.repeats, 1)]  # per frame
            enc_t += _batches(cantools_encode, pairs, args.repeats, 1)
        rows = [("decode+check  codec (SampleAssembler.feed)", dec_c),
                ("decode        cantools decode_message", dec_t),
                ("decode+check  cantools + crccheck + range", dec_tc),
                ("encode        codec (encode_sample, per frame)", enc_c),
                ("encode        cantools encode_message", enc_t)]
    print(f"{len(frames)} sensor frames per batch, {args.repeats * rounds} batches per row")
    for name, xs in rows:
        print(_fmt(name, xs))
    med = {n: statistics.median(x) for n, x in rows}
    names = [n for n, _ in rows]
    print(f"speed-up decode+check vs cantools decode_message {med[names[1]] / med[names[0]]:.1f}x, "
          f"vs cantools doing the same checks {med[names[2]] / med[names[0]]:.1f}x, "
          f"encode {med[names[4]] / med[names[3]]:.1f}x (median vs median)")


if __name__ == "__main__":
    main()
