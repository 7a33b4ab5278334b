"""``fswemu info`` on damaged run logs: damage anywhere in the file is reported, not only where a figure reads."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from conftest import LATERAL, fswemu  # noqa: E402

from tools.runlog.reader import _open, _probe_summary  # noqa: E402


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("log_tools") / "run"
    r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "5", "-q")
    assert r.returncode == 0, r.stderr
    return out / "run.mcap"


def _chunks(path: Path) -> list[tuple[int, int, set[str]]]:
    """(offset, length, topics) of every chunk, from the finished file's index."""
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
    assert summary is not None
    return [
        (ci.chunk_start_offset, ci.chunk_length, {summary.channels[c].topic for c in ci.message_index_offsets})
        for ci in summary.chunk_indexes
    ]


def _flip(src: Path, dst: Path, offset: int, cut: int | None = None) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0xFF
    dst.write_bytes(bytes(data[:cut]))
    return dst


def _info(path: Path) -> tuple[int, dict[str, Any], str]:
    r = fswemu("info", str(path), "--json")
    assert "Traceback" not in r.stderr
    return r.returncode, json.loads(r.stdout), r.stderr


def test_info_reports_a_damaged_chunk_that_none_of_its_figures_reads(run_log: Path, tmp_path: Path) -> None:
    rc, out, err = _info(run_log)
    assert rc == 0 and out["damaged"] is False and out["damaged_chunks"] == [] and out["unread_bytes"] == 0
    # a chunk of the plant's truth only: info's timing figures never decompress it
    offset, length, _ = next(c for c in _chunks(run_log) if c[2] == {"/plant/aircraft/truth"})
    bad = _flip(run_log, tmp_path / "bad.mcap", offset + length - 30)
    rc, out, err = _info(bad)
    assert rc == 2 and out["damaged"] is True and out["complete"] is True
    (chunk,) = out["damaged_chunks"]
    assert chunk["offset"] == offset and chunk["bytes"] == length and chunk["topics"] == ["/plant/aircraft/truth"]
    (line,) = err.strip().splitlines()
    assert line.startswith(f"fswemu info: {bad}: damaged log: 1 chunk(s)") and f"offset {offset}" in line


def test_info_json_stays_json_when_the_damage_stops_its_figures(run_log: Path, tmp_path: Path) -> None:
    offset, length, _ = next(c for c in _chunks(run_log) if "/fsw/timing" in c[2])
    bad = _flip(run_log, tmp_path / "bad.mcap", offset + length - 30)
    rc, out, _err = _info(bad)  # json.loads: standard output is JSON, not the text fallback
    assert rc == 2 and out["readable"] is False and out["damaged_chunks"][0]["offset"] == offset
    assert out["topics"]["/fsw/timing"] > 0  # what the index says


def test_info_reports_damaged_attachment_and_metadata_records(run_log: Path, tmp_path: Path) -> None:
    from tools.runlog._format import OP_ATTACHMENT, OP_METADATA

    data = run_log.read_bytes()
    f, size = _open(run_log)
    with f:
        summary = _probe_summary(f, size)
    assert summary is not None
    att = next(a for a in summary.attachment_indexes if a.name == "scenario.toml")
    assert data[att.offset] == OP_ATTACHMENT
    rc, out, _err = _info(_flip(run_log, tmp_path / "att.mcap", att.offset + att.length - 10))
    assert rc == 2 and out["damaged"] is True
    (rec,) = out["damaged_records"]
    assert rec["kind"] == "Attachment" and rec["offset"] == att.offset and "scenario.toml" in rec["reason"]
    # a damaged metadata record: the log cannot even be told a run log; one line, no traceback
    meta = summary.metadata_indexes[-1]
    assert data[meta.offset] == OP_METADATA
    bad = _flip(run_log, tmp_path / "meta.mcap", meta.offset + 9)
    r = fswemu("info", str(bad), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"fswemu info: {bad}: damaged log: metadata record")


def test_info_says_where_reading_a_crashed_log_stopped(run_log: Path, tmp_path: Path) -> None:
    chunks = _chunks(run_log)
    offset, length, _ = chunks[len(chunks) // 2]
    end = chunks[-2][0]  # cut before the last chunk: no summary, as a crash leaves it
    rc, out, _err = _info(_flip(run_log, tmp_path / "crashed.mcap", offset + length - 30, cut=end + 100))
    assert rc == 2 and out["complete"] is False and out["damaged"] is True
    assert out["damaged_chunks"][0]["offset"] == offset
    assert out["unread_bytes"] == end + 100 - offset and f"offset {offset}" in str(out["read_stopped"])
    # the same crash without the damage: the torn tail is said, and is no damage
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[: end + 100])
    rc, out, _err = _info(cut)
    assert rc == 0 and out["damaged"] is False and out["unread_bytes"] == 100 and "torn" in str(out["read_stopped"])


def test_export_refuses_a_log_whose_message_index_lost_entries(run_log: Path, tmp_path: Path) -> None:
    f, size = _open(run_log)
    with f:
        summary = _probe_summary(f, size)
    assert summary is not None
    cid = next(c for c, ch in summary.channels.items() if ch.topic == "/fsw/frame")
    at = next(ci for ci in summary.chunk_indexes if cid in ci.message_index_offsets).message_index_offsets[cid]
    data = bytearray(run_log.read_bytes())
    rlen = int.from_bytes(data[at + 11 : at + 15], "little")
    assert data[at] == 0x07 and rlen >= 32
    data[at + 11 : at + 15] = (rlen - 16).to_bytes(4, "little")  # one entry fewer: every remaining one checks out
    bad = tmp_path / "index.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "frame.csv"
    r = fswemu("export", str(bad), "--topic", "/fsw/frame", str(out))
    assert r.returncode == 2 and not out.exists()  # no table silently one row short
    assert r.stderr.strip().splitlines()[-1].startswith(f"fswemu export: {bad}: damaged log:")


def test_fswemu_salvage_exits_1_when_it_had_to_skip_damage_and_0_when_it_recovered_everything(
    run_log: Path, tmp_path: Path
) -> None:
    size = run_log.stat().st_size
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[: size // 2])  # a crash: everything up to the cut is recovered
    r = fswemu("salvage", str(cut), str(tmp_path / "cut_fixed.mcap"))
    assert r.returncode == 0, r.stdout + r.stderr
    offset, length, _topics = _chunks(run_log)[2]
    bad = _flip(run_log, tmp_path / "bad.mcap", offset + length - 20, cut=size // 2 + length)
    r = fswemu("salvage", str(bad), str(tmp_path / "bad_fixed.mcap"))
    assert r.returncode == 1 and "INCOMPLETE" in r.stdout and "Traceback" not in r.stderr
    assert (tmp_path / "bad_fixed.mcap").stat().st_size > 0  # written all the same


def test_fswemu_info_on_a_missing_file_says_so(tmp_path: Path) -> None:
    for name in ("nothing.mcap", "summary.json"):
        r = fswemu("info", str(tmp_path / name))
        assert r.returncode == 2 and r.stderr.strip() == f"fswemu info: {tmp_path / name}: no such file"


def _run_record_offset(path: Path) -> int:
    from tools.runlog._format import MetadataRec
    from tools.runlog._scan import Scanner

    with path.open("rb") as f:
        return next(e.offset for e in Scanner(f, path.stat().st_size, materialize=False)
                    if isinstance(e, MetadataRec) and e.name == "run")


@pytest.mark.parametrize(
    "cmd", [("info",), ("review",), ("replay",), ("export", "--topic", "/fsw/frame", "OUT")], ids=lambda c: c[0]
)
def test_a_log_cut_before_its_run_record_is_said_to_be_cut_short_not_foreign(
    cmd: tuple[str, ...], run_log: Path, tmp_path: Path
) -> None:
    at = _run_record_offset(run_log)
    data = run_log.read_bytes()
    assert at > 5000  # `head -c 5000 run.mcap`: in the schemas and channels
    for size in (5000, at, at + 20):  # among the definitions, right before the record, torn inside it
        cut = tmp_path / f"cut{size}.mcap"
        cut.write_bytes(data[:size])
        out = tmp_path / "out.csv"
        r = fswemu(cmd[0], str(cut), *(str(out) if a == "OUT" else a for a in cmd[1:]))
        assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr.startswith(
            f"fswemu {cmd[0]}: {cut}: the log is cut short before its 'run' record ({size} bytes:"
        ), r.stderr
        assert "not a fswemu run log" not in r.stderr and not out.exists()
