"""The files the flight software reads at start-up, recorded in the run's log and restored from it.

A run attaches every file its flight software was built from (schedule table, gains, mission data), so
that a replay flies what flew, not what is on disk today: a gains file tuned since the run, or a project
moved elsewhere, must not turn a bit-exact replay into a false divergence (or into "file not found").

Attachment names (readers depend on them):

=====================================  =======================================================
``schedule.toml``                      the schedule table (``[executive] schedule``)
``lateral_law.gains.json``             the gains that flew (``[lateral_law] gains`` or ``design``)
``lateral_law.gain_sets/NAME``         each gains file of ``gains_dir`` the ground could switch to
``guidance.mission.toml``              the guidance mission data (``[guidance] mission``)
``attitude_ref.mission.toml``          attitude_ref's mission file, when it flew from one
=====================================  =======================================================
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

GAIN_SETS = "lateral_law.gain_sets/"

# section -> the keys that choose its files: a --set of any of them (or of the section) asks for the disk
FILE_KEYS = {
    "executive": ("schedule",),
    "lateral_law": ("gains", "design", "gains_dir"),
    "guidance": ("mission",),
    "attitude_ref": ("mission",),
}


def attach_flight_files(attach: Callable[[str, bytes, str], None], fsw: Any) -> None:
    """Attach what ``fsw`` (a flight_sw.config.FlightSoftware) was built from."""
    attach("schedule.toml", fsw.schedule.text.encode(), "application/toml")
    for name, task in fsw.tasks.items():
        gains = getattr(task, "gains", None)
        if gains is not None:
            attach(f"{name}.gains.json", Path(gains.path).read_bytes(), "application/json")
            gains_dir = getattr(task, "gains_dir", None)
            if name == "lateral_law" and gains_dir is not None:
                for g in task.gain_sets:
                    p = Path(g.path)
                    if p.parent.resolve() == Path(gains_dir).resolve():
                        attach(f"{GAIN_SETS}{p.name}", p.read_bytes(), "application/json")
        mission = getattr(task, "m", None)  # guidance: the onboard mission data that flew
        if mission is not None and hasattr(mission, "path"):
            attach(f"{name}.mission.toml", Path(mission.path).read_bytes(), "application/toml")
        mission_path = getattr(task, "mission_path", None)  # attitude_ref from a mission file
        if mission_path is not None:
            attach(f"{name}.mission.toml", Path(mission_path).read_bytes(), "application/toml")


def touched_sections(sets: Iterable[str]) -> set[str]:
    """The sections whose files a list of --set KEY=VALUE re-chooses."""
    out = set()
    for s in sets:
        key = s.split("=", 1)[0].strip()
        section, _, rest = key.partition(".")
        if section in FILE_KEYS and (not rest or rest.split(".")[0] in FILE_KEYS[section]):
            out.add(section)
    return out


def from_recording(resolved: dict[str, Any], atts: dict[str, bytes], keep_disk: set[str], tmp: Path) -> dict[str, Any]:
    """A copy of ``resolved`` whose file keys point at the recorded files, written under ``tmp``.

    Sections in ``keep_disk`` (re-chosen by a --set) keep their disk files; a file the log does not hold
    (a log from before it was attached) is left to the disk as well.
    """
    r = copy.deepcopy(resolved)

    def put(name: str, data: bytes) -> str:
        p = tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
        return str(p)

    if "executive" not in keep_disk and "schedule.toml" in atts:
        r.setdefault("executive", {})["schedule"] = put("schedule.toml", atts["schedule.toml"])
    for section in ("guidance", "attitude_ref"):
        att = f"{section}.mission.toml"
        if section not in keep_disk and att in atts and isinstance(r.get(section), dict):
            r[section]["mission"] = put(f"{section}/{_mission_name(r[section])}", atts[att])
    if "lateral_law" not in keep_disk and "lateral_law.gains.json" in atts:
        _lateral_from_recording(r, atts, put, tmp / "gain_sets")
    return r


def _mission_name(section: dict[str, Any]) -> str:
    return Path(str(section.get("mission") or "mission.toml")).name


def _lateral_from_recording(
    r: dict[str, Any], atts: dict[str, bytes], put: Callable[[str, bytes], str], gains_dir: Path
) -> None:
    from bus.schema import validate_section
    from flight_sw.apps.lateral.task import SECTION, design_file

    ll = r.setdefault("lateral_law", {})
    cfg = validate_section(ll, SECTION, "[lateral_law]")
    flown = atts["lateral_law.gains.json"]
    flown_name = Path(cfg["gains"]).name if cfg["gains"] else design_file(cfg["design"])
    sets = {name[len(GAIN_SETS) :]: data for name, data in atts.items() if name.startswith(GAIN_SETS)}
    if sets:
        # the same names in one directory: the same gain_sets, in the same order (LAT_GAINSET indices)
        for name, data in sets.items():
            put(f"{gains_dir.name}/{name}", data)
        ll["gains_dir"] = str(gains_dir)
        if sets.get(flown_name) == flown:
            ll["gains"] = str(gains_dir / flown_name)
            return
    ll["gains"] = put(f"flown/{flown_name}", flown)
