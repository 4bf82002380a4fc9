"""The compiled twin of the log's hand-off to its logger process (issue 13): `mrd.log._ringc`, built from
mrd/log/_ringc.c by setup.py (optional: without a compiler the package installs without it).

The pure-Python code stays the reference: `mrd.log.shmring.Producer.put` and `mrd.log.shmlog.pack_frame`.
`CompiledProducer` is a `Producer` whose `put` is one C call (the same record head, payload copy, wrap
handling, `limit`, "does it fit" rule and head published after the bytes) and which adds `put_frame`:
pack_frame and put in one C call, straight into the ring. Its position (`_pos`) lives in the C object,
so the reference `Producer.put` called on it (the C side does so itself for an argument it does not take:
not a plain int or bytes, out of range) continues exactly where the C put left off, and the other way
round; a new producer of either kind on the ring continues from its head word, as the reference does.
`put_frame` returns None for a Message value it does not pack (not a plain bool/int/float/str/bytes/
bytearray/None, a channel int beyond 64 bits...): the caller then runs pack_frame and put, so a frame
gives the same bytes, results and exceptions on either backend (tests/test_ringc.py).

`Writer(log, producer, ...)`: `ShmLog.write` itself in one C call, on the log's own attributes, lock and
methods (`_define`, `_reject`); an unusual call (other keywords, a `lossy` that is not a bool) goes to the
reference write (mrd.log.shmlog wires it; docs/backend.md).

Selection: `select(requested, stderr)`, mrd.backend's rules (MRD_BACKEND, the one notice); `ShmLog` takes
`ring_backend` (the daemons pass `core.backend`) and says which one runs (`ShmLog.ring_backend`).
"""
from __future__ import annotations

from pathlib import Path

from mrd import backend as _backend
from mrd.log.shmring import HEAD, HEADER_SIZE, KIND_FRAME, KIND_WRAP, REC, TAIL, Producer, Ring

MODULE = "mrd.log._ringc"


def _load():
    """(module, None) or (None, why not); a stale build is not used (mrd.backend.load_extension)."""
    mod, why = _backend.load_extension(MODULE, Path(__file__).with_name("_ringc.c"), "mrd/log/_ringc.c")
    if mod is not None and (REC.format, REC.size, KIND_WRAP) != ("<IHBBQQ", mod.REC_SIZE, mod.KIND_WRAP):
        # the record head the C side writes must be the reference's (pack_frame's "<dIBBB": tests/test_ringc.py)
        return None, "the ring's record layout changed in mrd/log/shmring.py: mrd/log/_ringc.c must follow it"
    return mod, why


_ringc, IMPORT_ERROR = _load()
_backend.register(MODULE, "compiled log ring", IMPORT_ERROR)


def compiled_available() -> bool:
    return _ringc is not None


def select(requested: str | None = None, stderr=None) -> str:
    """The ring producer's backend for a request (mrd.backend.select: the same rules and the one notice as the
    core's and the codec's twins)."""
    return _backend.select(requested, stderr, (MODULE,))


class CompiledProducer(Producer):
    """`Producer` with the put (and put_frame) of mrd.log._ringc; the same bytes, positions and results."""

    backend = "compiled"

    def __init__(self, ring: Ring) -> None:
        if _ringc is None:
            raise _backend.BackendError(f"the compiled log ring ({MODULE}) is not built ({IMPORT_ERROR})")
        self._c = _ringc.Producer(ring.mm, ring.capacity, HEADER_SIZE, HEAD, TAIL, KIND_FRAME)
        Producer.__init__(self, ring)                   # _pos = the head word, through the property below
        self._c.set_slow(Producer.put.__get__(self))   # the reference, for what the C side does not take
        self.put = self._c.put                          # instance attributes: prod.put(...) is the C call itself
        self.put_frame = self._c.put_frame

    @property
    def _pos(self) -> int:
        return self._c.pos

    @_pos.setter
    def _pos(self, value: int) -> None:
        self._c.pos = value


def Writer(log, producer: CompiledProducer, *args):
    """The C `ShmLog.write` of `log` (mrd.log.shmlog builds it with the callables the reference write uses:
    orjson.dumps and its default and option, pack_frame, encode_message, the time module, the reference write
    bound to `log` for unusual calls, and the kind and flag constants)."""
    return _ringc.Writer(log, producer._c, *args)


def make_producer(ring: Ring, backend: str) -> Producer:
    """The producer of `backend` ("python" or "compiled", as select() gives) on `ring`."""
    return CompiledProducer(ring) if backend == "compiled" else Producer(ring)


__all__ = ["CompiledProducer", "Writer", "IMPORT_ERROR", "MODULE", "compiled_available", "make_producer", "select"]
