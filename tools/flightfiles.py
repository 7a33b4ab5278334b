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

from bus.catalogue import Catalogue, load_catalogue

GAIN_SETS = "lateral_law.gain_sets/"


def recorded_catalogue(resolved: dict[str, Any], attachments: dict[str, bytes], log: Path) -> Catalogue:
    """The catalogue the run flew: its ``catalogue.dbc`` attachment, with the scenario's [bus] periods and offsets.

    Raises KeyError when the log has no such attachment, CatalogueError when it does not load."""
    bus = resolved["bus"]
    return load_catalogue(
        log.with_name(f"{log.name}:catalogue.dbc"),  # errors name the log's attachment, not a file on disk
        text=attachments["catalogue.dbc"],
        period_overrides_ms=bus.get("periods_ms"),
        offsets_ms=bus.get("offsets_ms"),
    )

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


def from_recording(
    resolved: dict[str, Any], atts: dict[str, bytes], keep_disk: set[str], tmp: Path
) -> tuple[dict[str, Any], dict[str, str]]:
    """A copy of ``resolved`` whose file keys point at the recorded files, written under ``tmp``; and each
    written path (file or directory) with the path the run had read it from, for what the flight software
    reports of itself (a task's ``gains_file``: the file that flew, not the replay's temporary copy).

    Sections in ``keep_disk`` (re-chosen by a --set) keep their disk files; a file the log does not hold
    (a log from before it was attached) is left to the disk as well.
    """
    r = copy.deepcopy(resolved)
    base = Path(str(resolved.get("scenario", {}).get("dir", ".")))
    renames: dict[str, str] = {}

    def put(name: str, data: bytes, original: Path) -> str:
        p = tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
        renames[str(p)] = str(original)
        return str(p)

    if "executive" not in keep_disk and "schedule.toml" in atts:
        from flight_sw.config import EXECUTIVE_SECTION

        ex = r.setdefault("executive", {})
        named = ex.get("schedule") or EXECUTIVE_SECTION["schedule"].default
        ex["schedule"] = put("schedule.toml", atts["schedule.toml"], base / str(named))
    for section in ("guidance", "attitude_ref"):
        att = f"{section}.mission.toml"
        sec = r.get(section)
        if section not in keep_disk and att in atts and isinstance(sec, dict):
            original = base / sec["mission"] if sec.get("mission") else _default_mission()
            sec["mission"] = put(f"{section}/{original.name}", atts[att], original)
    if "lateral_law" not in keep_disk and "lateral_law.gains.json" in atts:
        _lateral_from_recording(r, atts, put, base, tmp / "gain_sets", renames)
    return r, renames


def _default_mission() -> Path:
    from flight_sw.apps.guidance.task import DEFAULT_MISSION

    return DEFAULT_MISSION


def _lateral_from_recording(
    r: dict[str, Any],
    atts: dict[str, bytes],
    put: Callable[[str, bytes, Path], str],
    base: Path,
    gains_dir: Path,
    renames: dict[str, str],
) -> None:
    from bus.schema import validate_section
    from flight_sw.apps.lateral.task import SECTION, design_file

    ll = r.setdefault("lateral_law", {})
    cfg = validate_section(ll, SECTION, "[lateral_law]")
    flown = atts["lateral_law.gains.json"]
    original_dir = base / cfg["gains_dir"]
    original = base / cfg["gains"] if cfg["gains"] else original_dir / design_file(cfg["design"])
    sets = {name[len(GAIN_SETS) :]: data for name, data in atts.items() if name.startswith(GAIN_SETS)}
    if sets:
        # the same names in one directory: the same gain_sets, in the same order (LAT_GAINSET indices)
        for name, data in sets.items():
            put(f"{gains_dir.name}/{name}", data, original_dir / name)
        ll["gains_dir"] = str(gains_dir)
        renames[str(gains_dir)] = str(original_dir)
        if sets.get(original.name) == flown and original.parent == original_dir:
            ll["gains"] = str(gains_dir / original.name)
            return
    ll["gains"] = put(f"flown/{original.name}", flown, original)


def recorded_text(text: str, renames: dict[str, str]) -> str:
    """A message naming a temporary copy names the file the run read instead (an error from building)."""
    for tmp in sorted(renames, key=len, reverse=True):
        text = text.replace(tmp, f"{renames[tmp]} (the log's copy)")
    return text


def as_recorded(obj: Any, renames: dict[str, str]) -> Any:
    """``obj`` (JSON-like) with every path ``from_recording`` wrote replaced by the path the run read."""
    if isinstance(obj, str):
        for tmp in sorted(renames, key=len, reverse=True):  # a file before the directory holding it
            if obj == tmp or obj.startswith(tmp + "/"):
                return renames[tmp] + obj[len(tmp) :]
        return obj
    if isinstance(obj, dict):
        return {k: as_recorded(v, renames) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [as_recorded(v, renames) for v in obj]
    return obj
