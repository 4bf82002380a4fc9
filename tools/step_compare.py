"""Step-record comparison of the replays: field by field, bit for bit by default (the sign of zero
counts; NaN and infinities are logged as null), or within a tolerance; and the first divergence,
formatted with the steps before it. Used by `tools/replay.py` (core replay) and
`tools/daemon_replay.py` (whole daemon). `Comparator._same_exact` is a fast path of `diff` for
matching records; tests/test_replay.py checks that the two agree on generated records."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Iterable

from mrd.wire.frames import Sample

IGNORED_FIELDS = frozenset({"timing"})      # wall-clock fields of a step record
SAMPLE_FIELDS = Sample.__slots__            # the daemon logs samples field for field (mrd.logschemas SAMPLE)
CONTEXT_COLUMNS = ("current_cmd_a", "s1")    # shown for the steps before a divergence
MISSING = "<missing>"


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


def fmt_value(x: Any) -> str:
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

    def diff(self, logged: dict, replayed: dict, fast: bool = True) -> list[Diff]:
        """Every differing field (empty list: the records match). Fast when they match (`fast=False`
        skips the fast path: the tests check that both agree)."""
        if fast and self.exact and self._same_exact(logged, replayed):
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
        anything unusual (nested dicts, type changes) returns False and gets the full diff.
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
                    elif type(x) is bool:                # frozen_damper, frozen_control
                        if y is not x:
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
            lines.append(f"  {d.path}: logged {fmt_value(d.logged)}  replayed {fmt_value(d.replayed)}"
                         + (f"  (replayed - logged = {delta:.3g})" if delta is not None else ""))
        if len(self.diffs) > 8:
            lines.append(f"  ... and {len(self.diffs) - 8} more fields")
        lines.append("  input sample: " + ", ".join(f"{k}={fmt_value(self.sample.get(k))}" for k in SAMPLE_FIELDS))
        if self.before:
            head = "  " + f"{'step':>7} {'counter':>7}" + "".join(
                f"  {c + ' logged':>24} {c + ' replayed':>24}" for c in CONTEXT_COLUMNS)
            lines.append("  steps before (all matching):")
            lines.append(head)
            for step, counter, lg, rp in self.before:
                lines.append("  " + f"{step:>7} {counter:>7}" + "".join(
                    f"  {fmt_value(lg.get(c)):>24} {fmt_value(rp.get(c)):>24}" for c in CONTEXT_COLUMNS))
        return "\n".join(lines)
