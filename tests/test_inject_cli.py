"""``fswemu inject`` from the command line: a run directory's own catalogue and ``--dbc``, times already past,
bad flags."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from conftest import LATERAL, REPO, fswemu, start_fswemu, stop, wait_for

from tools.runlog.reader import iter_topic_data


def _moved_dbc(path: Path) -> Path:
    """The built-in catalogue with AIR_RATES moved from 0x100 to 0x102 (a project's own DBC)."""
    path.write_text((REPO / "bus" / "catalogue.dbc").read_text().replace("BO_ 256 ", "BO_ 258 "))  # its attributes too
    return path


def test_dbc_with_a_run_directory_agrees_stands_in_or_is_refused_saying_why(tmp_path: Path) -> None:
    dbc = _moved_dbc(tmp_path / "own.dbc")
    copy = shutil.copy(dbc, tmp_path / "copy.dbc")
    out = tmp_path / "rt"
    run = start_fswemu("run", str(LATERAL), "--mode", "realtime", "--duration", "16", "--set", f"bus.dbc={dbc}",
                       "--out", str(out), "-q")
    try:
        wait_for(lambda: (out / "run.json").exists() or run.poll() is not None, 30, "the run's run.json")
        time.sleep(1.0)
        # the run's own DBC, named again: redundant, and accepted
        same = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.1", "--dbc", str(dbc),
                      timeout=30)
        assert same.returncode == 0, same.stderr
        # another catalogue's IDs would hit the wrong frames: refused, saying which message and what to do
        other = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.1",
                       "--dbc", str(REPO / "bus" / "catalogue.dbc"), timeout=30)
        assert other.returncode == 2 and other.stderr.count("\n") == 1, other.stderr
        assert "AIR_RATES is 0x100 there, 0x102 in the catalogue this run flies" in other.stderr
        assert "leave --dbc out" in other.stderr
        # a time already past is bad input like any other (exit 2, nothing armed), whoever finds it out: the hub
        # (--at), or inject from the bus's time (--frames, which the executive would take and never hit)
        late = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--at", "0.001", timeout=30)
        assert late.returncode == 2 and "refused: at 0.001 s is past: the bus is at" in late.stderr, late.stderr
        ran = fswemu("inject", str(out), "overrun", "--task", "lateral_law", "--extra-us", "100", "--frames", "50,1100",
                     timeout=30)
        assert ran.returncode == 2 and "frames = 50 is past: the run is at minor frame" in ran.stderr, ran.stderr
        # the run's DBC edited since it started (AIR_RATES moved again, a message added): the run still flies the
        # DBC its log recorded, and so does inject, saying why the file is not taken
        added_msg = 'BO_ 1900 ADDED: 8 PLANT\n SG_ x : 0|8@1+ (1,0) [0|255] "" FSW\n\nBO_ 257 AIR_DATA'
        dbc.write_text(Path(copy).read_text().replace("BO_ 258 ", "BO_ 260 ").replace("BO_ 257 AIR_DATA", added_msg))
        edited = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.1", timeout=30)
        assert edited.returncode == 0, edited.stderr
        assert f"note: {dbc} has changed since the run started" in edited.stderr, edited.stderr
        added = fswemu("inject", str(out), "drop", "--message", "ADDED", timeout=30)
        assert added.returncode == 2 and added.stderr.count("\n") == 1, added.stderr
        assert "'ADDED' is not in the catalogue" in added.stderr and "has changed since the run started" in added.stderr
        # the edited file as --dbc: its messages are not the run's (the first that differs is named)
        stale = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--dbc", str(dbc), timeout=30)
        assert stale.returncode == 2 and "ADDED is 0x76C there, missing in the catalogue this run" in stale.stderr
        # the run's DBC gone since it started: the log brings it all the same; a copy given as --dbc agrees
        dbc.unlink()
        gone = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.1", timeout=30)
        assert gone.returncode == 0 and "note:" not in gone.stderr, gone.stderr
        stand_in = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.3",
                          "--dbc", str(copy), timeout=30)
        assert stand_in.returncode == 0, stand_in.stderr
        assert run.wait(timeout=60) == 0, run.stderr.read() if run.stderr else ""
    finally:
        stop(run)  # only after a failed assertion: the run ends by itself
    texts = [json.loads(d)["message"] for _t, _n, d in iter_topic_data(out / "run.mcap", ["/run/events"])]
    over = [t for t in texts if t.startswith("fault over: drop")]
    assert len(over) == 4 and "fault over: drop, 0 frame(s) hit" not in over, texts  # all hit the run's 0x102


def test_a_babble_id_that_is_not_a_number_is_a_one_line_usage_error(tmp_path: Path) -> None:
    r = fswemu("inject", str(tmp_path), "babble", "--id", "zz", timeout=30)
    assert r.returncode == 2 and "argument --id: 'zz': expected a CAN ID (decimal, or 0x hexadecimal)" in r.stderr
    assert "lambda" not in r.stderr


def test_a_timeout_too_long_for_a_socket_is_bad_input_not_a_traceback(tmp_path: Path) -> None:
    # it reached the socket's settimeout, which cannot hold it (OverflowError): a hub to reach is needed to see it
    sock = tmp_path / "bus.sock"
    hub = start_fswemu("hub", str(sock))
    try:
        wait_for(sock.exists, 30, "the hub's socket")
        for value, says in (("inf", "--timeout inf: must be at most 86400 s"), ("1e300", "--timeout 1e+300: must")):
            r = fswemu("inject", str(sock), "drop", "--message", "AIR_RATES", "--timeout", value, timeout=30)
            assert r.returncode == 2 and r.stderr.startswith(f"fswemu inject: {says}"), r.stderr
            assert r.stderr.count("\n") == 1, r.stderr
    finally:
        stop(hub)


def test_a_fault_the_catalogue_refuses_is_named_once(tmp_path: Path) -> None:
    r = fswemu("inject", str(tmp_path / "bus.sock"), "drop", "--message", "NOSUCH", timeout=30)
    assert r.returncode == 2 and r.stderr == "fswemu inject drop: message = 'NOSUCH' is not in the catalogue\n"
