"""mrd-replay: re-run the controller core on a logged run and diff it against the log (openpilot's
process replay, for this rig).

    mrd-replay LOG.mcap                         compare: exit 0 match, 1 mismatch, 2 unusable input
    mrd-replay LOG.mcap --tolerance 1e-12       float tolerance instead of bit-for-bit
    mrd-replay LOG.mcap --set adaptive.K=60     what-if: new MCAP with the replayed steps, no failure
    mrd-replay plant.mcap --to-bus virtual:rig  play the logged plant frames onto a bus, original timing

Contract of the comparison (see docs/replay.md):
- Inputs: the `/controller/sample` records of a controller.mcap in file order (each is the sample one
  core step consumed), the configuration from the file's `config.json` attachment
  (`service.config.SCHEMA.load_dict` then `core_config`), step dt = `timing.period_ms`. The core is
  started fresh, as the daemon starts it; nothing else in the log (frames, wall clock) is used.
- Outputs: each replayed step is built with `service.daemon.step_record`, the function the daemon logs
  with, and compared field by field with the logged `/controller/step` record. `timing` (wall clock)
  is ignored. Exact by default: numbers must be identical (including the sign of zero); NaN and
  infinities are logged as null, so a non-finite replayed value matches a logged null.
  `--tolerance A [--rtol R]` accepts |logged - replayed| <= A + R |logged|.
- A step record without its sample (or a jump in the step index: messages lost from the log) ends the
  comparison there; the steps before it are still compared. A truncated file is replayed up to its
  last complete chunk and said to be truncated.

Time base: replay never reads a clock for its results; wall time is used only for the speed figure
and for `--to-bus` pacing (absolute monotonic deadlines, `mrd.timing.sleep_until_ns`).
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from mrd import cli, logschemas
from mrd.wire.codec import Sample

PROG = "mrd-replay"
SAMPLE_TOPIC = "/controller/sample"
STEP_TOPIC = "/controller/step"
IGNORED_FIELDS = frozenset({"timing"})      # wall-clock fields of a step record
SAMPLE_FIELDS = Sample.__slots__            # the daemon logs samples field for field (mrd.logschemas SAMPLE)
CONTEXT_COLUMNS = ("current_cmd_a", "s1")    # shown for the steps before a divergence
PROGRESS_PERIOD_S = 1.0
MISSING = "<missing>"


def sample_from_dict(d: dict) -> Sample:
    """The wire Sample the daemon stepped, rebuilt from its `/controller/sample` record (null -> NaN).
    Raises ValueError naming the missing field."""
    try:
        c = int(d["counter"])
        vals = [math.nan if d[k] is None else float(d[k]) for k in SAMPLE_FIELDS[1:]]
    except KeyError as e:
        raise ValueError(f"sample record without field {e.args[0]!r}") from None
    return Sample(c, *vals)


# ------------------------------------------------------------------------------------------ comparison
@dataclass(frozen=True)
class Diff:
    path: str          # e.g. "current_cmd_a", "theta_hat[1]"
    logged: Any
    replayed: Any

    def delta(self) -> float | None:
        a, b = self.logged, self.replayed
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
                and not isinstance(b, bool) and math.isfinite(a) and math.isfinite(b):
            return b - a
        return None


def _is_num(x: Any) -> bool:
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _fmt(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, float):
        return repr(x)
    return json.dumps(x) if isinstance(x, (str, list, dict)) else str(x)


class Comparator:
    """Field-by-field diff of a logged step record against a replayed one (see module contract)."""

    def __init__(self, atol: float = 0.0, rtol: float = 0.0, ignored: Iterable[str] = IGNORED_FIELDS):
        if not (atol >= 0 and rtol >= 0):
            raise ValueError("tolerances must be >= 0")
        self.atol, self.rtol = float(atol), float(rtol)
        self.exact = self.atol == 0 and self.rtol == 0
        self.ignored = frozenset(ignored)

    def describe(self) -> str:
        if self.exact:
            return "exact (bit for bit)"
        return f"tolerance |d| <= {self.atol:g}" + (f" + {self.rtol:g} |logged|" if self.rtol else "")

    def diff(self, logged: dict, replayed: dict) -> list[Diff]:
        """Every differing field (empty list: the records match). Fast when they match."""
        if self.exact and self._same_exact(logged, replayed):
            return []
        out: list[Diff] = []
        for k in logged:
            if k in self.ignored:
                continue
            if k not in replayed:
                out.append(Diff(k, logged[k], MISSING))
            else:
                self._diff(k, logged[k], replayed[k], out)
        for k in replayed:
            if k not in logged and k not in self.ignored:
                out.append(Diff(k, MISSING, replayed[k]))
        return out

    def _same_exact(self, logged: dict, replayed: dict) -> bool:
        """True only when every compared field is identical; False sends the pair to the full diff.

        The common types are checked inline (a call per field would double the cost of a replay);
        anything unusual (null, zero, nested dicts, type changes) returns False and gets the full diff.
        """
        ignored = self.ignored
        copysign, isfinite = math.copysign, math.isfinite
        n = 0
        for k, a in logged.items():
            if k in ignored:
                continue
            n += 1
            b = replayed.get(k, MISSING)
            ta = type(a)
            if ta is float:
                if type(b) is not float or a != b or (a == 0.0 and copysign(1.0, a) != copysign(1.0, b)):
                    return False
            elif ta is list:
                if type(b) is not list or len(a) != len(b):
                    return False
                for x, y in zip(a, b):
                    if type(x) is float:
                        if type(y) is not float or x != y or (x == 0.0 and copysign(1.0, x) != copysign(1.0, y)):
                            return False
                    elif x is not None or type(y) is not float or isfinite(y):
                        return False
            elif a is None:                          # NaN/inf are logged as null
                if type(b) is not float or isfinite(b):
                    return False
            elif ta is int or ta is str or ta is bool:
                if type(b) is not ta or a != b:
                    return False
            else:
                return False
        return n == len(replayed) - sum(1 for k in ignored if k in replayed)

    def _diff(self, path: str, a: Any, b: Any, out: list[Diff]) -> None:
        if type(b) is float and type(a) is float:           # the hot case: one float field
            if a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b)):
                return
            if not self.exact and abs(a - b) <= self.atol + self.rtol * abs(a):
                return
            out.append(Diff(path, a, b))
            return
        if isinstance(a, list) and isinstance(b, (list, tuple)):
            if len(a) != len(b):
                out.append(Diff(path, a, list(b)))
                return
            for i, (x, y) in enumerate(zip(a, b)):
                self._diff(f"{path}[{i}]", x, y, out)
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for k in a.keys() | b.keys():
                p = f"{path}.{k}"
                if k not in a or k not in b:
                    out.append(Diff(p, a.get(k, MISSING), b.get(k, MISSING)))
                else:
                    self._diff(p, a[k], b[k], out)
            return
        if isinstance(a, bool) or isinstance(b, bool):
            if not (isinstance(a, bool) and isinstance(b, bool) and a == b):
                out.append(Diff(path, a, b))
            return
        if _is_num(a) and _is_num(b):
            # the log stores NaN and infinities as null
            bn = None if b is None or not math.isfinite(b) else b
            if a is None or bn is None:
                if not (a is None and bn is None):
                    out.append(Diff(path, a, b))
                return
            if a == bn and (a != 0 or math.copysign(1.0, a) == math.copysign(1.0, bn)):
                return
            if not self.exact and abs(a - bn) <= self.atol + self.rtol * abs(a):
                return
            out.append(Diff(path, a, b))
            return
        if a != b:
            out.append(Diff(path, a, b))


@dataclass
class Divergence:
    """The first step whose outputs differ, with what led to it."""
    step: int
    counter: int
    log_time_ns: int
    diffs: list[Diff]
    sample: dict
    before: list[tuple[int, int, dict, dict]]     # (step, counter, logged, replayed) of the steps before

    def format(self, comparator: Comparator) -> str:
        lines = [f"first divergence at step {self.step} (sample counter {self.counter}, log time "
                 f"{self.log_time_ns} ns), {comparator.describe()}:"]
        for d in self.diffs[:8]:
            delta = d.delta()
            lines.append(f"  {d.path}: logged {_fmt(d.logged)}  replayed {_fmt(d.replayed)}"
                         + (f"  (replayed - logged = {delta:.3g})" if delta is not None else ""))
        if len(self.diffs) > 8:
            lines.append(f"  ... and {len(self.diffs) - 8} more fields")
        lines.append("  input sample: " + ", ".join(f"{k}={_fmt(self.sample.get(k))}" for k in SAMPLE_FIELDS))
        if self.before:
            head = "  " + f"{'step':>7} {'counter':>7}" + "".join(
                f"  {c + ' logged':>24} {c + ' replayed':>24}" for c in CONTEXT_COLUMNS)
            lines.append("  steps before (all matching):")
            lines.append(head)
            for step, counter, lg, rp in self.before:
                lines.append("  " + f"{step:>7} {counter:>7}" + "".join(
                    f"  {_fmt(lg.get(c)):>24} {_fmt(rp.get(c)):>24}" for c in CONTEXT_COLUMNS))
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ replay
@dataclass
class WhatIfStats:
    """Replayed vs logged outputs of a what-if run (commands in A, s1 in m/s)."""
    steps: int = 0
    cmd_sq_diff: float = 0.0
    cmd_max_abs_diff: float = 0.0
    cmd_max_diff_step: int = -1
    cmd_steps_differing: int = 0
    cmd_sq_logged: float = 0.0
    cmd_sq_replayed: float = 0.0
    s1_sq_diff: float = 0.0
    final_logged: dict = field(default_factory=dict)
    final_replayed: dict = field(default_factory=dict)

    def add(self, step: int, logged: dict, replayed: dict) -> None:
        a, b = logged.get("current_cmd_a"), replayed["current_cmd_a"]
        self.steps += 1
        if isinstance(a, (int, float)) and math.isfinite(b):
            d = b - a
            self.cmd_sq_diff += d * d
            self.cmd_sq_logged += a * a
            self.cmd_sq_replayed += b * b
            if d != 0:
                self.cmd_steps_differing += 1
            if abs(d) > self.cmd_max_abs_diff:
                self.cmd_max_abs_diff, self.cmd_max_diff_step = abs(d), step
        s1a, s1b = logged.get("s1"), replayed["s1"]
        if isinstance(s1a, (int, float)) and math.isfinite(s1b):
            self.s1_sq_diff += (s1b - s1a) ** 2
        self.final_logged, self.final_replayed = logged, replayed

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        fin = lambda r: {k: r.get(k) for k in ("step", "current_cmd_a", "theta_hat", "W_hat")}  # noqa: E731
        return {"steps": self.steps,
                "current_cmd_rms_diff_a": math.sqrt(self.cmd_sq_diff / n),
                "current_cmd_max_abs_diff_a": self.cmd_max_abs_diff,
                "current_cmd_max_diff_step": self.cmd_max_diff_step,
                "current_cmd_steps_differing": self.cmd_steps_differing,
                "current_cmd_rms_logged_a": math.sqrt(self.cmd_sq_logged / n),
                "current_cmd_rms_replayed_a": math.sqrt(self.cmd_sq_replayed / n),
                "s1_rms_diff_mps": math.sqrt(self.s1_sq_diff / n),
                "final_logged": fin(self.final_logged), "final_replayed": fin(self.final_replayed)}


@dataclass
class ReplayResult:
    path: str
    law: str = ""
    dt_s: float = 0.0
    steps: int = 0                      # steps replayed (and compared)
    differing_steps: int = 0
    field_counts: dict = field(default_factory=dict)   # field -> steps where it differs
    first: Divergence | None = None
    truncated: bool = False
    truncation_error: str | None = None
    gap: str | None = None              # why the comparison stopped before the end of the readable log
    unpaired_samples: int = 0           # samples with no step record after them (cut at the end)
    elapsed_s: float = 0.0
    overrides: list[str] = field(default_factory=list)
    whatif: WhatIfStats | None = None
    out_path: str | None = None

    @property
    def matched(self) -> bool:
        return self.differing_steps == 0

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.elapsed_s if self.elapsed_s > 0 else math.inf

    @property
    def realtime_factor(self) -> float:
        return self.steps * self.dt_s / self.elapsed_s if self.elapsed_s > 0 else math.inf

    def as_dict(self) -> dict:
        d = {"path": self.path, "law": self.law, "dt_s": self.dt_s, "steps": self.steps, "matched": self.matched,
             "differing_steps": self.differing_steps, "field_counts": self.field_counts,
             "truncated": self.truncated, "truncation_error": self.truncation_error, "gap": self.gap,
             "elapsed_s": self.elapsed_s, "steps_per_s": self.steps_per_s, "realtime_factor": self.realtime_factor,
             "overrides": self.overrides, "out_path": self.out_path}
        if self.first is not None:
            d["first_divergence"] = {"step": self.first.step, "counter": self.first.counter,
                                     "fields": [[x.path, x.logged, x.replayed] for x in self.first.diffs]}
        if self.whatif is not None:
            d["whatif"] = self.whatif.as_dict()
        return d


def _count_steps(path: Path) -> int | None:
    """Number of /controller/step messages from the file's summary (complete files only), else None."""
    try:
        from mcap.reader import make_reader
        with open(path, "rb") as f:
            s = make_reader(f).get_summary()
        if s is None or s.statistics is None:
            return None
        ids = [cid for cid, ch in s.channels.items() if ch.topic == STEP_TOPIC]
        return sum(s.statistics.channel_message_counts.get(i, 0) for i in ids)
    except Exception:  # noqa: BLE001 - a cut file has no summary: progress then shows counts only
        return None


def load_logged_config(data: bytes, path: Path, overrides: list[str]):
    """(logged Config, effective Config after overrides) from a config.json attachment. Raises UserError."""
    from service.config import SCHEMA, migrate_logged_config

    try:
        d = json.loads(data)
    except ValueError as e:
        raise cli.InputError(f"{path}: the config.json attachment is not JSON ({e})") from None
    cfg = SCHEMA.load_dict(migrate_logged_config(d), origin=f"config.json of {path.name}")
    eff = cfg.with_overrides(overrides) if overrides else cfg
    return cfg, eff


def replay(path: str | Path, overrides: Iterable[str] = (), comparator: Comparator | None = None,
           context: int = 3, out_path: str | Path | None = None,
           progress: Callable[[int, int | None, float], None] | None = None) -> ReplayResult:
    """Replay the controller log `path`; see the module docstring. Raises cli.UserError for unusable input.

    With `overrides` (KEY=VALUE strings) it is a what-if run: no divergence is recorded; when
    `out_path` is given the replayed steps go to a new MCAP there.
    """
    from mcap.records import Attachment, Metadata

    from mrd.mcaplog import LogError, LogReadReport, iter_messages
    from service.config import core_config
    from cores.controller import ControllerCore
    from service.daemon import step_record

    path = Path(path)
    overrides = list(overrides)
    whatif = bool(overrides)
    comparator = comparator or Comparator()
    res = ReplayResult(str(path), overrides=overrides)
    rep = LogReadReport()
    attachments: list[Any] = []
    metadata: dict[str, dict] = {}

    def side(rec: Any) -> None:
        if isinstance(rec, Attachment):
            attachments.append(rec)
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)

    try:
        msgs = iter_messages(path, (SAMPLE_TOPIC, STEP_TOPIC), report=rep, on_record=side)
    except LogError as e:
        raise cli.InputError(str(e)) from None
    expected = _count_steps(path) if progress is not None else None

    core = None
    writer = None
    stats = WhatIfStats() if whatif else None
    history: collections.deque = collections.deque(maxlen=max(context, 0))
    pending = None
    law = ""
    dt_s = 0.0
    diff = comparator.diff
    t_start = time.perf_counter()
    t_progress = t_start + PROGRESS_PERIOD_S
    n = 0
    try:
        for m in msgs:
            if m[0] == SAMPLE_TOPIC:
                if pending is not None:
                    res.gap = (f"sample counter {pending[2].get('counter')} (log time {pending[1]} ns) has no step "
                               "record: messages are missing from the log (dropped by a full log queue?)")
                    break
                pending = m
                continue
            rec = logschemas.migrate_step(m[2])
            if core is None:
                cfg_att = [a for a in attachments if a.name == "config.json"]
                if not cfg_att:
                    raise cli.InputError(f"{path} has no config.json attachment: it was not written by "
                                         "mrd-controller (or the attachment was lost); cannot rebuild the controller")
                cfg, eff = load_logged_config(bytes(cfg_att[-1].data), path, overrides)
                try:
                    core = ControllerCore(core_config(eff))
                except ValueError as e:
                    raise cli.UsageError(f"configuration: {e}") from None
                law = eff["controller.law"]
                dt_s = eff["timing.period_ms"] * 1e-3
                res.law, res.dt_s = law, dt_s
                first = rec.get("step")
                if first != 0:
                    raise cli.InputError(f"{path} starts at step {first}, not 0 (a file continued after a log "
                                         "rotation?): the controller's state at that step is not in it; replay "
                                         "the run's first file")
                if whatif and out_path is not None:
                    writer = _WhatIfWriter(Path(out_path), path, eff, overrides, attachments, metadata)
            if pending is None or pending[2].get("counter") != rec.get("counter") or rec.get("step") != n:
                res.gap = (f"step record {rec.get('step')} (counter {rec.get('counter')}) does not follow its sample "
                           f"(expected step {n} right after its /controller/sample): messages are missing from the log")
                break
            sd = pending[2]
            try:
                s = sample_from_dict(sd)
            except ValueError as e:
                raise cli.InputError(f"{path}: step {n}: {e}") from None
            # the core's time input as the daemon derived it from the counters (older logs: the period)
            sdt = sd.get("dt_s")
            r = core.step(float(sdt) if isinstance(sdt, (int, float)) else dt_s, s, bool(sd.get("restart", False)))
            out = step_record(n, s, r, law)
            if whatif:
                stats.add(n, rec, out)
                if writer is not None:
                    writer.write(pending, out, m[1])
            else:
                d = diff(rec, out)
                if d:
                    res.differing_steps += 1
                    for x in d:
                        key = x.path.split("[")[0]
                        res.field_counts[key] = res.field_counts.get(key, 0) + 1
                    if res.first is None:
                        res.first = Divergence(n, s.counter, m[1], d, sd, list(history))
                if context:
                    history.append((n, s.counter, rec, out))
            pending = None
            n += 1
            if progress is not None and not n & 1023:
                now = time.perf_counter()
                if now >= t_progress:
                    progress(n, expected, now - t_start)
                    t_progress = now + PROGRESS_PERIOD_S
    finally:
        res.steps = n
        res.elapsed_s = time.perf_counter() - t_start
        if writer is not None:
            res.out_path = str(writer.path)
            writer.close(stats)
    res.truncated = rep.truncated or rep.damaged
    res.truncation_error = "; ".join(x for x in (rep.error, rep.damage_text() if rep.damaged else None) if x) or None
    res.unpaired_samples = 1 if pending is not None and res.gap is None else 0
    res.whatif = stats
    if core is None:
        if rep.topics.get("/plant/truth"):
            raise cli.InputError(f"{path} is a plant log (it has /plant/truth and no controller samples): mrd-replay "
                                 "compares controller logs; --to-bus plays a plant log onto a bus")
        what = "readable " if rep.truncated else ""
        hint = (f" (the file is truncated: {rep.error})" if rep.truncated else
                "; was it written with log.enabled and a controller that received valid samples?")
        raise cli.InputError(f"{path} has no {what}/controller/sample + /controller/step records to replay{hint}")
    return res


class _WhatIfWriter:
    """The what-if MCAP: logged samples, replayed steps at the original log times, modified config."""

    def __init__(self, out: Path, src: Path, cfg, overrides: list[str], attachments, metadata: dict):
        from mrd.mcaplog import LogError, McapLog

        if out.resolve() == src.resolve():
            raise cli.UsageError(f"--out {out} is the input file: choose another name")
        run = metadata.get("mrd.run", {})
        try:
            self.log = McapLog(out.parent, out.name, overwrite=True, on_full="block", config=cfg.as_dict(),
                               attachments=[(a.name, bytes(a.data), a.media_type) for a in attachments
                                            if a.name != "config.json"],
                               run_id=f"{run.get('run_id') or src.stem}.whatif", scenario=run.get("scenario") or None,
                               metadata={"process": PROG, "whatif_of": str(src), "whatif_overrides": " ".join(overrides),
                                         "source_run_id": run.get("run_id", ""),
                                         "source_start_time": run.get("start_time", "")})
        except LogError as e:
            raise cli.InputError(str(e)) from None
        self.path = self.log.path
        self.overrides = overrides
        self.src = src
        self.last_t = 0

    def write(self, sample_msg, step: dict, t_ns: int) -> None:
        self.log.write(SAMPLE_TOPIC, sample_msg[2], sample_msg[1])
        self.log.write(STEP_TOPIC, step, t_ns)
        self.last_t = t_ns

    def close(self, stats: WhatIfStats | None) -> None:
        s = stats.as_dict() if stats is not None else {}
        flat = {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in s.items()}
        self.log.add_metadata("mrd.whatif", {"source": str(self.src), "overrides": " ".join(self.overrides), **flat})
        self.log.write("/events", {"level": "info", "kind": "whatif", "code": "WHATIF_SUMMARY",
                                   "message": f"what-if replay of {self.src.name} with {' '.join(self.overrides)}: "
                                              f"command RMS difference {s.get('current_cmd_rms_diff_a', 0):.6g} A, "
                                              f"max {s.get('current_cmd_max_abs_diff_a', 0):.6g} A",
                                   "counters": {"steps": s.get("steps", 0)}}, self.last_t)
        self.log.close()


# ------------------------------------------------------------------------------------------ to the bus
@dataclass
class PlayResult:
    path: str
    topic: str
    bus: str
    frames: int = 0
    dropped: int = 0
    received: int = 0           # frames other nodes sent meanwhile (drained, not used)
    log_span_s: float = 0.0
    elapsed_s: float = 0.0
    lateness_us: dict = field(default_factory=dict)
    truncated: bool = False
    truncation_error: str | None = None


def play_topic_for(path: Path, metadata: dict[str, dict]) -> str:
    """Which CAN topic holds the plant's frames: /can/tx of a plant log, /can/rx of a controller log."""
    proc = metadata.get("mrd.run", {}).get("process", "")
    stem = path.name.lower()
    if proc == "mrd-plant" or (not proc and stem.startswith("plant")):
        return "/can/tx"
    if proc == "mrd-controller" or (not proc and stem.startswith("controller")):
        return "/can/rx"
    raise cli.UsageError(f"cannot tell whether {path} is a plant or a controller log (mrd.run process "
                         f"{proc!r}): pass --topic /can/tx (frames it sent) or --topic /can/rx (frames it received)")


def play_to_bus(path: str | Path, spec: str | None, speed: float = 1.0, topic: str | None = None, bus=None,
                progress: Callable[[int, int | None, float], None] | None = None,
                spin_us: float = 200.0, clock=time.monotonic_ns) -> PlayResult:
    """Send the logged frames of `topic` onto a bus with their logged spacing divided by `speed`.

    Deadlines are absolute (first frame at t0, frame i at t0 + (ts_i - ts_0) / speed), so lateness does
    not accumulate; a late frame is sent at once (frames are never skipped or reordered). `bus`: an open
    python-can bus (not shut down here); else `spec` is opened with `mrd.wire.bus.open_bus`.
    """
    from mrd.canio import dict_to_frame
    from mrd.mcaplog import LogError, LogReadReport, iter_messages, read_metadata
    from mrd.timing import Histogram, sleep_until_ns
    from mrd.wire.bus import TxStats, open_bus, send_frame

    if not speed > 0:
        raise cli.UsageError(f"--speed {speed} must be > 0 (2 = twice as fast as recorded)")
    path = Path(path)
    try:
        meta = read_metadata(path) if topic is None else {}
    except LogError as e:
        raise cli.InputError(str(e)) from None
    topic = topic or play_topic_for(path, meta)
    rep = LogReadReport()
    msgs = iter_messages(path, [topic], report=rep)
    own_bus = bus is None
    if own_bus:
        bus = open_bus(spec)
    res = PlayResult(str(path), topic, spec or "default bus")
    tx = TxStats()
    hist = Histogram()
    spin_ns = int(spin_us * 1e3)
    t0_log = None
    start = last_due = 0
    t_progress = time.perf_counter() + PROGRESS_PERIOD_S
    t_wall = time.perf_counter()
    try:
        for m in msgs:
            d = m[2]
            ts = d.get("timestamp_s")
            ts_ns = int(round(ts * 1e9)) if isinstance(ts, (int, float)) and ts > 0 else m[1]
            if t0_log is None:
                t0_log, start = ts_ns, clock()
                last_due = start
            due = max(start + int((ts_ns - t0_log) / speed), last_due)
            last_due = due
            while clock() < due - spin_ns:
                # slack time: drain what others send (an unread virtual/udp bus queue grows without bound)
                # (clamped at 0: the deadline can pass between the loop test and this line)
                got = bus.recv(min(max(due - spin_ns - clock(), 0) / 1e9, 0.01))
                if got is not None:
                    res.received += 1
            sleep_until_ns(due, spin_ns, clock)
            hist.add(clock() - due)
            if (not d.get("is_extended") and not d.get("is_fd") and not d.get("is_remote")
                    and not d.get("is_error")):
                ok = send_frame(bus, int(d["arbitration_id"]), bytes.fromhex(d["data"]), tx)
            else:
                try:
                    bus.send(dict_to_frame(d))
                    ok = True
                except Exception:  # noqa: BLE001 - count and go on, like send_frame
                    ok = False
            res.frames += ok
            res.dropped += not ok
            res.log_span_s = (ts_ns - t0_log) / 1e9
            if progress is not None and not res.frames & 255 and time.perf_counter() >= t_progress:
                progress(res.frames, None, time.perf_counter() - t_wall)
                t_progress = time.perf_counter() + PROGRESS_PERIOD_S
    finally:
        res.elapsed_s = time.perf_counter() - t_wall
        if own_bus:
            bus.shutdown()
    res.lateness_us = hist.summary()
    res.truncated, res.truncation_error = rep.truncated, rep.error
    if t0_log is None:
        raise cli.InputError(f"{path} has no readable {topic} frames to play"
                             + (f" (the file is truncated: {rep.error})" if rep.truncated else ""))
    return res


# ------------------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Re-run the controller core on the samples of a controller.mcap with the logged configuration "
                    "and compare every step with the log (wall-clock timing ignored). Exit 0: all steps match; "
                    "1: a step differs (the first divergence is printed); 2: unusable input (not MCAP, no "
                    "config.json, no samples, truncated).",
        epilog="examples:\n"
               "  mrd-replay logs/RUN/controller.mcap\n"
               "  mrd-replay controller.mcap --tolerance 1e-12\n"
               "  mrd-replay controller.mcap --set adaptive.K=60 --set limits.rate_a_per_s=500\n"
               "  mrd-replay logs/RUN/plant.mcap --to-bus socketcan:vcan0 --speed 1\n"
               "see docs/replay.md")
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="controller.mcap to replay (plant.mcap with --to-bus)")
    g = p.add_argument_group("comparison")
    g.add_argument("--tolerance", type=float, default=0.0, metavar="ABS",
                   help="accept |logged - replayed| <= ABS (+ RTOL |logged|) for numbers (default 0: bit for bit)")
    g.add_argument("--rtol", type=float, default=0.0, metavar="RTOL", help="relative part of the tolerance (default 0)")
    g.add_argument("--context", type=int, default=3, metavar="N", help="steps shown before the first divergence")
    g.add_argument("--allow-truncated", action="store_true",
                   help="a truncated file whose readable steps match exits 0 instead of 2")
    w = p.add_argument_group("what-if")
    w.add_argument("--set", metavar="KEY=VALUE", dest="overrides", action="append", default=[],
                   help="override one controller configuration key (repeatable; keys as in mrd-controller "
                        "--print-config): a what-if run, written to --out, never a comparison failure")
    w.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="what-if output MCAP (default: <LOG stem>.whatif.mcap next to LOG)")
    w.add_argument("--print-config", metavar="FORMAT", nargs="?", const="table", default=None,
                   choices=("table", "toml", "json"), help="print the logged configuration (after --set) and exit")
    b = p.add_argument_group("playback")
    b.add_argument("--to-bus", metavar="SPEC", default=None,
                   help="play the logged plant frames onto this bus (e.g. socketcan:vcan0, virtual:rig) with their "
                        "original timing: /can/tx of a plant log, /can/rx of a controller log")
    b.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1: as recorded)")
    b.add_argument("--topic", default=None, choices=("/can/tx", "/can/rx"), help="frames to play (default: by log kind)")
    o = p.add_argument_group("output")
    o.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress on stderr (default: when stderr is a terminal)")
    o.add_argument("--summary-json", type=Path, default=None, metavar="FILE", help="write the result as JSON")
    o.add_argument("-q", "--quiet", action="store_true", help="print only divergences and errors")
    return p


def _progress_printer(what: str):
    def show(n: int, total: int | None, elapsed_s: float) -> None:
        rate = n / elapsed_s if elapsed_s > 0 else 0.0
        pct = f" ({100 * n / total:.0f} %)" if total else ""
        print(f"\r{PROG}: {n} {what}{pct}, {rate:,.0f}/s ", end="", file=sys.stderr, flush=True)
    return show


def _main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    show_progress = sys.stderr.isatty() if args.progress is None else args.progress
    out = (lambda *a: None) if args.quiet else print  # noqa: E731
    if not args.log.exists():
        raise cli.InputError(f"{args.log} does not exist")
    from daemon_shell.runs import check_output_file
    check_output_file(str(args.summary_json) if args.summary_json else None, "--summary-json")
    check_output_file(str(args.out) if args.out else None, "--out")

    if args.print_config is not None:
        from mrd.mcaplog import LogError, read_attachments
        try:
            att = [a for a in read_attachments(args.log) if a.name == "config.json"]
        except LogError as e:
            raise cli.InputError(str(e)) from None
        if not att:
            raise cli.InputError(f"{args.log} has no config.json attachment")
        _, eff = load_logged_config(att[-1].data, args.log, args.overrides)
        cli.print_config_if_asked(args, eff)
        return cli.EXIT_OK

    if args.to_bus is not None:
        if args.overrides:
            raise cli.UsageError("--to-bus plays logged frames as they are; it does not take --set")
        r = play_to_bus(args.log, args.to_bus, args.speed, args.topic,
                        progress=_progress_printer("frames") if show_progress else None)
        if show_progress:
            print(file=sys.stderr)
        lat = r.lateness_us
        out(f"{PROG}: played {r.frames} {r.topic} frames of {args.log} onto {r.bus} in {r.elapsed_s:.3f} s (log span "
            f"{r.log_span_s:.3f} s, speed {args.speed:g}); send lateness p50 {lat.get('p50_us')} us p99 "
            f"{lat.get('p99_us')} us max {lat.get('max_us')} us; {r.dropped} dropped, {r.received} frames received")
        if r.truncated:
            print(f"{PROG}: warning: {args.log} is truncated ({r.truncation_error}): played its readable part",
                  file=sys.stderr)
        if args.summary_json:
            args.summary_json.write_text(json.dumps(vars(r), indent=2, default=str))
        return cli.EXIT_OK

    try:
        comparator = Comparator(args.tolerance, args.rtol)
    except ValueError as e:
        raise cli.UsageError(f"--tolerance/--rtol: {e}") from None
    whatif = bool(args.overrides)
    out_path = None
    if whatif:
        out_path = args.out or args.log.with_name(args.log.name.removesuffix(".mcap") + ".whatif.mcap")
    elif args.out is not None:
        raise cli.UsageError("--out is for what-if runs: add --set KEY=VALUE")
    res = replay(args.log, args.overrides, comparator, max(args.context, 0), out_path,
                 progress=_progress_printer("steps") if show_progress else None)
    if show_progress:
        print(file=sys.stderr)
    if args.summary_json:
        args.summary_json.write_text(json.dumps(res.as_dict(), indent=2, default=str))

    speed = (f"{res.elapsed_s:.3f} s, {res.steps_per_s:,.0f} steps/s, {res.realtime_factor:,.0f}x real time")
    if res.truncated:
        print(f"{PROG}: warning: {args.log} is truncated or damaged ({res.truncation_error}); replayed and compared only its "
              f"{res.steps} readable steps", file=sys.stderr)
    if res.gap:
        print(f"{PROG}: warning: comparison stopped after {res.steps} steps: {res.gap}", file=sys.stderr)
    if whatif:
        s = res.whatif.as_dict()
        out(f"{PROG}: what-if {' '.join(args.overrides)} on {args.log} ({res.law}, {res.steps} steps, {speed})")
        out(f"  command vs logged: RMS difference {s['current_cmd_rms_diff_a']:.6g} A, max {s['current_cmd_max_abs_diff_a']:.6g} A"
            f" at step {s['current_cmd_max_diff_step']}, {s['current_cmd_steps_differing']} steps differ; RMS command "
            f"{s['current_cmd_rms_logged_a']:.6g} A logged, {s['current_cmd_rms_replayed_a']:.6g} A replayed")
        out(f"  s1 RMS difference {s['s1_rms_diff_mps']:.6g} m/s; final theta_hat logged "
            f"{_fmt(s['final_logged'].get('theta_hat'))} replayed {_fmt(s['final_replayed'].get('theta_hat'))}")
        out("  (open loop: the logged samples are fed unchanged; the plant's response to the new commands is not "
            "simulated; use mrd-sim for that)")
        out(f"  wrote {res.out_path}")
        return cli.EXIT_USAGE if (res.truncated or res.gap) and not args.allow_truncated else cli.EXIT_OK
    if res.first is not None:
        print(f"{PROG}: {args.log}: " + res.first.format(comparator), file=sys.stderr)
        fields = ", ".join(f"{k} {v}" for k, v in sorted(res.field_counts.items(), key=lambda kv: -kv[1]))
        print(f"{PROG}: MISMATCH: {res.differing_steps} of {res.steps} steps differ (steps per field: {fields}); "
              f"{speed}", file=sys.stderr)
        return cli.EXIT_FAILURE
    cmp = comparator.describe()
    if res.truncated or res.gap:
        out(f"{PROG}: {args.log}: the {res.steps} readable steps match ({cmp}, {res.law}); {speed}")
        if args.allow_truncated:
            return cli.EXIT_OK
        print(f"{PROG}: error: {args.log} is incomplete, so the replay is partial (exit 2; --allow-truncated "
              "accepts it)", file=sys.stderr)
        return cli.EXIT_USAGE
    out(f"{PROG}: {args.log}: all {res.steps} steps match ({cmp}, {res.law}, dt {res.dt_s * 1e3:g} ms); {speed}")
    return cli.EXIT_OK


def main(argv: list[str] | None = None) -> None:
    cli.run_cli(_main, PROG, argv)


if __name__ == "__main__":
    main()
