"""tools/fuzz.py: a CI smoke of every fuzz target, the harness itself, and the bugs fuzzing found.

The long run (100,000 cases per target, ~45 min) is ``pytest -m fuzz`` or ``fswemu fuzz``; docs/fuzzing.md
has its figures. The smoke runs a few hundred cases per target with a fixed seed, so CI is reproducible.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bus.schema import ConfigError
from tools import fuzz
from tools.fuzz import Prepared, PropertyViolation, Target, TargetSkipped, record_seed_log, run_target, toml_dumps
from tools.replay import ReplayError, load_recorded
from tools.review import ReviewError
from tools.review import load as review_load
from tools.runlog._format import RECORD_HEAD_SIZE
from tools.runlog._scan import Scanner
from tools.runlog.reader import CorruptLogError, iter_messages, iter_topic_data, read_summary
from tools.scenario import apply_set, known_sections, load_scenario

REPO = Path(__file__).resolve().parent.parent
LATERAL = REPO / "scenarios" / "lateral.toml"
SMOKE_CASES = 300
SMOKE_SEED = 20261214


@pytest.fixture(scope="module")
def seed_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1 s lateral run.mcap (what the mcap target mutates), recorded once for this module."""
    return record_seed_log(tmp_path_factory.mktemp("fuzzlog") / "run")


# ---------------------------------------------------------------- the smoke (CI)


@pytest.mark.parametrize("name", list(fuzz.TARGETS))
def test_smoke(name: str, seed_log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FSWEMU_FUZZ_LOG", str(seed_log))
    res = run_target(name, SMOKE_CASES, SMOKE_SEED)
    if res.skipped is not None:
        pytest.skip(res.skipped)
    assert res.ok, f"{res.line()}\n" + "\n\n".join(res.failures)
    assert res.cases >= SMOKE_CASES


# ---------------------------------------------------------------- the long run (by hand)


@pytest.mark.fuzz
@pytest.mark.timeout(0)
@pytest.mark.parametrize("name", list(fuzz.TARGETS))
def test_long(name: str) -> None:
    """100,000 cases per target (FSWEMU_FUZZ_CASES to change), a random seed printed with the result."""
    res = run_target(name, int(os.environ.get("FSWEMU_FUZZ_CASES", fuzz.DEFAULT_CASES)), progress=print)
    print(res.line())
    if res.skipped is not None:
        pytest.skip(res.skipped)
    assert res.ok, f"{res.line()}\n" + "\n\n".join(res.failures)


# ---------------------------------------------------------------- the harness


def _planted(check: object) -> Target:
    from hypothesis import strategies as st

    return Target("planted", "a target with a known bug", lambda _work: Prepared(st.binary(max_size=32), check))


def test_a_failure_comes_back_with_its_minimal_example(monkeypatch: pytest.MonkeyPatch) -> None:
    def check(data: bytes) -> None:
        if len(data) >= 3 and data[0] == 0x7F:
            raise KeyError("planted")

    monkeypatch.setitem(fuzz.TARGETS, "planted", _planted(check))
    res = run_target("planted", 2000, 1)
    assert len(res.failures) == 1
    assert "KeyError: 'planted'" in res.failures[0]
    assert "b'\\x7f\\x00\\x00'" in res.failures[0]  # shrunk to the smallest failing input


def test_a_hang_is_a_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    def check(data: bytes) -> None:
        if len(data) > 2:
            while True:
                time.sleep(0.01)

    monkeypatch.setitem(fuzz.TARGETS, "planted", _planted(check))
    res = run_target("planted", 200, 1, case_timeout_s=0.1)
    assert res.failures and "CaseTimeout" in res.failures[0]


def test_a_missing_target_is_skipped_not_failed(monkeypatch: pytest.MonkeyPatch) -> None:
    def prepare(_work: Path) -> Prepared:
        raise TargetSkipped("nothing to fuzz yet")

    monkeypatch.setitem(fuzz.TARGETS, "planted", Target("planted", "", prepare))
    res = run_target("planted", 10, 1)
    assert res.skipped == "nothing to fuzz yet" and res.ok
    assert "skipped" in res.line()


def test_cli_exit_codes() -> None:
    def fswemu(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "tools.cli", "fuzz", *args], cwd=REPO, capture_output=True,
                              text=True, timeout=120)

    ok = fswemu("can_decoder", "--cases", "50", "--seed", "3")
    assert ok.returncode == 0, ok.stderr
    assert "can_decoder: 50 cases" in ok.stdout and "cases/s" in ok.stdout and "seed 3: ok" in ok.stdout
    bad = fswemu("no_such_target")
    assert bad.returncode == 2 and "unknown target" in bad.stderr


def test_cli_failure_exits_1(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def check(data: bytes) -> None:
        raise PropertyViolation("always")

    monkeypatch.setitem(fuzz.TARGETS, "planted", _planted(check))
    assert fuzz.main_fuzz(["planted"], 20, 1, 5.0) == 1
    out = capsys.readouterr().out
    assert "1 FAILURE(S)" in out and "PropertyViolation: always" in out and "Failing test case" in out


def test_toml_writer_round_trips() -> None:
    import datetime
    import tomllib

    doc = {
        "inject": [{"kind": "overrun", "frames": [1, 2]}],
        "scenario": {"name": 'a "q" \\ \x01 é', "duration_s": 1e300, "x": [1, "s", 2.5, True]},
        "we ird": {"k.k": {"n": -(1 << 63)}, "d": datetime.date(2001, 2, 3), "t": datetime.time(4, 5, 6)},
    }
    assert tomllib.loads(toml_dumps(doc)) == doc


# ---------------------------------------------------------------- what fuzzing found: the scenario loader


def test_scenario_not_utf8_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_bytes(b"\x80")
    with pytest.raises(ConfigError, match=r"bad\.toml: not a text file"):
        load_scenario(p)


def test_duration_beyond_the_int64_time_base_is_a_config_error() -> None:
    # was: OverflowError (floor of inf ticks) for >= ~1.8e299 s, and int too large for float further on
    for d in (1e300, 1e20):
        with pytest.raises(ConfigError, match=r"duration_s .* above the maximum"):
            load_scenario(LATERAL, duration_s=d)


def test_overrides_on_a_scenario_section_that_is_not_a_table(tmp_path: Path) -> None:
    import tomllib

    doc = tomllib.loads(LATERAL.read_text())
    doc["scenario"] = True
    p = tmp_path / "s.toml"
    p.write_text(toml_dumps(doc))
    for kw in ({"mode": "realtime"}, {"duration_s": 1.0}, {"seed": 3}):
        with pytest.raises(ConfigError, match=r"s\.toml: \[scenario\]: expected a table"):  # was: TypeError
            load_scenario(p, **kw)


def test_set_a_section_with_no_keys() -> None:
    empty = [name for name, fields in known_sections().items() if not fields]
    for name in empty:
        with pytest.raises(ConfigError, match=r"give section\.key"):  # was: StopIteration
            apply_set({}, f"{name}=1")


def test_set_through_a_list_with_a_non_ascii_digit() -> None:
    with pytest.raises(ConfigError, match=r"aircraft\.pilot\.² is not an index"):  # was: ValueError from int("²")
        load_scenario(LATERAL, ["aircraft.pilot.².x=1"])


@pytest.mark.parametrize("schedule", ["", ".", "a\x00b", str(REPO / ".venv" / "bin" / "python")])
def test_schedule_that_cannot_be_read_is_a_config_error(schedule: str) -> None:
    # was: IsADirectoryError, ValueError (embedded null byte) and UnicodeDecodeError
    with pytest.raises(ConfigError, match=r"schedule|not a text file"):
        load_scenario(LATERAL, [f"executive.schedule={toml_dumps({'v': schedule}).split(' = ', 1)[1].strip()}"])


def test_a_toml_date_in_an_unchecked_table_is_a_config_error() -> None:
    # was: a TypeError traceback from json.dumps(resolved) in fswemu run, after every check had passed
    with pytest.raises(ConfigError, match=r"\[mc\] dispersions.aircraft.x = 2000-01-01: a date or time"):
        load_scenario(LATERAL, ['mc.dispersions={"aircraft.x"=2000-01-01}'])


# ---------------------------------------------------------------- what fuzzing found: the log readers


def _chunks(log: Path) -> list[tuple[int, int]]:
    with open(log, "rb") as f:
        return [(ev.offset, ev.length) for ev in Scanner(f, log.stat().st_size, materialize=False)
                if getattr(ev, "chunked", False)]


def _damaged(seed_log: Path, tmp_path: Path, at: int, value: bytes) -> Path:
    data = bytearray(seed_log.read_bytes())
    data[at : at + len(value)] = value
    out = tmp_path / "damaged.mcap"
    out.write_bytes(data)
    return out


def test_a_flipped_bit_in_an_indexed_chunk(seed_log: Path, tmp_path: Path) -> None:
    # The summary still checks out, so the file is read through its index: was CRCValidationError (the stock
    # reader) and CorruptRecord (an internal type) out of the readers, and the same out of replay and review.
    off, length = _chunks(seed_log)[-1]
    at = off + length - 100
    bad = _damaged(seed_log, tmp_path, at, bytes([seed_log.read_bytes()[at] ^ 1]))
    with pytest.raises(CorruptLogError, match=r"damaged\.mcap"):
        list(iter_messages(bad))
    with pytest.raises(CorruptLogError, match=r"damaged\.mcap"):
        list(iter_topic_data(bad, ["/can/frames", "/fsw/timing", "/plant/aircraft/truth"]))
    with pytest.raises(ReplayError, match=r"damaged\.mcap: damaged log"):
        load_recorded(bad)
    with pytest.raises(ReviewError, match=r"damaged\.mcap: damaged log"):
        review_load(bad)


def test_a_chunk_claiming_a_huge_size(seed_log: Path, tmp_path: Path) -> None:
    # was: MemoryError / OverflowError (the stock reader and zstd allocating what the size field says)
    off, _length = _chunks(seed_log)[0]
    usize_at = off + RECORD_HEAD_SIZE + 16
    bad = _damaged(seed_log, tmp_path, usize_at, (1 << 63).to_bytes(8, "little"))
    with pytest.raises(ReplayError, match=r"damaged\.mcap"):
        load_recorded(bad)
    # The index no longer agrees with the chunk: read sequentially, up to the damage, without error.
    list(iter_messages(bad, log_time_order=False))


def test_a_message_index_entry_off_target(seed_log: Path, tmp_path: Path) -> None:
    # Message indexes carry no CRC: was garbage sliced out of the chunk, then a msgspec DecodeError in replay.
    data = seed_log.read_bytes()
    off, length = _chunks(seed_log)[-1]
    mi = off + length  # our writer puts the chunk's MessageIndex records right after it
    assert data[mi] == 0x07
    entry = mi + RECORD_HEAD_SIZE + 2 + 4  # channel id, entries' byte length; then (log_time, offset) pairs
    moved = int.from_bytes(data[entry + 8 : entry + 16], "little") + 1
    bad = _damaged(seed_log, tmp_path, entry + 8, moved.to_bytes(8, "little"))
    topics = list(read_summary(seed_log).topics)
    with pytest.raises(CorruptLogError, match="is not a message of channel"):
        list(iter_topic_data(bad, topics))


# ---------------------------------------------------------------- what fuzzing found: the MAVLink uplink


def test_a_torn_datagram_does_not_swallow_the_next_command() -> None:
    # was: the parser kept the torn packet's start and ate the next one or two datagrams (an abort lost)
    commands = pytest.importorskip("flight_sw.mavlink.commands")
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, 255, 190)
    abort = bytes(common.MAVLink_command_long_message(1, 1, 185, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
    for torn in (b"\xfd", abort[:20]):
        h = commands.example_handler()
        assert h.feed(torn) == []
        assert [type(a).__name__ for a in h.feed(abort)] == ["Reply", "Abort"]


@pytest.mark.parametrize(("cases", "timeout_s", "says"), [(0, 10.0, "--cases 0: must be at least 1"),
                                                          (-5, 10.0, "--cases -5"),
                                                          (10, -1.0, "--case-timeout -1: must be more than 0 s")])
def test_a_count_or_timeout_that_runs_nothing_is_refused(
    cases: int, timeout_s: float, says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert fuzz.main_fuzz([], cases, 1, timeout_s) == 2
    assert says in capsys.readouterr().err


@pytest.mark.parametrize(("log", "says"), [("passwd", "not an MCAP file (give a run's run.mcap)"),
                                           ("missing.mcap", "No such file or directory"),
                                           (".", "Is a directory")])
def test_a_seed_log_that_is_not_an_mcap_is_refused_before_any_target_runs(
    log: str, says: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # it was a NotMcapError traceback from the mcap target's set-up, after every target before it had run
    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/sh\n")
    monkeypatch.setenv("FSWEMU_FUZZ_LOG", str(tmp_path / log))
    ran: list[str] = []
    monkeypatch.setattr(fuzz, "run_target", lambda name, *_a, **_k: ran.append(name))
    assert fuzz.main_fuzz([], 10, 1, 5.0) == 2 and not ran
    assert capsys.readouterr().err == f"fswemu fuzz: FSWEMU_FUZZ_LOG={tmp_path / log}: {says}\n"
