"""Start-up steps both daemons share: the run folder, the run's MCAP log, the bus.

`logs/<run-id>/` is the run folder convention of every tool (`log.folder`, `log.run_id`, or an explicit
`--log-dir`). Each helper turns its failure into the project's one-line errors: an unusable log folder is
an InputError (exit 2), a bus that cannot be opened a BusOpenError (exit 3), and nothing opened before
the failure is left behind.
"""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from mrd import cli
from mrd.backend import BackendError
from mrd.config import Check, Param
from mrd.live import live_params

# shortest periodic rotation: a new file every loop turn (log.rotate_minutes = 1e-9) would fill a disk
# with empty files; 0.004 min = 0.24 s is the shortest the tests use
MIN_ROTATE_MINUTES = 0.004


def default_run_id() -> str:
    """UTC time stamp, e.g. 20261213T070714Z: sorts by time, no characters a shell or a file system minds."""
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def run_folder(log_dir: str | None, cfg) -> Path:
    """`--log-dir` if given, else `<log.folder>/<log.run_id or a time stamp>`."""
    if log_dir:
        return Path(log_dir)
    return Path(cfg["log.folder"]) / (cfg["log.run_id"] or default_run_id())


def open_run_log(log_dir: str | None, cfg, name: str, **mcap_kw):
    """The process's McapLog in its run folder, or None when `log.enabled` is false.

    With `live.port` set, the log comes wrapped in an mrd.live.LiveTee (same interface) that also serves
    the live topics to Foxglove; LiveError (exit 2) when the port cannot be served.
    """
    from mrd.live import LiveError, open_live
    from mrd.log.format import LogError
    import logging
    import platform

    from mrd.log.shmlog import SHM_BACKENDS, ShmLog
    from mrd.log.shmring import supported as shm_supported
    from mrd.log.writer import McapLog

    if not cfg["log.enabled"]:
        if cfg["live.port"]:
            raise LiveError("live.port needs log.enabled=true: the live view serves the log's stream")
        return None
    folder = run_folder(log_dir, cfg)
    try:
        backend = cfg["log.backend"]
        if backend in SHM_BACKENDS and not shm_supported():
            # the ring relies on x86-64 store ordering: elsewhere the same writer runs on a thread
            logging.getLogger("mrd.log").warning(
                "log.backend=%s needs an x86-64 CPU (this is %s): writing with the %s writer on a thread "
                "instead", backend, platform.machine(), SHM_BACKENDS[backend])
            backend = SHM_BACKENDS[backend]
        if backend in SHM_BACKENDS:       # a shared-memory ring drained by a logger process (mrd.log.shmlog)
            # the ring's producer on the hot path's backend (mrd.log.ringc; docs/backend.md)
            sink = ShmLog(folder, name, config=cfg.as_dict(), run_id=folder.name, backend=backend,
                          ring_kib=cfg["log.shm_ring_kib"], nice=cfg["log.shm_nice"], sched=cfg["log.shm_sched"],
                          ring_backend=cfg["core.backend"], **mcap_kw)
        else:
            sink = McapLog(folder, name, config=cfg.as_dict(), run_id=folder.name, backend=backend, **mcap_kw)
    except LogError as e:
        raise cli.InputError(str(e)) from None
    except BackendError as e:          # MRD_BACKEND=compiled where the log ring's twin is not built
        raise cli.UsageError(str(e)) from None
    try:
        # the log itself unless live.port is set (mrd.live); the topics follow the run's vehicle kind
        return open_live(cfg, name, sink, (mcap_kw.get("metadata") or {}).get("vehicle", "quarter"))
    except BaseException:
        sink.discard()                      # a failed start leaves nothing behind (a retry is the same start)
        raise


def open_bus_for(spec: str | None, receive_ids, sink=None):
    """open_bus(spec) (kernel receive filters on receive_ids only with receive_filter=true in the spec);
    on failure an already opened log is discarded (its files deleted) before the error propagates, so
    a retry with the same log.run_id starts clean."""
    from mrd.wire.bus import open_bus

    try:
        return open_bus(spec, receive_ids=receive_ids)
    except Exception:
        if sink is not None:
            sink.discard()
        raise


def full_car_refusals(cfg, logger) -> None:
    """What the full car's daemons do not do yet, said at start-up (docs/fullcar.md, "State of the work"):
    the compiled receive path and the spin window refused by name, the log's rotation said not to happen."""
    if cfg["bus.receive"] == "compiled":
        raise cli.UsageError("bus.receive = compiled: the full car reads the bus with python-can's recv (the "
                             "compiled receive path is the quarter car's); use auto or python")
    if "timing.spin_us" in cfg and cfg["timing.spin_us"]:
        raise cli.UsageError(f"timing.spin_us = {cfg['timing.spin_us']:g}: the spin window is the quarter car's "
                             "controller's; the full car's controller sleeps until each frame. Set timing.spin_us = 0")
    if cfg["log.rotate_minutes"]:
        logger.info("the full car's log does not rotate (log.rotate_minutes and SIGHUP are the quarter car's): "
                    "one file for the run")


def check_output_file(path: str | None, option: str) -> None:
    """Make sure an output file written at the end of a run can be written, before the run starts: its
    folder is created when missing (as --log-dir is); UsageError (exit 2) when that fails, when the
    folder is not writable, or when the path is a folder, a FIFO or a socket."""
    import os

    if not path:
        return
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise cli.UsageError(f"{option} {path} is a folder; give a file name")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise cli.UsageError(f"{option} {path}: cannot create its folder {parent} ({e.strerror or e}); "
                             "choose another path") from None
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise cli.UsageError(f"{option} {path} is not writable; choose another path")
    import stat
    if p.exists() and (stat.S_ISFIFO(p.stat().st_mode) or stat.S_ISSOCK(p.stat().st_mode)):
        # writing the file at the end of a run would block on a FIFO with no reader, for good
        raise cli.UsageError(f"{option} {path} is a FIFO or socket, not a file; give a file name")


def daemon_params(log_name: str, fifo_priority: int) -> list[Param]:
    """The bus, log and real-time keys both daemons declare (one definition, two schemas)."""
    return [
        Param("bus.spec", str, "", "", "bus to open (socketcan:vcan0, udp_multicast:239.74.163.2, virtual:name, "
              "interface:channel,opt=val); empty: $MRD_BUS, python-can configuration, or socketcan:vcan0"),
        Param("log.folder", str, "logs", "", f"folder of the run folders; {log_name}.mcap goes to <folder>/<run_id>/"),
        Param("log.run_id", str, "", "", "run folder name; empty: UTC time stamp"),
        Param("log.enabled", bool, True, "", f"write {log_name}.mcap"),
        Param("log.frames", bool, True, "", "log every CAN frame received and sent"),
        Param("log.backend", str, "shm-foxglove", "", "how the log is written: mcap (the Python writer on a thread of the "
              "daemon), foxglove (foxglove-sdk's compiled writer on that thread; MCAP sequence numbers per channel), "
              "shm or shm-foxglove (a shared-memory ring drained by a logger process writing with the one or the "
              "other; the default: least CPU and no GIL shared with the loop, docs/timing.md)",
              choices=("mcap", "foxglove", "shm", "shm-foxglove")),
        Param("log.shm_ring_kib", int, 8192, "KiB", "size of the shared-memory ring of log.backend=shm (8 MiB: about "
              "5 s of a controller's full log); a full ring drops and counts", min=64, max=1 << 20),
        Param("log.shm_nice", int, 5, "", "niceness of the logger process of log.backend=shm (it yields the cores "
              "to the loops; the ring holds what it has not written yet)", min=0, max=19),
        Param("log.shm_sched", str, "normal", "", "scheduling class of the logger process of log.backend=shm: normal "
              "(at log.shm_nice, the default) or idle (SCHED_IDLE: a waking loop always preempts it, which cuts the "
              "loops' tail latency, but it writes only on CPU time nothing else wants: on a machine busy with other "
              "work, even niced work, the ring fills and drops; for a dedicated rig, docs/timing.md)",
              choices=("normal", "idle")),
        Param("log.rotate_minutes", float, 60.0, "min", "start a new MCAP file this often (bounds the writer's index "
              "memory on long runs, about 17 MB per hour of file); 0: only on SIGHUP", min=0.0, max=1e6),
        Param("realtime.sched_fifo", bool, True, "", "ask for SCHED_FIFO (the default; where it is refused, one "
              "warning line, the normal scheduler, and the run's timing figures are marked not representative; "
              "a non-root user gets it with an rtprio limit, docs/realtime.md)"),
        Param("realtime.priority", int, fifo_priority, "", "SCHED_FIFO priority", min=1, max=99),
        Param("realtime.cpu", int, -1, "", "pin the process to this CPU (-1: no affinity)", min=-1, max=4095),
        Param("realtime.gc_freeze", bool, True, "", "freeze the heap after start-up and keep the cyclic GC out of "
              "the loop"),
        Param("realtime.switch_interval_us", float, 100.0, "us", "sys.setswitchinterval: the longest a thread waking "
              "from recv() waits for the GIL the log writer thread holds", min=5.0, max=5000.0),
        Param("core.backend", str, "auto", "", "hot path (the core or plant, the frame codec and the log ring's producer): auto (the "
              "compiled twins when built, else pure Python, said once on stderr), compiled (an error when not built) or "
              "python (the reference); the same bits either way (cores/twin.py, mrd/wire/compiled.py, mrd/log/ringc.py, "
              "docs/backend.md); "
              "--backend sets it", choices=("auto", "compiled", "python")),
        *live_params(),
    ]


def daemon_checks() -> list[Check]:
    """Rules over the shared daemon keys (see daemon_params)."""
    def rotate(v):
        if v != 0 and v < MIN_ROTATE_MINUTES:
            return f"is too short: use 0 (only on SIGHUP) or at least {MIN_ROTATE_MINUTES} minutes"
        return None

    def backend(v):
        from mrd.cores import twin
        from mrd.wire import compiled

        if v == "compiled" and not twin.compiled_available():
            return (f"is compiled but the compiled twin is not built ({twin.IMPORT_ERROR}): install gcc and "
                    "python3-dev and reinstall (make venv), or use auto or python")
        if v == "compiled" and not compiled.compiled_available():
            return (f"is compiled but the compiled codec ({compiled.MODULE}) is not built ({compiled.IMPORT_ERROR}): "
                    "install gcc and python3-dev and reinstall (make venv), or use auto or python")
        return None

    def ring_backend(v, log_backend):
        from mrd.log import ringc
        from mrd.log.shmlog import SHM_BACKENDS

        if v == "compiled" and log_backend in SHM_BACKENDS and not ringc.compiled_available():
            return (f"is compiled but the compiled log ring ({ringc.MODULE}) of log.backend={log_backend} is not "
                    f"built ({ringc.IMPORT_ERROR}): install gcc and python3-dev and reinstall (make venv), or use "
                    "auto or python")
        return None
    return [Check(("log.rotate_minutes",), rotate), Check(("core.backend",), backend),
            Check(("core.backend", "log.backend"), ring_backend), Check(("log.run_id",), run_id_problem)]


def run_id_problem(v: str) -> str | None:
    """Why `log.run_id` cannot name a run folder inside `log.folder`, or None: it is one plain name (no
    '/', not '.' or '..', so the run stays in log.folder), without NUL or other control characters."""
    if not v:
        return None
    if any(ord(c) < 32 or ord(c) == 127 for c in v):
        return "has a control character (NUL, newline, ...): use letters, digits, '-', '_' and '.'"
    if "/" in v or "\\" in v or v in (".", ".."):
        return ("is not a plain folder name: the run folder must stay inside log.folder (no '/', not "
                "'.' or '..'); use e.g. rig-2026-12-13")
    return None
