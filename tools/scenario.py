"""Scenario files: load, apply ``--set`` overrides, validate every section, resolve.

A scenario is a TOML file whose sections belong to the packages that use them ([executive] and
task sections to the flight software, [plant] and model sections to the plant, [bus] to the
catalogue). This module knows which sections exist, applies ``--set a.b=value`` overrides with
the same validation as the file, and produces the *resolved* scenario: a JSON-able dict every
process reads, with the run parameters (tick, number of ticks, mode, seed) under ``run``.
"""

from __future__ import annotations

import copy
import datetime
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.catalogue import DEFAULT_DBC
from bus.faults import FaultError, parse_fault
from bus.schema import ConfigError, Field, suggest, validate_section
from flight_sw.apps.registry import TASK_NAMES, task_sections
from flight_sw.config import EXECUTIVE_SECTION, MONITOR_SECTION
from flight_sw.executive.schedule import load_schedule
from sim_plant.process import SECTION as PLANT_SECTION
from sim_plant.process import check_models, model_sections, noise_free_sensor_messages

MODES = ("lockstep", "realtime")

SCENARIO_SECTION = {
    "name": Field("str", "", doc="scenario name"),
    "description": Field("str", ""),
    # The time base is int64 nanoseconds: a longer run cannot be counted in it (and overflowed to inf ticks).
    "duration_s": Field("float", 20.0, minimum=0.0, maximum=9.2e9, doc="simulated time"),
    "seed": Field("int", 1, minimum=0, doc="seed of every random source"),
    "mode": Field("str", "lockstep", choices=MODES),
}
BUS_SECTION = {
    "dbc": Field("str", "", doc="message catalogue (default: bus/catalogue.dbc)"),
    "bitrate": Field("int", 1_000_000, minimum=10_000, maximum=1_000_000),
    "data_bitrate": Field("int", 2_000_000, minimum=10_000, maximum=16_000_000, doc="CAN FD data phase"),
    "periods_ms": Field("table", {}, doc="message period overrides, NAME = ms"),
    "offsets_ms": Field(
        "table", {}, doc="release offsets within the period, NAME = ms (spread the traffic over the ticks)"
    ),
}
# Read by fswemu mc only (tools/mc.py checks the contents); fswemu run ignores it.
MC_SECTION = {
    "runs": Field("int", 200, minimum=1, doc="cases per guidance mode"),
    "seed": Field("int", 1, minimum=0, doc="campaign seed: case k flies with seed 1_000_000 * seed + k"),
    "guidance": Field("list", ["none", "pa", "pa+psg"], doc="guidance modes, each flying every case"),
    "dispersions": Field("table", {}, doc="'section.key' = 3-sigma, added to the scenario's value (Gaussian)"),
}


def display_path(p: Path) -> Path:
    """A path as a user would type it: relative to the working directory when under it."""
    try:
        full = p.resolve()
    except (OSError, RuntimeError, ValueError):  # a NUL in the name, a symlink loop: shown as given; reading says why
        return p
    try:
        return full.relative_to(Path.cwd())
    except ValueError:
        return full


def known_sections() -> dict[str, dict[str, Field]]:
    out: dict[str, dict[str, Field]] = {
        "scenario": SCENARIO_SECTION,
        "executive": EXECUTIVE_SECTION,
        "monitor": MONITOR_SECTION,
        "bus": BUS_SECTION,
        "plant": PLANT_SECTION,
        "mc": MC_SECTION,
    }
    out.update(task_sections())
    # A section may be shared by a plant model and a task ([robot]: the robot and the experiment flown on it);
    # its keys are the union, and each side reads its own.
    for name, fields in model_sections().items():
        out[name] = {**out.get(name, {}), **fields}
    return out


@dataclass(frozen=True)
class Scenario:
    path: Path
    text: str
    resolved: dict[str, Any]
    notes: tuple[str, ...] = ()  # what the loader changed, and why: the runner prints them

    @property
    def name(self) -> str:
        return str(self.resolved["scenario"]["name"])


def parse_value(text: str) -> Any:
    """A --set value is TOML (numbers, booleans, arrays, quoted strings); anything else is a plain string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


# [monitor] tables keyed by a signal reference, "MESSAGE.signal": the key holds a dot
_SIGNAL_KEYED = ("range", "max_step")


def key_parts(key: str) -> list[str]:
    """The parts of a --set key: split at the dots, or, when it quotes a part, read as a TOML dotted key
    (monitor.range."AIR_RATES.p": a key that holds a dot, TOML's own syntax)."""
    if '"' not in key and "'" not in key:
        parts = key.split(".")
        if len(parts) > 3 and parts[0] == "monitor" and parts[1] in _SIGNAL_KEYED:
            ref = ".".join(parts[2:])
            raise ConfigError(
                f"--set {key}: [monitor] {parts[1]} keys are signal references ({ref!r}) and hold a dot: "
                f"quote the key, --set 'monitor.{parts[1]}.\"{ref}\"=...'"
            )
        return parts
    try:
        node: Any = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        raise ConfigError(
            f"--set {key}: not a dotted key; quote a part that holds a dot, as in TOML: "
            "--set 'monitor.range.\"AIR_RATES.p\"=[-1, 1]'"
        ) from None
    parts = []
    while isinstance(node, dict) and len(node) == 1:
        k, node = next(iter(node.items()))
        parts.append(k)
    return parts


def apply_set(raw: dict[str, Any], assignment: str) -> str:
    """Apply 'a.b.c=value' to the raw scenario; returns the dotted key (for error messages)."""
    key, sep, value = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE, e.g. --set lateral_law.max_age_ms=30")
    if not key.isprintable():  # no key has one, and echoed as it is it would break the one-line error
        raise ConfigError(f"--set {key!r}: a key cannot hold a control character (a newline or a tab?)")
    parts = key_parts(key)
    sections = known_sections()
    if parts[0] not in sections and parts[0] != "inject":
        raise ConfigError(f"--set {key}: unknown section {parts[0]!r}{suggest(parts[0], list(sections))}")
    if parts == ["inject"]:
        value_obj = parse_value(value.strip())
        if not isinstance(value_obj, list) or not all(isinstance(v, dict) for v in value_obj):
            raise ConfigError(
                "--set inject=...: expected an array of tables, e.g. "
                "inject=[{kind='overrun', task='lateral_law', frames=[100], extra_us=3000}]"
            )
        raw["inject"] = value_obj
        return key
    if len(parts) < 2:
        raise ConfigError(
            f"--set {key}: give section.key, e.g. {parts[0]}.{next(iter(sections.get(parts[0]) or ['key']))}"
        )
    node: Any = raw
    for i, p in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not (p.isascii() and p.isdigit()) or int(p) >= len(node):  # "²" is a digit int() refuses
                raise ConfigError(f"--set {key}: {'.'.join(parts[: i + 1])} is not an index of the list")
            node = node[int(p)]
        else:
            node = node.setdefault(p, {})
        if not isinstance(node, dict | list):
            raise ConfigError(f"--set {key}: {'.'.join(parts[: i + 1])} is not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise ConfigError(f"--set {key}: cannot set a list element by name")
    if len(parts) == 2 and parts[0] in sections and last not in sections[parts[0]]:
        known = sorted(sections[parts[0]])
        raise ConfigError(
            f"--set {key}: [{parts[0]}] has no key {last!r}{suggest(last, known)}; known keys: {', '.join(known)}"
        )
    node[last] = parse_value(value.strip())
    return key


def scenario_catalogue(resolved: dict[str, Any]) -> Any:
    """The catalogue as the processes of this scenario load it: its DBC with [bus] periods and offsets."""
    from bus.catalogue import load_catalogue

    bus = resolved["bus"]
    return load_catalogue(bus["dbc"], period_overrides_ms=bus["periods_ms"], offsets_ms=bus.get("offsets_ms"))


def load_scenario(
    path: Path | str,
    sets: list[str] | tuple[str, ...] = (),
    *,
    mode: str | None = None,
    duration_s: float | None = None,
    seed: int | None = None,
) -> Scenario:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{p}: scenario file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a scenario file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a text file ({exc.reason} at byte {exc.start})") from None
    except (OSError, ValueError) as exc:  # no permission, a NUL in the name, ...
        raise ConfigError(f"{p}: cannot read the scenario file: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    raw = copy.deepcopy(raw)
    overridden = [apply_set(raw, s) for s in sets]
    for name, value in (("mode", mode), ("duration_s", duration_s), ("seed", seed)):
        section = raw.setdefault("scenario", {}) if value is not None else None
        if isinstance(section, dict):  # otherwise resolve reports that [scenario] is not a table
            section[name] = value
    try:
        resolved = resolve(raw, p)
        notes = quiet_frozen_monitors(resolved)
    except ConfigError as exc:
        msg = str(exc)
        if not msg.startswith("/") and not msg.startswith(str(p)):
            msg = f"{p}: {msg}"
        hit = next((k for k in overridden if k.split(".")[-1] in msg), None)
        if hit:
            msg += f" (set with --set {hit})"
        raise ConfigError(msg) from None
    return Scenario(p, text, resolved, notes)


def quiet_frozen_monitors(resolved: dict[str, Any]) -> tuple[str, ...]:
    """Take [monitor] frozen_frames off the messages whose sensors are noise-free in this scenario.

    A noise-free sensor repeats its payload whenever the vehicle is steady, so the monitor would take it
    for stuck and the tasks would drop it (lateral.toml with --set aircraft.noise=false: 15 trips, the
    augmentation disengaged 97 times). The resolved scenario keeps what was flown; the note says why."""
    frozen = (resolved.get("monitor") or {}).get("frozen_frames")
    if not isinstance(frozen, dict) or not frozen:
        return ()
    quiet = noise_free_sensor_messages(resolved)
    off = [m for m in frozen if m in quiet]
    if not off:
        return ()
    resolved["monitor"]["frozen_frames"] = {m: n for m, n in frozen.items() if m not in quiet}
    reasons = sorted({quiet[m] for m in off})
    return (
        f"[monitor] frozen_frames is off for {', '.join(off)}: {'; '.join(reasons)}, and a noise-free sensor "
        "repeats its payload whenever the vehicle is steady (the monitor would take it for stuck)",
    )


def _no_datetimes(node: Any, path: tuple[str, ...] = ()) -> None:
    """TOML dates and times have no JSON form, and every process reads the resolved scenario as JSON:
    refuse them here, where the key can be named, not in json.dumps after the checks (a traceback)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _no_datetimes(v, (*path, str(k)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _no_datetimes(v, (*path, str(i)))
    elif isinstance(node, datetime.date | datetime.time):
        where = f"[{path[0]}] {'.'.join(path[1:])}" if len(path) > 1 else f"[{path[0]}]"
        raise ConfigError(f"{where} = {node.isoformat()}: a date or time is not a scenario value")


def resolve(raw: dict[str, Any], p: Path) -> dict[str, Any]:
    _no_datetimes(raw)
    sections = known_sections()
    for name, value in raw.items():
        if name == "inject":
            if not isinstance(value, list):
                raise ConfigError("inject must be [[inject]] tables")
            continue
        if name not in sections:
            known = sorted([*sections, "inject"])
            raise ConfigError(f"unknown section [{name}]{suggest(name, known)}; known sections: {', '.join(known)}")
    base = p.resolve().parent
    # The top-level keys of every section are checked here; each package checks the contents of its
    # own sections in depth when it builds from them (fswemu run does both before starting anything).
    for name, fields in sections.items():
        if name not in ("scenario", "bus", "executive") and name in raw:
            validate_section(raw[name], fields, f"[{name}]")
    if "plant" in raw:
        check_models(validate_section(raw["plant"], PLANT_SECTION, "[plant]")["models"])
    scen = validate_section(raw.get("scenario", {}), SCENARIO_SECTION, "[scenario]")
    scen["name"] = scen["name"] or p.stem
    scen["file"] = str(p.resolve())
    scen["dir"] = str(base)
    bus = validate_section(raw.get("bus", {}), BUS_SECTION, "[bus]")
    bus["dbc"] = str((base / bus["dbc"]).resolve()) if bus["dbc"] else str(DEFAULT_DBC)
    if bus["data_bitrate"] < bus["bitrate"]:
        raise ConfigError(
            f"[bus] data_bitrate = {bus['data_bitrate']} is below bitrate = {bus['bitrate']}: a CAN FD frame switches "
            "to its data rate, which is at least the nominal one"
        )
    for k, v in bus["periods_ms"].items():
        if isinstance(v, bool) or not isinstance(v, int | float) or v <= 0:
            raise ConfigError(f"[bus] periods_ms.{k} = {v!r} must be a positive number of ms")
    for k, v in bus["offsets_ms"].items():
        if isinstance(v, bool) or not isinstance(v, int | float) or v < 0:
            raise ConfigError(f"[bus] offsets_ms.{k} = {v!r} must be a non-negative number of ms")
    ex = validate_section(raw.get("executive", {}), EXECUTIVE_SECTION, "[executive]")
    try:
        schedule = load_schedule(display_path(base / ex["schedule"]), TASK_NAMES)
    except ConfigError as exc:
        if "schedule" in (raw.get("executive") or {}):
            raise
        # the user never wrote that path: say where it came from
        raise ConfigError(
            f"{exc} (the default [executive] schedule = {ex['schedule']!r}, relative to the scenario's folder: "
            "give the scenario an [executive] schedule)"
        ) from None
    tick_ns = schedule.minor_period_ns
    n_ticks = math.floor(scen["duration_s"] * 1e9 / tick_ns + 1e-9)
    if n_ticks < 1:
        raise ConfigError(
            f"[scenario] duration_s = {scen['duration_s']:g} is shorter than one minor frame ({tick_ns / 1e6:g} ms)"
        )
    resolved: dict[str, Any] = {k: copy.deepcopy(v) for k, v in raw.items()}
    resolved["scenario"] = scen
    resolved["bus"] = bus
    resolved["run"] = {
        "mode": scen["mode"],
        "seed": scen["seed"],
        "tick_ns": tick_ns,
        "n_ticks": n_ticks,
        "duration_s": n_ticks * tick_ns / 1e9,
        "epoch_ns": 0,
    }
    for i, inj in enumerate(resolved.get("inject", [])):
        if not isinstance(inj, dict):
            raise ConfigError(f"[[inject]] #{i} is not a table")
        try:
            parse_fault(inj, f"[[inject]] #{i}")  # structure here; names against the catalogue when built
        except FaultError as exc:
            raise ConfigError(f"{p}: {exc}") from None
    return resolved
