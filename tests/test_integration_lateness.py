"""The lateness policies in a real lockstep run: an injected 35 ms overrun makes the onboard CPU late."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import LATERAL, fswemu, load_json

from tools.runlog.reader import iter_messages

INJECT = 'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=35000}]'


def _run(tmp_path: Path, policy: str) -> tuple[dict, list[dict], list[dict]]:  # type: ignore[type-arg]
    out = tmp_path / policy
    r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "2", "-q", "--set", INJECT,
               "--set", f"executive.lateness_policy={policy}")
    assert r.returncode == 0, r.stderr
    frames = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/frame"])]
    events = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/events"])]
    return load_json(out / "summary.json"), frames, events


@pytest.mark.parametrize("policy", ["catch_up", "skip", "safe_mode"])
def test_policy(tmp_path: Path, policy: str) -> None:
    s, frames, events = _run(tmp_path, policy)
    c = s["counters"]
    by_k = {f["frame"]: f for f in frames}
    assert len(by_k) == 200  # every tick is answered, run or skipped
    assert by_k[100]["target_overrun"] and c["target_frame_overruns"] == 1
    assert c["target_budget_overruns"] == 1
    if policy == "catch_up":
        assert c["skipped_slots"] == 0 and c["skip_events"] == 0
        assert c["multi_slot_catchups"] == 2  # frames 101 and 102 run late
        assert by_k[101]["lateness_us"] == pytest.approx(25_000) and by_k[101]["catch_up"]
        assert by_k[102]["lateness_us"] == pytest.approx(15_000)
        assert by_k[103]["lateness_us"] == pytest.approx(5_000)  # less than a slot: on time again
        assert c["peak_lateness_ns"] == 25_000_000
        assert s["frames"] == 200
    else:
        assert c["skip_events"] == 1 and c["skipped_slots"] == 2
        assert by_k[101]["skipped"] and by_k[102]["skipped"] and not by_k[103]["skipped"]
        assert s["frames"] == 198
        assert [e["name"] for e in events].count("slots_skipped") == 1
    if policy == "safe_mode":
        assert c["safe_mode_entries"] == 1 and c["safe_mode"] == 1  # latched by default
        att = s["tasks"]["attitude_ref"]
        assert att["safe_mode_skipped"] == 200 - 103 and att["activations"] == 101
        assert s["tasks"]["lateral_law"]["activations"] == 198  # essential: still flies
        assert any(e["name"] == "safe_mode" for e in events)
    else:
        assert c["safe_mode_entries"] == 0


def test_a_skip_decided_after_the_last_tick_is_not_stamped_after_the_end(tmp_path: Path) -> None:
    # frame 197 keeps the onboard CPU busy until 2.005 s: frames 198 and 199 are given up then, after the
    # run's last tick (2.0 s); the executive's end is stamped no earlier than that decision
    out = tmp_path / "late"
    r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "2", "-q",
               "--set", INJECT.replace("[100]", "[197]"), "--set", "executive.lateness_policy=skip")
    assert r.returncode == 0, r.stderr
    events = [(t, json.loads(d)) for _t, t, d in iter_messages(out / "run.mcap", ["/fsw/events"])]
    skips = [t for t, e in events if e["name"] == "slots_skipped"]
    ((end, last),) = [(t, e) for t, e in events if e["name"] == "executive_end"]
    assert skips and max(skips) > 2_000_000_000
    assert end >= max(t for t, e in events if e["file"] == "fsw")
    assert "200 minor frames: 198 run, 2 skipped" in last["message"]
