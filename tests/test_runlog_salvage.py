"""Crashed-run logs: files cut at any byte, zero-filled tails, corrupt chunks, foreign layouts.

The expected content of every cut file is worked out independently of tools.runlog: the full
file's records are walked by hand and chunks are decoded with the stock ``mcap`` parsers, so
"what survives a cut at byte N" is every record that ends at or before N.
"""

from __future__ import annotations

import io
import random
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

# `.venv/bin/pytest` puts tests/ on sys.path, not the repository root that holds `tools`.
_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from mcap.data_stream import ReadDataStream  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Attachment, Chunk, Message, Metadata  # noqa: E402
from mcap.stream_reader import breakup_chunk  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

from tools.runlog import (  # noqa: E402
    McapWriter,
    SalvageError,
    iter_messages,
    read_attachments,
    read_metadata,
    read_summary,
    salvage,
)

MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Rec:
    opcode: int
    start: int
    end: int
    messages: list[Message] = field(default_factory=list)  # for chunks and bare messages
    payload: Any = None  # Attachment / Metadata for those records


def walk(data: bytes) -> list[Rec]:
    """Top-level records of a complete file, up to and including DataEnd (opcode 0x0F)."""
    out = []
    pos = len(MAGIC)
    while True:
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        rec = Rec(opcode, pos, pos + 9 + length)
        stream = ReadDataStream(io.BytesIO(data[pos + 9 : rec.end]))
        if opcode == 0x06:
            rec.messages = [
                r for r in breakup_chunk(Chunk.read(stream), validate_crc=True) if isinstance(r, Message)
            ]
        elif opcode == 0x05:
            rec.messages = [Message.read(stream, length)]
        elif opcode == 0x09:
            rec.payload = Attachment.read(stream)
        elif opcode == 0x0C:
            rec.payload = Metadata.read(stream)
        out.append(rec)
        pos = rec.end
        if opcode == 0x0F:
            return out


def topic_of(data: bytes) -> dict[int, str]:
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    return {cid: ch.topic for cid, ch in summary.channels.items()}


def write_run(finish: bool = True) -> bytes:
    """A run with many small chunks, interleaved attachments/metadata and a late channel."""
    rng = random.Random(42)
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=1500, chunk_span_ns=40_000_000)
    schema = w.add_schema("fsw.Frame", "jsonschema", b"{}")
    channels = [
        w.add_channel(t, "json", schema, {"n": str(i)}) for i, t in enumerate(["/att", "/rates", "/cmd"])
    ]
    for i in range(700):
        t = 10**9 + i * 1_000_000 + rng.randrange(-3_000_000, 3_000_000)
        w.add_message(channels[i % 3], t, rng.randbytes(rng.randrange(0, 80)))
        if i == 120:
            w.add_attachment("gains.yaml", "text/yaml", b"kp: 1.5\n" * 20, log_time=t)
        if i == 400:
            channels.append(w.add_channel("/late", "json", 0))
            w.add_metadata("scenario", {"name": "gust", "seed": "42"})
        if i == 550:
            w.add_attachment("core.txt", "text/plain", rng.randbytes(700))
    w.add_metadata("end", {"ok": "1"})
    if finish:
        w.finish()
    else:
        w.flush()
    return buf.getvalue()


@pytest.fixture(scope="module")
def run_data() -> bytes:
    return write_run()


def expected_after_cut(records: list[Rec], topics: dict[int, str], cut: int) -> dict[str, Any]:
    intact = [r for r in records if r.end <= cut]
    messages = [
        (topics[m.channel_id], m.sequence, m.log_time, m.publish_time, m.data)
        for r in intact
        for m in r.messages
    ]
    torn_from = max((r.end for r in intact), default=len(MAGIC)) if cut >= len(MAGIC) else 0
    return {
        "messages": messages,
        "chunks": sum(1 for r in intact if r.opcode == 0x06),
        "attachments": {r.payload.name: r.payload.data for r in intact if r.opcode == 0x09},
        "metadata": {r.payload.name: r.payload.metadata for r in intact if r.opcode == 0x0C},
        "complete": bool(records) and records[-1].end <= cut,
        "dropped": 0 if records[-1].end <= cut else cut - torn_from,
    }


def cut_offsets(data: bytes, records: list[Rec]) -> list[int]:
    rng = random.Random(7)
    offsets = {0, 1, 7, 8, 9, 12, 16, 20, len(data) - 1, len(data) - 8, len(data) - 37, len(data)}
    for r in records:
        offsets |= {r.start, r.start + 1, (r.start + r.end) // 2}
        if r.opcode != 0x07:  # message indexes are many and carry nothing salvage keeps
            offsets |= {r.start - 1, r.start + 9, r.end - 1}
    offsets |= {rng.randrange(len(data)) for _ in range(40)}
    return sorted(o for o in offsets if 0 <= o <= len(data))


def stock_read(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "salvaged file has no summary"
        messages = [
            (ch.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _s, ch, m in reader.iter_messages(log_time_order=False)
        ]
        return {
            "messages": messages,
            "stats": summary.statistics,
            "chunk_indexes": summary.chunk_indexes,
            "attachments": {a.name: a.data for a in reader.iter_attachments()},
            "metadata": {m.name: m.metadata for m in reader.iter_metadata()},
            "channels": {c.topic for c in summary.channels.values()},
        }


# ---------------------------------------------------------------------------- cuts everywhere


def test_salvage_and_reader_agree_on_every_cut(tmp_path: Path, run_data: bytes) -> None:
    records = walk(run_data)
    topics = topic_of(run_data)
    assert sum(r.opcode == 0x06 for r in records) > 15
    offsets = cut_offsets(run_data, records)
    assert len(offsets) > 150
    for cut in offsets:
        src = tmp_path / "cut.mcap"
        dst = tmp_path / "fixed.mcap"
        src.write_bytes(run_data[:cut])
        exp = expected_after_cut(records, topics, cut)

        report = salvage(src, dst)
        assert report.messages_recovered == len(exp["messages"]), cut
        assert report.chunks_recovered == exp["chunks"], cut
        assert report.bytes_dropped == exp["dropped"], cut
        assert report.attachments == list(exp["attachments"]), cut
        assert report.metadata == list(exp["metadata"]), cut
        assert str(src) in str(report)

        got = stock_read(dst)
        assert got["messages"] == exp["messages"], cut
        assert got["stats"].message_count == len(exp["messages"])
        assert got["stats"].chunk_count == len(got["chunk_indexes"])
        assert (got["stats"].message_count == 0) == (not got["chunk_indexes"])
        assert got["attachments"] == exp["attachments"], cut
        assert got["metadata"] == exp["metadata"], cut

        # The truncated file reads the same through our reader as the salvaged one.
        assert list(iter_messages(src)) == list(iter_messages(dst)), cut
        assert list(iter_messages(src, log_time_order=False)) == [(m[0], m[2], m[4]) for m in exp["messages"]]
        assert list(iter_messages(src, ["/late"])) == list(iter_messages(dst, ["/late"])), cut
        cut_summary, fixed_summary = read_summary(src), read_summary(dst)
        assert cut_summary.complete is (cut == len(run_data)), cut
        assert fixed_summary.complete
        assert cut_summary.topics == fixed_summary.topics, cut
        assert (cut_summary.start_time, cut_summary.end_time) == (
            fixed_summary.start_time,
            fixed_summary.end_time,
        )
        assert cut_summary.attachment_names == fixed_summary.attachment_names
        assert cut_summary.metadata == fixed_summary.metadata == exp["metadata"]
        assert read_attachments(src) == read_attachments(dst) == exp["attachments"], cut
        assert read_metadata(src) == read_metadata(dst) == exp["metadata"], cut


def test_an_unfinished_run_keeps_every_flushed_chunk(tmp_path: Path) -> None:
    data = write_run(finish=False)  # the process died after its last flush
    src, dst = tmp_path / "crashed.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(data)
    assert not read_summary(src).complete
    report = salvage(src, dst)
    assert report.messages_recovered == 700 and report.bytes_dropped == 0
    assert "before any DataEnd" in report.stop_reason
    assert len(stock_read(dst)["messages"]) == 700
    assert sum(read_summary(src).topics.values()) == 700


# ---------------------------------------------------------------------------- damaged tails


def test_zero_filled_tail_after_power_loss(tmp_path: Path, run_data: bytes) -> None:
    records = walk(run_data)
    chunk = [r for r in records if r.opcode == 0x06][10]
    # Blocks past the last written chunk were allocated but never written: zeros.
    damaged = run_data[: chunk.end] + bytes(4096)
    src, dst = tmp_path / "zeros.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(damaged)
    report = salvage(src, dst)
    assert report.chunks_recovered == 11
    assert report.bytes_dropped == 4096
    assert "0x00" in report.stop_reason
    assert len(list(iter_messages(src))) == report.messages_recovered == len(stock_read(dst)["messages"])


def test_a_corrupt_chunk_is_skipped_and_everything_after_it_recovered(tmp_path: Path, run_data: bytes) -> None:
    records = walk(run_data)
    topics = topic_of(run_data)
    chunks = [r for r in records if r.opcode == 0x06]
    bad = chunks[5]
    damaged = bytearray(run_data)
    damaged[bad.end - 20] ^= 0xFF  # inside the compressed records
    src, dst = tmp_path / "bitrot.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(damaged[: chunks[12].end]))  # and cut, so there is no summary to lean on
    report = salvage(src, dst)
    kept = [c for c in chunks[:13] if c is not bad]
    assert report.chunks_recovered == 12
    assert [m[:4] for m in stock_read(dst)["messages"]] == [
        (topics[m.channel_id], m.sequence, m.log_time, m.publish_time) for c in kept for m in c.messages
    ]
    assert report.messages_recovered == sum(len(c.messages) for c in kept)
    # what was skipped, and what it held (from the message indexes after it)
    (skip,) = report.skipped_chunks
    assert skip["offset"] == bad.start and skip["bytes"] == bad.end - bad.start == report.bytes_skipped
    lost: dict[str, int] = {}
    for m in bad.messages:
        lost[topics[m.channel_id]] = lost.get(topics[m.channel_id], 0) + 1
    assert skip["topics"] == lost
    assert "SKIPPED 1 corrupt chunk(s)" in str(report) and f"offset {bad.start:,}" in str(report)
    assert report.bytes_dropped == 0  # the cut fell on a record boundary
    # the readers still stop at the damage: a reader must not pass off a log with a hole as whole
    assert len(list(iter_messages(src))) == sum(len(c.messages) for c in chunks[:5])


def test_a_corrupt_chunk_in_a_finished_file_is_skipped(tmp_path: Path, run_data: bytes) -> None:
    chunks = [r for r in walk(run_data) if r.opcode == 0x06]
    damaged = bytearray(run_data)
    damaged[chunks[2].end - 20] ^= 0xFF
    src, dst = tmp_path / "flip.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(damaged))
    report = salvage(src, dst)
    assert report.data_section_intact and len(report.skipped_chunks) == 1
    assert report.messages_recovered == sum(len(c.messages) for c in chunks) - len(chunks[2].messages)
    assert set(stock_read(dst)["attachments"]) == {"gains.yaml", "core.txt"}  # records after the damage too
    assert "nothing dropped" not in str(report)


def test_a_corrupt_chunk_length_still_stops_the_scan(tmp_path: Path, run_data: bytes) -> None:
    # The length is what skipping trusts: one that no longer lands on a record head ends the scan there.
    chunks = [r for r in walk(run_data) if r.opcode == 0x06]
    bad = chunks[5]
    damaged = bytearray(run_data[: chunks[12].end])
    length = int.from_bytes(damaged[bad.start + 1 : bad.start + 9], "little")
    damaged[bad.start + 1 : bad.start + 9] = (length - 3).to_bytes(8, "little")  # 3 bytes short: mid-record
    src, dst = tmp_path / "len.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(damaged))
    report = salvage(src, dst)
    assert report.skipped_chunks == [] and report.chunks_recovered == 5
    assert f"offset {bad.start}" in report.stop_reason


def test_a_corrupt_attachment_is_not_recovered(tmp_path: Path, run_data: bytes) -> None:
    records = walk(run_data)
    att = next(r for r in records if r.opcode == 0x09)
    damaged = bytearray(run_data[: att.end + 100])
    damaged[att.end - 10] ^= 0x01  # flips a data byte: the attachment CRC catches it
    src, dst = tmp_path / "att.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(damaged))
    report = salvage(src, dst)
    assert report.attachments == []
    assert "CRC32" in report.stop_reason
    assert read_attachments(src) == {}


# ---------------------------------------------------------------------------- other sources


def test_salvaging_a_finished_file_loses_nothing(tmp_path: Path, run_data: bytes) -> None:
    src, dst = tmp_path / "ok.mcap", tmp_path / "copy.mcap"
    src.write_bytes(run_data)
    report = salvage(src, dst)
    assert report.data_section_intact and report.bytes_dropped == 0
    before, after = stock_read(src), stock_read(dst)
    assert after["messages"] == before["messages"]
    assert after["attachments"] == before["attachments"]
    assert after["metadata"] == before["metadata"]
    assert after["channels"] == before["channels"] == {"/att", "/rates", "/cmd", "/late"}
    assert report.topics == {t: n for t, n in read_summary(src).topics.items()}


def test_stock_writer_layout_with_channels_inside_chunks(tmp_path: Path) -> None:
    # The stock writer puts Schema/Channel records inside chunks and numbers channels from 1.
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=800, compression=CompressionType.ZSTD)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    ids = [w.register_channel(f"/s{i}", "json", sid) for i in range(2)]
    for i in range(300):
        w.add_message(ids[i % 2], 1000 - i, b"m%d" % i, 1000 - i, i)
    w.finish()
    data = buf.getvalue()
    records = walk(data)
    cut = [r for r in records if r.opcode == 0x06][6].end + 30
    src, dst = tmp_path / "stock.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(data[:cut])
    exp = expected_after_cut(records, {1: "/s0", 2: "/s1"}, cut)
    report = salvage(src, dst)
    assert report.messages_recovered == len(exp["messages"]) > 0
    assert stock_read(dst)["messages"] == exp["messages"]  # sequence numbers kept as written
    assert list(iter_messages(src)) == list(iter_messages(dst))
    assert list(iter_messages(src)) == sorted(
        [(m[0], m[2], m[4]) for m in exp["messages"]], key=lambda m: m[1]
    )


def test_not_mcap_is_refused_naming_the_file(tmp_path: Path) -> None:
    src = tmp_path / "photo.png"
    src.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(SalvageError, match=re.escape(str(src))):
        salvage(src, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    assert not list(tmp_path.glob(".*salvage-tmp"))
    text = tmp_path / "notes.txt"
    text.write_text("hello, world")
    with pytest.raises(SalvageError, match=re.escape(f"{text}: not an MCAP file")):
        salvage(text, tmp_path / "out.mcap")
    with pytest.raises(ValueError, match=re.escape(str(text))):
        list(iter_messages(text))
    with pytest.raises(ValueError, match=re.escape(str(text))):
        read_summary(text)


def test_salvage_refuses_to_overwrite_its_source(tmp_path: Path, run_data: bytes) -> None:
    src = tmp_path / "run.mcap"
    src.write_bytes(run_data[:5000])
    with pytest.raises(SalvageError, match="onto itself"):
        salvage(src, src)
    assert src.read_bytes() == run_data[:5000]


def test_empty_and_magic_only_files_give_empty_valid_logs(tmp_path: Path) -> None:
    for content in (b"", MAGIC[:3], MAGIC):
        src, dst = tmp_path / "tiny.mcap", tmp_path / "fixed.mcap"
        src.write_bytes(content)
        report = salvage(src, dst)
        assert report.messages_recovered == 0 and report.bytes_dropped == len(content) - (
            8 if content == MAGIC else 0
        )
        assert stock_read(dst)["messages"] == []
        assert list(iter_messages(src)) == []
        assert read_summary(src).complete is False


# ---------------------------------------------------------------------------- property


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    messages=st.lists(
        st.tuples(st.integers(0, 2), st.integers(0, 10**6), st.binary(max_size=120)), min_size=1, max_size=150
    ),
    chunk_size=st.sampled_from([1, 200, 900, 1 << 20]),
    cut_fraction=st.floats(0.0, 1.0),
    finish=st.booleans(),
)
def test_random_logs_cut_anywhere_salvage_to_their_complete_chunks(
    messages: list[tuple[int, int, bytes]], chunk_size: int, cut_fraction: float, finish: bool
) -> None:
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=chunk_size, chunk_span_ns=300_000)
    for i in range(3):
        w.add_channel(f"/r{i}", "x-raw", 0)
    for cid, t, data in messages:
        w.add_message(cid, t, data)
    if finish:
        w.finish()
    else:
        w.flush()
    data = buf.getvalue()
    cut = round(cut_fraction * len(data))
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "cut.mcap", Path(tmp) / "fixed.mcap"
        src.write_bytes(data[:cut])
        report = salvage(src, dst)
        # Which chunks survive is read off the uncut file (finished or at least flushed).
        records = _walk_prefix(data)
        exp = [
            (f"/r{m.channel_id}", m.sequence, m.log_time, m.publish_time, m.data)
            for r in records
            if r.end <= cut
            for m in r.messages
        ]
        assert report.messages_recovered == len(exp)
        assert stock_read(dst)["messages"] == exp
        assert list(iter_messages(src)) == list(iter_messages(dst))
        assert list(iter_messages(src, log_time_order=False)) == [(m[0], m[2], m[4]) for m in exp]


def _walk_prefix(data: bytes) -> list[Rec]:
    """Like walk(), for a file that may stop (cleanly, between records) before its DataEnd."""
    out = []
    pos = len(MAGIC)
    while pos < len(data):
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        rec = Rec(data[pos], pos, pos + 9 + length)
        if rec.opcode == 0x06:
            stream = ReadDataStream(io.BytesIO(data[pos + 9 : rec.end]))
            rec.messages = [r for r in breakup_chunk(Chunk.read(stream)) if isinstance(r, Message)]
        out.append(rec)
        if rec.opcode == 0x0F:
            break
        pos = rec.end
    return out


def test_fswemu_salvage_names_what_it_cannot_read_or_write(tmp_path: Path) -> None:
    from conftest import fswemu

    r = fswemu("salvage", str(tmp_path / "gone.mcap"), str(tmp_path / "out.mcap"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"fswemu salvage: {tmp_path / 'gone.mcap'}: No such file or directory"
    src = tmp_path / "in.mcap"
    src.write_bytes(MAGIC)  # readable; the output's directory is what is missing
    dst = tmp_path / "missing" / "out.mcap"
    r = fswemu("salvage", str(src), str(dst))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == f"fswemu salvage: {dst}: No such file or directory"


def test_salvage_writes_through_a_symlink_and_refuses_what_is_not_a_file(tmp_path: Path, run_data: bytes) -> None:
    import os

    from conftest import fswemu

    src = tmp_path / "cut.mcap"
    src.write_bytes(run_data[: len(run_data) // 2])
    target = tmp_path / "target.mcap"
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    r = fswemu("salvage", str(src), str(link))
    assert r.returncode == 0, r.stderr
    assert link.is_symlink() and read_summary(target).complete  # the link kept, its target written
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for dst in (fifo, tmp_path):
        r = fswemu("salvage", str(src), str(dst))
        assert r.returncode == 2 and f"{dst}: not a regular file" in r.stderr
    assert fifo.exists() and not fifo.is_file()  # left as it was


# ---------------------------------------------------------------------------- damage other than chunks, exit status


@pytest.mark.parametrize("opcode", [0x09, 0x0C])
def test_a_corrupt_attachment_or_metadata_record_is_skipped_and_everything_after_it_recovered(
    tmp_path: Path, run_data: bytes, opcode: int
) -> None:
    records = walk(run_data)
    bad = next(r for r in records if r.opcode == opcode)
    damaged = bytearray(run_data)
    damaged[bad.end - 5] ^= 0x01  # the attachment's data (its CRC catches it) / the metadata's last value byte
    if opcode == 0x0C:
        damaged[bad.start + 9] ^= 0x80  # and its name length, so the record no longer parses
    src, dst = tmp_path / "rot.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(damaged))
    report = salvage(src, dst)
    assert report.data_section_intact and report.skipped_chunks == []
    (skip,) = report.skipped_records
    assert skip["offset"] == bad.start and skip["bytes"] == bad.end - bad.start
    assert skip["kind"] == ("Attachment" if opcode == 0x09 else "Metadata")
    # every chunk, after the damage too
    assert report.messages_recovered == 700 == len(stock_read(dst)["messages"])
    got = stock_read(dst)
    assert bad.payload.name not in (got["attachments"] if opcode == 0x09 else got["metadata"])
    assert len(got["attachments"]) + len(got["metadata"]) == 3  # 2 attachments + 2 metadata, less the bad one
    assert report.exit_status == 1 and f"{skip['kind']} at offset {bad.start:,}" in str(report)


def test_salvage_exit_status_tells_a_complete_recovery_from_a_lossy_one(
    tmp_path: Path, run_data: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    from tools.runlog.salvage import main_salvage

    records = walk(run_data)
    chunks = [r for r in records if r.opcode == 0x06]
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"

    def status(data: bytes) -> int:
        src.write_bytes(data)
        rc = salvage(src, dst).exit_status
        assert main_salvage(str(src), str(dst)) == rc
        return rc

    # complete: a finished file, a crash's cut anywhere, a power cut's zero-filled tail
    assert status(run_data) == 0
    for cut in (len(MAGIC), chunks[3].end, chunks[3].end + 1, (chunks[7].start + chunks[7].end) // 2):
        assert status(run_data[:cut]) == 0, cut
    assert status(run_data[: chunks[4].end] + bytes(3000)) == 0
    # lossy: a corrupt chunk skipped (what it lost is said: messages, topics, log-time span)
    flipped = bytearray(run_data)
    flipped[chunks[2].end - 20] ^= 0xFF
    assert status(bytes(flipped)) == 1
    text = capsys.readouterr().out
    lost = sorted(m.log_time for m in chunks[2].messages)
    assert f"lost log time {lost[0] / 1e9:.3f} s to {lost[-1] / 1e9:.3f} s" in text
    assert "INCOMPLETE" in text and "exit status 1" in text
    # lossy: a corrupt length ends the scan with the rest of the file unread
    bad_len = bytearray(run_data)
    length = int.from_bytes(bad_len[chunks[5].start + 1 : chunks[5].start + 9], "little")
    bad_len[chunks[5].start + 1 : chunks[5].start + 9] = (length - 3).to_bytes(8, "little")
    report = salvage(_write(src, bytes(bad_len)), dst)
    assert report.stopped_at_damage and report.exit_status == 1 and "LOST" in str(report)
    # lossy: a non-zero byte after an opcode 0x00 is damage, not a zero-filled tail
    hole = run_data[: chunks[4].end] + bytes(100) + run_data[chunks[4].end + 100 :]
    assert status(hole) == 1


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path
