"""mrd-sweep: many `mrd-sim` runs over configuration keys, scenarios and seeds, into one Parquet table.

    mrd-sweep --scenario iso-c --controller adaptive --grid adaptive.K=20,40,80 --grid adaptive.Lambda=2,5 \\
              --seeds 3 --out sweep.parquet                      # 18 runs on all local cores
    mrd-sweep --config sweep.toml                                 # the same from a file
    mrd-sweep ... --engine dask                                   # Dask LocalCluster on this machine
    mrd-sweep ... --engine dask --address tcp://scheduler:8786    # a Dask cluster
    mrd-sweep --replay-folder logs/ --out replays.parquet         # batch replay of every controller.mcap

Keys: any key of the controller's schema (`mrd-controller --print-config`, e.g. `adaptive.K`,
`baselines.c_sky_nspm`, `passive.current_a`), or `scenario.<path>` into the scenario table
(`scenario.duration_s`, `scenario.road.speed_kmh`, `scenario.road.class`, `scenario.params.m_s`,
`scenario.initial.z_s_m`, ...). `--grid KEY=V1,V2,...` takes every combination; `--random N` with
`--range KEY=LO:HI` draws N uniform samples instead (seeded by `--sample-seed`). `--seeds N` repeats
each run with road seeds 1..N (random roads; other roads ignore it).

Output: one row per run, with its run id, scenario, controller, seed, a column per swept key, every
metric of `mrd-sim --json`, `status` (ok or failed), `error`, `wall_s` and `engine`. The file is
rewritten atomically as runs finish (every few seconds), so an interrupted sweep keeps what it did;
started again with the same `--out`, it runs only the missing runs (`--retry-failed` re-runs failed ones).
Results do not depend on the engine: each run is a pure function of its spec (`run_one`).

Engines: `local` (default) is a process pool over the local cores. `dask` is Dask distributed: a
`LocalCluster` of `--workers` single-threaded worker processes bound to 127.0.0.1, or, with `--address`,
an existing scheduler (start one with `dask scheduler` and workers with `dask worker ADDRESS` on each
machine that has this package installed). Dask re-runs the tasks of a worker that dies. Dask rather than
Ray: pure-Python wheels that install wherever this package does (Ray ships large binary wheels that lag
new Pythons), a local cluster with no set-up, and task retry on worker loss built in.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import random
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from mrd import cli

PROG = "mrd-sweep"
ENGINES = ("local", "dask")
CHECKPOINT_S = 5.0
DASK_CONNECT_TIMEOUT_S = 20.0
MAX_RUNS = 100_000          # each distinct run is built once before anything runs (a few ms each)
SCALAR_METRICS_SKIP = ("damper_estimate", "damper_truth", "control_estimate", "control_truth", "damper_tracking",
                       "damper_timeline")
KIND_KEY = b"mrd-sweep.kind"          # Parquet schema metadata: "grid" or "replay"
KIND_NAME = {"grid": "a grid sweep", "replay": "a batch replay"}


@dataclass(frozen=True)
class RunSpec:
    scenario: str
    controller: str
    seed: int
    params: tuple[tuple[str, Any], ...]        # (key, value), sorted by key
    scenario_digest: str = ""                  # sha1 of a scenario file's text (an edited file is a new run)

    @property
    def run_id(self) -> str:
        parts = [self.scenario, self.controller, self.seed, list(self.params)]
        if self.scenario_digest:
            parts.append(self.scenario_digest)
        blob = json.dumps(parts, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]


def _scenario_digest(name: str) -> str:
    from cores.scenarios import BUILTIN

    if name in BUILTIN:
        return ""
    try:
        return hashlib.sha1(Path(name).read_bytes()).hexdigest()[:16]
    except OSError:
        return ""                       # validate() reports the missing file


def _parse_value(text: str) -> Any:
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    for conv in (int, float):
        try:
            v = conv(t)
            if isinstance(v, float) and not math.isfinite(v):
                raise cli.UsageError(f"value {text!r} is not finite")
            return v
        except ValueError:
            pass
    return t


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    grid: dict[str, list[Any]] = {}
    for it in items:
        if "=" not in it:
            raise cli.UsageError(f"--grid {it!r}: expected KEY=V1,V2,...")
        k, vs = it.split("=", 1)
        vals = [_parse_value(v) for v in vs.split(",") if v.strip()]
        if not k.strip() or not vals:
            raise cli.UsageError(f"--grid {it!r}: expected KEY=V1,V2,... with at least one value")
        if k.strip() in grid:
            raise cli.UsageError(f"--grid {k.strip()}: given twice; put all its values in one --grid")
        grid[k.strip()] = list(dict.fromkeys(vals))
    _check_grid_keys(grid)
    return grid


def _check_grid_keys(grid: dict) -> None:
    if "scenario.road.seed" in grid:
        raise cli.UsageError("--grid scenario.road.seed: the road seed is set by --seeds N (seeds 1..N); use that")
    if "controller.law" in grid:
        raise cli.UsageError("--grid controller.law: the controller is --controller NAME (repeatable), "
                             "which would win over it; use that")


def count_runs(scenarios, controllers, grid: dict, seeds: int, random_n: int = 0) -> int:
    n = len(scenarios) * len(controllers) * seeds * max(1, random_n)
    for vs in grid.values():
        n *= len(vs)
    return n


def check_size(scenarios, controllers, grid: dict, seeds: int, random_n: int = 0) -> int:
    """The number of runs, or UsageError when it exceeds MAX_RUNS (checked before anything is expanded)."""
    n = count_runs(scenarios, controllers, grid, seeds, random_n)
    if n > MAX_RUNS:
        raise cli.UsageError(f"{n} runs: more than {MAX_RUNS}; narrow the grid (or split it into several sweeps)")
    return n


def parse_ranges(items: list[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for it in items:
        try:
            k, r = it.split("=", 1)
            lo, hi = (float(x) for x in r.split(":"))
        except ValueError:
            raise cli.UsageError(f"--range {it!r}: expected KEY=LO:HI with numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise cli.UsageError(f"--range {it!r}: need finite LO <= HI")
        out[k.strip()] = (lo, hi)
    return out


def _set_path(d: dict, path: list[str], value: Any) -> None:
    for p in path[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ValueError(f"scenario.{'.'.join(path)}: {p!r} is not a table")
        d = nxt
    d[path[-1]] = value


def build(spec: RunSpec):
    """(Scenario, CoreConfig) of a run. Raises ScenarioError, ConfigError or ValueError naming the key."""
    import copy

    from tools.sim import controller_config
    from cores.scenarios import BUILTIN, load_scenario, scenario_from_dict
    from service.config import core_config

    base = load_scenario(spec.scenario)
    table = copy.deepcopy(BUILTIN[spec.scenario]) if spec.scenario in BUILTIN else tomllib.loads(
        Path(spec.scenario).read_text())
    overrides = []
    for k, v in spec.params:
        if k.startswith("scenario."):
            _set_path(table, k.split(".")[1:], v)
        else:
            overrides.append(f"{k}={v}")
    road = table.get("road", {})
    if isinstance(road, dict) and str(road.get("kind", "")).lower() in ("iso8608", "iso"):
        road["seed"] = spec.seed
    sc = scenario_from_dict(table, base.name, source=base.source)
    cfg = core_config(controller_config(None, overrides, spec.controller))
    return sc, cfg


def run_one(spec: RunSpec) -> dict:
    """One run of the sweep (in a worker): the row of the table. Never raises: a failure is a row."""
    from tools.sim import run

    row: dict[str, Any] = {"run_id": spec.run_id, "scenario": spec.scenario, "controller": spec.controller,
                           "seed": spec.seed, **{k: v for k, v in spec.params}}
    t0 = time.perf_counter()
    try:
        sc, cfg = build(spec)
        m = run(sc, cfg).metrics
        for k, v in m.items():
            if k in SCALAR_METRICS_SKIP:
                continue
            row[k] = float(v) if isinstance(v, (int, float)) and v is not None else None
        for name, key in (("damper_estimate", "theta_hat"), ("control_estimate", "W_hat")):
            v = m.get(name)
            vals = list(v.values()) if isinstance(v, dict) else list(v or [])
            for i, x in enumerate(vals):
                row[f"{key}_{i}"] = float(x)
        row["status"], row["error"] = "ok", ""
    except Exception as e:          # a failed run is recorded and the sweep goes on
        row["status"], row["error"] = "failed", f"{type(e).__name__}: {e}"
    row["wall_s"] = round(time.perf_counter() - t0, 4)
    return row


def expand(scenarios, controllers, grid: dict, seeds: int, random_n: int = 0, ranges: dict | None = None,
           sample_seed: int = 0) -> list[RunSpec]:
    if random_n:
        rnd = random.Random(sample_seed)
        points = [tuple(sorted((k, rnd.uniform(lo, hi)) for k, (lo, hi) in (ranges or {}).items()))
                  for _ in range(random_n)]
        if grid:
            points = [tuple(sorted(p + g)) for p in points
                      for g in (tuple(zip(grid, combo)) for combo in itertools.product(*grid.values()))]
    else:
        points = [tuple(sorted(zip(grid, combo))) for combo in itertools.product(*grid.values())] if grid else [()]
    controllers = [c.strip().lower() for c in controllers]
    digests = {s: _scenario_digest(s) for s in scenarios}
    return [RunSpec(s, c, seed, p, digests[s]) for s in scenarios for c in controllers for p in points
            for seed in range(1, seeds + 1)]


def validate(specs: list[RunSpec]) -> None:
    """Every distinct scenario / key / value builds before anything runs (exit 2 otherwise)."""
    from mrd.config import ConfigError
    from cores.scenarios import ScenarioError

    seen = set()
    for s in specs:
        sig = (s.scenario, s.controller, s.params)
        if sig in seen:
            continue
        seen.add(sig)
        try:
            build(s)
        except (ConfigError, ScenarioError, ValueError, OSError, tomllib.TOMLDecodeError) as e:
            raise cli.UsageError(f"run {s.controller} on {s.scenario} with {dict(s.params)}: {e}") from None


# ------------------------------------------------------------------------------------------ table I/O
def table_kind(path: Path) -> str | None:
    """"grid" or "replay" for a table this tool wrote, None when `path` does not exist; UsageError for a file
    that is not a readable Parquet table of mrd-sweep (it is left alone)."""
    if not path.exists():
        return None
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except Exception as e:
        raise cli.UsageError(f"{path}: not a readable Parquet file ({e}); move it away or pick another --out") from None
    kind = (schema.metadata or {}).get(KIND_KEY, b"").decode() or None
    names = set(schema.names)
    if kind is None and {"run_id", "status"} <= names:        # written before the kind was recorded
        kind = "replay" if "log" in names else "grid" if {"scenario", "controller", "seed"} <= names else None
    if kind not in KIND_NAME:
        raise cli.UsageError(f"{path}: a Parquet file but not a mrd-sweep table (columns "
                             f"{', '.join(sorted(names)[:6])}); move it away or pick another --out")
    return kind


def read_table(path: Path, kind: str = "grid") -> list[dict]:
    """The rows of an existing table of `kind` (UsageError for another kind or a foreign file)."""
    have = table_kind(path)
    if have is None:
        return []
    if have != kind:
        raise cli.UsageError(f"--out {path}: holds the table of {KIND_NAME[have]}, not {KIND_NAME[kind]}; "
                             "pick another --out")
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path).to_pylist()
    except Exception as e:
        raise cli.UsageError(f"{path}: not a readable Parquet file ({e}); move it away or pick another --out") from None


def check_writable(path: Path) -> None:
    """The table's temporary file can be created next to it (before any run, not after an hour)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb"):
            pass
        tmp.unlink()
    except OSError as e:
        raise cli.UsageError(f"--out {path}: cannot write {tmp.name} there ({e.strerror}); "
                             "pick a writable folder") from None


def write_table(path: Path, rows: list[dict], kind: str = "grid") -> None:
    """Atomically (temporary file, then rename) write the rows, columns in a stable order."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    lead = ["run_id", "scenario", "controller", "seed", "status", "error"]
    keys = lead + sorted({k for r in rows for k in r} - set(lead))
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals) \
                and any(isinstance(v, float) for v in vals):
            vals = [None if v is None else float(v) for v in vals]
        elif not all(v is None or isinstance(v, type(next((x for x in vals if x is not None), ""))) for v in vals):
            vals = [None if v is None else str(v) for v in vals]
        cols[k] = vals
    table = pa.table(cols).replace_schema_metadata({KIND_KEY: kind.encode()})
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------ engines
def local_map(fn, items, workers: int | None, on_result: Callable[[dict], None]) -> None:
    """fn over items in a local process pool; on_result(row) as each finishes."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    items = list(items)
    if not items:
        return
    with ProcessPoolExecutor(max_workers=min(workers or os.cpu_count() or 1, len(items))) as ex:
        futs = [ex.submit(fn, it) for it in items]
        try:
            for f in as_completed(futs):
                on_result(f.result())
        except BaseException:           # Ctrl-C or a failing callback: do not run the rest of the queue
            for f in futs:
                f.cancel()
            raise


def dask_map(fn, items, workers: int | None, on_result: Callable[[dict], None], address: str | None = None,
             on_client: Callable | None = None) -> None:
    """fn over items on Dask distributed: an existing scheduler at `address`, or a LocalCluster of
    single-threaded worker processes on 127.0.0.1. A task whose worker dies is re-run elsewhere."""
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if not address:
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=40)
    try:
        client = Client(address or cluster, timeout=f"{DASK_CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as e:
        if cluster is not None:
            cluster.close()
        raise cli.UsageError(f"--address {address or 'LocalCluster'}: cannot reach the Dask scheduler ({e}); "
                             "start `dask scheduler` there, or drop --address for a local cluster") from None
    try:
        if on_client is not None:
            on_client(client)
        for f in as_completed(client.map(fn, items, pure=False, retries=2)):
            on_result(f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass
class Sweep:
    out: Path
    rows: dict[str, dict] = field(default_factory=dict)
    _last_write: float = 0.0

    def add(self, row: dict) -> None:
        self.rows[row["run_id"]] = row
        now = time.monotonic()
        if now - self._last_write >= CHECKPOINT_S:
            self.flush()

    def flush(self) -> None:
        if not self.rows and not self.out.exists():
            return                      # nothing ran: leave no empty table behind
        write_table(self.out, sorted(self.rows.values(), key=lambda r: r["run_id"]))
        self._last_write = time.monotonic()


def sweep(specs: list[RunSpec], out: Path, engine: str = "local", workers: int | None = None,
          address: str | None = None, retry_failed: bool = False, progress: Callable | None = None,
          on_client: Callable | None = None) -> tuple[Sweep, int]:
    """Run the specs not already in `out` (resumable); returns the sweep and how many ran now."""
    sw = Sweep(out)
    for r in read_table(out):
        sw.rows[r["run_id"]] = r
    done = {rid for rid, r in sw.rows.items() if r.get("status") == "ok" or (r.get("status") and not retry_failed)}
    todo = [s for s in specs if s.run_id not in done]
    n = [0]

    def on_row(row):
        row["engine"] = engine
        sw.add(row)
        n[0] += 1
        if progress:
            progress(n[0], len(todo), row)

    try:
        if todo:
            if engine == "dask":
                dask_map(run_one, todo, workers, on_row, address, on_client)
            else:
                local_map(run_one, todo, workers, on_row)
    finally:
        sw.flush()                      # an interrupted sweep keeps every finished run
    return sw, len(todo)


# ------------------------------------------------------------------------------------------ figures, replay
def plot(rows: list[dict], metric: str, x: str, y: str, path: Path) -> Path:
    """Heat map of `metric` (mean over seeds and other keys) over two swept keys."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r.get("status") == "ok" and r.get(metric) is not None]
    xs = sorted({r[x] for r in ok})
    ys = sorted({r[y] for r in ok})
    grid = np.full((len(ys), len(xs)), np.nan)
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            vals = [r[metric] for r in ok if r[x] == xv and r[y] == yv]
            if vals:
                grid[j, i] = float(np.mean(vals))
    fig, ax = plt.subplots(figsize=(1.1 * len(xs) + 3, 0.7 * len(ys) + 2.2))
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    for j in range(len(ys)):
        for i in range(len(xs)):
            if not np.isnan(grid[j, i]):
                ax.text(i, j, f"{grid[j, i]:.4g}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_title(f"{metric} (mean over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def replay_one(path: str) -> dict:
    """Replay one controller log and compare (a worker task): the row of the batch-replay table."""
    from tools import core_replay as rp

    t0 = time.perf_counter()
    row: dict[str, Any] = {"run_id": hashlib.sha1(path.encode()).hexdigest()[:16], "log": path}
    try:
        res = rp.replay(Path(path))
        row.update(status="ok" if res.matched and not res.truncated else "mismatch", steps=res.steps,
                   matched=bool(res.matched), truncated=bool(res.truncated),
                   first_divergence=(res.first.step if res.first is not None else None), error="")
    except Exception as e:
        row.update(status="failed", error=f"{type(e).__name__}: {e}")
    row["wall_s"] = round(time.perf_counter() - t0, 4)
    return row


# ------------------------------------------------------------------------------------------ CLI
def build_parser():
    p = cli.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--config", type=Path, default=None, help="sweep file (TOML): keys scenario, controller "
                   "(strings or lists), grid (table KEY = [values]), seeds, engine, address, workers, out")
    p.add_argument("--scenario", action="append", default=[], help="built-in scenario or a scenario TOML file "
                   "(repeatable; default bump)")
    p.add_argument("--controller", action="append", default=[], help="controller (repeatable; default adaptive)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...", help="swept key (repeatable)")
    p.add_argument("--random", type=int, default=0, metavar="N", help="N random samples of the --range keys")
    p.add_argument("--range", dest="ranges", action="append", default=[], metavar="KEY=LO:HI")
    p.add_argument("--sample-seed", type=int, default=0, help="seed of the --random samples")
    p.add_argument("--seeds", type=int, default=None, help="road seeds 1..N per run (default 1)")
    p.add_argument("--engine", choices=ENGINES, default=None, help="local (process pool, default) or dask")
    p.add_argument("--address", default=None, help="Dask scheduler address (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all CPUs)")
    p.add_argument("--out", type=Path, default=None, help="Parquet table (resumed if it exists)")
    p.add_argument("--retry-failed", action="store_true", help="re-run the runs recorded as failed")
    p.add_argument("--plot", nargs=3, metavar=("METRIC", "XKEY", "YKEY"), default=None,
                   help="write a heat map of METRIC over two swept keys next to --out (default: the first two "
                        "grid keys and peak_body_displacement_m, when there are two)")
    p.add_argument("--replay-folder", type=Path, default=None, help="batch replay: every controller*.mcap "
                   "under this folder, replayed and compared, one row each")
    p.add_argument("--dry-run", action="store_true", help="list the runs and exit")
    return p


def _load_file(a) -> dict:
    """Fill the options not given on the command line from --config; returns the file's grid (KEY -> values).
    Every value is type-checked here: a wrong type is one line naming the key."""
    if a.config is None:
        return {}
    try:
        d = tomllib.loads(a.config.read_text())
    except FileNotFoundError:
        raise cli.UsageError(f"--config {a.config}: not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as e:
        raise cli.UsageError(f"--config {a.config}: not a readable TOML file ({e})") from None
    known = {"scenario", "controller", "grid", "seeds", "engine", "address", "workers", "out"}
    bad = sorted(set(d) - known)
    if bad:
        raise cli.UsageError(f"--config {a.config}: unknown key {bad[0]!r} (known: {', '.join(sorted(known))})")

    def fail(key, want):
        raise cli.UsageError(f"--config {a.config}: {key} must be {want}, not {d[key]!r}" if key in d else
                             f"--config {a.config}: {key} must be {want}")

    def strings(key):
        v = d.get(key, [])
        v = [v] if isinstance(v, str) else v
        if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
            fail(key, "a string or a list of strings")
        return v

    def integer(key):
        v = d.get(key)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool)):
            fail(key, "an integer")
        return v

    def string(key):
        v = d.get(key)
        if v is not None and not isinstance(v, str):
            fail(key, "a string")
        return v

    a.scenario = a.scenario or strings("scenario")
    a.controller = a.controller or strings("controller")
    seeds, workers = integer("seeds"), integer("workers")
    a.seeds = a.seeds if a.seeds is not None else seeds
    a.workers = a.workers if a.workers is not None else workers
    a.engine = a.engine or string("engine")
    a.address = a.address or string("address")
    out = string("out")
    a.out = a.out or (Path(out) if out else None)
    g = d.get("grid", {})
    if not isinstance(g, dict):
        fail("grid", "a table of KEY = [values]")
    grid = {}
    for k, vs in g.items():
        vs = vs if isinstance(vs, list) else None
        if not vs or not all(isinstance(v, (str, int, float, bool)) for v in vs):
            raise cli.UsageError(f"--config {a.config}: grid {k!r} must be a non-empty list of numbers, strings or "
                                 f"booleans, not {g[k]!r}")
        for v in vs:
            if isinstance(v, float) and not math.isfinite(v):
                raise cli.UsageError(f"--config {a.config}: grid {k!r}: value {v!r} is not finite")
        grid[k] = list(dict.fromkeys(vs))
    return grid


def _metric_columns(spec: RunSpec) -> list[str]:
    """The numeric metric columns of a run (from a 10 ms run of `spec`), for --plot's check."""
    params = tuple(sorted(dict(spec.params, **{"scenario.duration_s": 0.01}).items()))
    row = run_one(RunSpec(spec.scenario, spec.controller, spec.seed, params, spec.scenario_digest))
    skip = {"run_id", "scenario", "controller", "seed", "status", "error", "wall_s", *dict(spec.params)}
    return sorted(k for k, v in row.items() if k not in skip and isinstance(v, float))


def _need_extras() -> None:
    try:
        import distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as e:
        raise cli.UsageError(f"mrd-sweep needs the 'sweep' extra ({e.name} is missing): "
                             "pip install 'mr-damper-hil[sweep]' (make run/test install it)") from None


def _main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    _need_extras()
    file_grid = _load_file(a)
    a.seeds = 1 if a.seeds is None else a.seeds
    engine = a.engine or "local"
    if engine not in ENGINES:
        raise cli.UsageError(f"engine must be one of {', '.join(ENGINES)}, not {engine!r}")
    if a.address and engine != "dask":
        raise cli.UsageError("--address needs --engine dask")
    if a.workers is not None and not (1 <= a.workers <= 1024):
        raise cli.UsageError("--workers must be 1-1024")
    if not (1 <= a.seeds <= 10000):
        raise cli.UsageError("--seeds must be 1-10000")
    if a.out is None:
        raise cli.UsageError("--out FILE.parquet is needed (the results table)")
    if a.out.suffix != ".parquet":
        raise cli.UsageError(f"--out {a.out}: the table is Parquet; name it *.parquet")
    if not a.out.parent.exists():
        raise cli.UsageError(f"--out {a.out}: folder {a.out.parent} does not exist")
    if a.out.is_dir():
        raise cli.UsageError(f"--out {a.out}: is a folder; give the table's file name")
    if not os.access(a.out.parent, os.W_OK):
        raise cli.UsageError(f"--out {a.out}: folder {a.out.parent} is not writable")
    if a.random < 0:
        raise cli.UsageError("--random N must be >= 0")
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()

    def progress(i, n, row):
        bad = "" if row.get("status") in ("ok", None) else f" ({row['status']}: {row.get('error', '')[:80]})"
        if tty:
            print(f"\r{PROG}: {i}/{n} runs, {time.perf_counter() - t0:.0f} s{bad}   ", end="", file=sys.stderr,
                  flush=True)
        elif bad or i == n or i % max(1, n // 10) == 0:
            print(f"{PROG}: {i}/{n} runs, {time.perf_counter() - t0:.0f} s{bad}", file=sys.stderr, flush=True)

    if a.replay_folder is not None:
        extra = [o for o, v in (("--grid", a.grid or file_grid), ("--random", a.random), ("--range", a.ranges),
                                ("--scenario", a.scenario), ("--controller", a.controller), ("--plot", a.plot),
                                ("--retry-failed", a.retry_failed), ("--dry-run", a.dry_run)) if v]
        if extra:
            raise cli.UsageError(f"--replay-folder replays logs as they are; it takes no {extra[0]}")
        if not a.replay_folder.is_dir():
            raise cli.UsageError(f"--replay-folder {a.replay_folder}: does not exist or is not a folder")
        table_kind(a.out) in (None, "replay") or read_table(a.out, "replay")      # refuses another kind
        check_writable(a.out)
        logs = sorted(str(p) for p in a.replay_folder.rglob("controller*.mcap"))
        if not logs:
            raise cli.UsageError(f"--replay-folder {a.replay_folder}: no controller*.mcap under it")
        rows = []
        on_row = lambda r: (rows.append(dict(r, engine=engine)), progress(len(rows), len(logs), r))  # noqa: E731
        (dask_map if engine == "dask" else local_map)(replay_one, logs, a.workers, on_row,
                                                        *((a.address,) if engine == "dask" else ()))
        rows.sort(key=lambda r: r["log"])
        write_table(a.out, rows, "replay")
        if tty:
            print(file=sys.stderr)
        print(f"{'log':<60} {'status':<9} {'steps':>7}  first divergence")
        for r in rows:
            print(f"{r['log'][-60:]:<60} {r['status']:<9} {r.get('steps') or 0:>7}  "
                  f"{r.get('first_divergence') if r.get('first_divergence') is not None else r.get('error', '')}")
        bad = sum(r["status"] != "ok" for r in rows)
        print(f"{PROG}: {len(rows)} logs replayed, {bad} not matching; table {a.out}")
        return 0 if bad == 0 else 1

    scenarios = a.scenario or ["bump"]
    controllers = a.controller or ["adaptive"]
    grid = dict(file_grid, **parse_grid(a.grid))      # a key on the command line wins over the file's
    _check_grid_keys(grid)
    ranges = parse_ranges(a.ranges)
    if a.random and not ranges:
        raise cli.UsageError("--random N needs at least one --range KEY=LO:HI")
    if ranges and not a.random:
        raise cli.UsageError("--range needs --random N")
    both = sorted(set(grid) & set(ranges))
    if both:
        raise cli.UsageError(f"{both[0]}: in both --grid and --range; sweep it one way")
    check_size(scenarios, controllers, grid, a.seeds, a.random)
    plot_args = a.plot or (("peak_body_displacement_m", *list(grid)[:2]) if len(grid) >= 2 else None)
    if plot_args:
        metric, x, y = plot_args
        if x not in grid and x not in ranges or y not in grid and y not in ranges or x == y:
            raise cli.UsageError(f"--plot: {x} and {y} must be two different swept keys")
    specs = expand(scenarios, controllers, grid, a.seeds, a.random, ranges, a.sample_seed)
    validate(specs)
    if plot_args:
        metrics = _metric_columns(specs[0])
        if plot_args[0] not in metrics:
            raise cli.UsageError(f"--plot: {plot_args[0]!r} is not a metric (known: {', '.join(metrics)})")
    kind = table_kind(a.out)
    if kind not in (None, "grid"):
        read_table(a.out, "grid")               # refuses another kind, one line
    check_writable(a.out)
    if a.dry_run:
        for s in specs:
            print(s.run_id, s.scenario, s.controller, s.seed, dict(s.params))
        print(f"{PROG}: {len(specs)} runs")
        return 0
    try:
        sw, ran = sweep(specs, a.out, engine, a.workers, a.address, a.retry_failed, progress)
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; the finished runs are in {a.out}: run the same command again to resume",
              file=sys.stderr)
        raise
    if tty:
        print(file=sys.stderr)
    wanted = {s.run_id for s in specs}
    rows = [r for r in sw.rows.values() if r["run_id"] in wanted]
    failed = sum(r.get("status") != "ok" for r in rows)
    print(f"{PROG}: {len(specs)} runs ({ran} run now, {len(specs) - ran} already in {a.out}), {failed} failed, "
          f"{time.perf_counter() - t0:.1f} s, engine {engine}; table {a.out}")
    if plot_args:
        metric, x, y = plot_args
        p = plot(rows, metric, x, y, a.out.with_suffix(f".{metric}.png"))
        print(f"{PROG}: figure {p}")
    return 0 if failed == 0 else 1


def main(argv: list[str] | None = None) -> int:
    return cli.call_cli(_main, PROG, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
