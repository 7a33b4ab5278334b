"""tools/flightfiles.py: which --set keys re-choose a file, and the replay's paths reported as the run's."""

from __future__ import annotations

import json
from pathlib import Path

from tools.flightfiles import as_recorded, from_recording, touched_sections


def test_only_the_keys_that_choose_a_file_send_its_section_to_the_disk() -> None:
    assert touched_sections(["lateral_law.design=0.05", "guidance.mission='m.toml'"]) == {"lateral_law", "guidance"}
    assert touched_sections(["lateral_law.max_age_ms=40", "executive.lateness_policy='skip'"]) == set()
    chosen = touched_sections(["executive.schedule='s.toml'", "attitude_ref.mission='x'"])
    assert chosen == {"executive", "attitude_ref"}


def test_the_recorded_files_are_flown_and_reported_by_the_names_the_run_read(tmp_path: Path) -> None:
    resolved = {"scenario": {"dir": "/proj/scenarios"}, "lateral_law": {"design": 0.05}}
    flown = json.dumps({"G": [[1.0]]}).encode()
    atts = {
        "schedule.toml": b"minor_frame_hz = 100\n",
        "lateral_law.gains.json": flown,
        "lateral_law.gain_sets/lateral_rho_0.json": b"{}",
        "lateral_law.gain_sets/lateral_rho_0.05.json": flown,
    }
    r, renames = from_recording(resolved, atts, set(), tmp_path)
    ll = r["lateral_law"]
    # the flown file sits among the gain sets under its own name: the same sets, in the same order
    assert Path(ll["gains"]) == tmp_path / "gain_sets" / "lateral_rho_0.05.json"
    assert Path(ll["gains"]).read_bytes() == flown and Path(ll["gains_dir"]) == tmp_path / "gain_sets"
    assert Path(r["executive"]["schedule"]).read_bytes() == atts["schedule.toml"]
    hello = {"gains_file": ll["gains"], "gain_sets": [str(tmp_path / "gain_sets" / "lateral_rho_0.json")]}
    assert as_recorded(hello, renames) == {
        "gains_file": "/proj/scenarios/../gains/lateral_rho_0.05.json",
        "gain_sets": ["/proj/scenarios/../gains/lateral_rho_0.json"],
    }
    # a --set of the gains' keys keeps the disk's files: the resolved scenario is left as it was
    r2, _ = from_recording(resolved, atts, {"lateral_law"}, tmp_path / "b")
    assert r2["lateral_law"] == {"design": 0.05}
