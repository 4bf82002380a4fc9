"""log.backend=foxglove (issue 13): foxglove-sdk's compiled MCAP writer behind McapLog. Guards: what it
writes reads back with mrd's own tolerant readers (messages, attachments, metadata, the close event),
across a rotation, and a file cut mid-way still yields its complete chunks."""
from __future__ import annotations

import pytest

pytest.importorskip("foxglove")

from mrd.log.format import LogError  # noqa: E402
from mrd.log.reader import LogReadReport, iter_log, read_attachments, read_metadata  # noqa: E402
from mrd.log.writer import McapLog  # noqa: E402

SAMPLE = {"counter": 1, "z_def_m": 0.1, "v_def_mps": -0.2, "f_d_n": 900.0, "z_s_m": 0.01, "dz_s_mps": 0.1,
          "i_meas_a": 1.5}
T0 = 1_700_000_000_000_000_000


def test_foxglove_backend_writes_what_the_readers_read(tmp_path):
    log = McapLog(tmp_path, "fg", backend="foxglove", chunk_size=4096, attachments=[("a.txt", "hello", "text/plain")],
                  config={"log.backend": "foxglove"})
    for i in range(3000):
        log.write("/controller/sample", dict(SAMPLE, counter=i % 16), T0 + i * 1_000_000)
    log.add_metadata("extra", {"k": 1})
    st = log.close()
    assert st.written == 3001 and st.dropped == 0 and st.error is None      # + the close event
    rep = LogReadReport()
    msgs = list(iter_log(log.path, report=rep))
    assert rep.complete and rep.topics == {"/controller/sample": 3000, "/events": 1}
    assert [m for t, _, m in msgs if t == "/controller/sample"][7]["counter"] == 7
    assert msgs[5][1] == T0 + 5_000_000
    assert {a.name for a in read_attachments(log.path)} == {"a.txt", "config.json"}
    assert {"mrd.run", "extra", "mrd.log_close"} <= set(read_metadata(log.path))


def test_foxglove_backend_rotates_and_a_cut_file_keeps_its_complete_chunks(tmp_path):
    log = McapLog(tmp_path, "fg", backend="foxglove", chunk_size=4096)
    for i in range(2000):
        log.write("/controller/sample", dict(SAMPLE, counter=i % 16), T0 + i)
    log.rotate("fg-001")
    for i in range(1000):
        log.write("/controller/sample", dict(SAMPLE, counter=i % 16), T0 + 10_000 + i)
    log.close()
    n = [sum(1 for t, _, _ in iter_log(p) if t == "/controller/sample") for p in log.paths]
    assert n == [2000, 1000]
    data = log.paths[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    rep = LogReadReport()
    got = sum(1 for _ in iter_log(cut, report=rep))
    assert rep.truncated and 500 < got < 2000


def test_an_unknown_backend_is_a_one_line_error(tmp_path):
    with pytest.raises(LogError, match="log backend 'rust' must be 'mcap' or 'foxglove'"):
        McapLog(tmp_path, "x", backend="rust")
