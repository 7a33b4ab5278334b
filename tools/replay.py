"""``fswemu replay RUN.mcap``: re-run the flight software alone on the frames it was given, and compare.

The flight software's only inputs are bus frames and its configuration (flight_sw/executive/task.py), and a
run.mcap holds both: every frame on the bus as the hub stamped it (/can/frames: delivery time, queue time,
sequence number, sender, bytes), the resolved scenario, the schedule and the catalogue (attachments). Replay
rebuilds the packets the flight software received (the plant's frames and any other node's, in sequence order,
one packet per run of consecutive sequence numbers from one sender, as the hub forwarded them), feeds them to
the same executive behind the same lockstep barrier the process uses, and compares what it sends with what the
recorded flight software sent: message by message, each frame with the recorded one of the same queue time
(what is left, and realtime runs, in order), every byte and the queue time. No plant, no hub.

``--set KEY=VALUE`` changes the configuration (other gains, guidance mode, shaper): a what-if on the same
inputs, and the report says where the outputs first differ. A salvaged crash log replays up to its end
(the frames after the last complete tick are not fed).

A realtime run's frames were consumed as they arrived on the wall clock: the log's /fsw/frame records say
which input frames each minor frame had (last_seq) and /fsw/timing how long each activation took (it moved
the executive's clock, hence its inputs' freshness); replay feeds and times each frame exactly so, and
compares the frames' contents (their queue times were the host's clock).
"""

from __future__ import annotations

import copy
import gc
import json
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from bus.catalogue import Catalogue
from bus.faults import HANDSHAKE_MESSAGES
from bus.schema import ConfigError
from bus.telemetry import REC_HELLO, RecordReader, TelemetryLink, pack_json
from bus.wire import (
    FLAG_BRS,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FRAME_HEADER,
    FSW_NODE_ID,
    PACKET_HEADER,
    PKT_FRAMES,
    PLANT_NODE_ID,
)
from flight_sw.executive.task import EVENT_INFO
from tools.flightfiles import (
    as_recorded,
    attach_flight_files,
    from_recording,
    recorded_catalogue,
    recorded_text,
    touched_sections,
)
from tools.runlog.reader import iter_topic_data, log_error_text, read_attachments, read_run_summary, require_run_log

# the nodes whose ids a run asks for (bus.wire); any other sender's id comes from its node_joined event
_KNOWN_NODE_IDS = {"hub": 0, "fsw": FSW_NODE_ID, "plant": PLANT_NODE_ID}


class ReplayError(ValueError):
    pass


@dataclass(frozen=True)
class Frame:
    t_ns: int  # delivered
    tq_ns: int  # queued by the sender
    seq: int
    can_id: int
    flags: int
    data: bytes
    sender: str
    message: str


@dataclass
class Recorded:
    resolved: dict[str, Any]
    catalogue: Catalogue
    plant: list[Frame] = field(default_factory=list)
    fsw: list[Frame] = field(default_factory=list)
    complete: bool = True
    # realtime logs: the minor frames as they ran (frame, start, ready, skipped, catch_up, last input seq)
    # and each activation's measured execution time per task, in order
    frames: list[tuple[int, int, int, bool, bool, int]] = field(default_factory=list)
    exec_ns: dict[str, list[int]] = field(default_factory=dict)
    # ground commands (MAVLink) as the flight software applied them: /fsw/uplink, re-applied at the same frames
    uplink: list[dict[str, Any]] = field(default_factory=list)
    # the log's attachments (the files the flight software was built from), and the sections whose files a
    # --set re-chose (those come from the disk)
    attachments: dict[str, bytes] = field(default_factory=dict)
    files_from_disk: set[str] = field(default_factory=set)
    # the recorded run ended on a failure (a process died): its flight software stopped before the end
    failed: bool = False
    # each sender's node id (/can/frames names them): a rebuilt packet keeps the sender the hub stamped
    node_ids: dict[str, int] = field(default_factory=lambda: dict(_KNOWN_NODE_IDS))
    # the events the flight software logged for the ground commands of ``uplink``, in time order:
    # (t_ns, level, name, text, task)
    uplink_events: list[tuple[int, int, str, str, str]] = field(default_factory=list)
    # when the flight software's CAN controller was bus-off (its events): what it sent then never reached
    # the bus, so the log cannot hold it
    bus_off: list[tuple[int, int]] = field(default_factory=list)
    # what the recorded run logged that a replay cannot log again, copied into the replay's log (marked
    # COPIED): the ground link's events and the process's own notes on /fsw/events, (t_ns, level, name,
    # text, task); and every /plant/events and /run/events event (no plant, no runner), (t_ns, level, name,
    # text, file)
    copied_events: list[tuple[int, int, str, str, str]] = field(default_factory=list)
    plant_events: list[tuple[int, int, str, str, str]] = field(default_factory=list)
    run_events: list[tuple[int, int, str, str, str]] = field(default_factory=list)

    @property
    def realtime(self) -> bool:
        return bool(self.resolved["run"]["mode"] == "realtime")


def _flags(m: dict[str, Any]) -> int:
    return (
        (FLAG_EXTENDED if m.get("extended") else 0)
        | (FLAG_FD | FLAG_BRS if m.get("fd") else 0)
        | (FLAG_ERROR if m.get("error") else 0)
    )


# sections whose keys a replay cannot honour: the recording fixed them (what the plant did, for how long)
REPLAY_FIXED = frozenset({"scenario", "run", "plant"})
# [bus] keys that cannot change a replay: the frames were timed on the recorded wire and the catalogue is the
# log's attachment (periods_ms and offsets_ms stay: they change the flight software's catalogue, as in a run)
REPLAY_FIXED_BUS = frozenset({"dbc", "bitrate", "data_bitrate"})
_JOINED = re.compile(r"'(.*)' \(node (\d+)\) joined")
# the events the flight software logs for a ground command it applies (flight_sw/mavlink/link.py), by action;
# a replay re-applies the command without the link, so it logs the recorded ones
_UPLINK_EVENTS = {"param_set": "param_set", "hold": "ground_hold", "resume": "ground_resume", "abort": "ground_abort"}
# Every other event of the ground link (its task tag, "mavlink": param_refused, command_refused,
# command_failed, fault_commanded, hold_timeout, uplink_error, ...) answered the ground, which a replay does
# not have: it is copied. The executive logs these for any task, the mavlink task too, and a replay logs them
# again itself.
_EXECUTIVE_TASK_EVENTS = frozenset({"deadline_missed", "injected_overrun"})
# the flight-software process's own events (flight_sw/process.py), which the replay's executive does not log
_PROCESS_EVENTS = frozenset(
    {"mavlink_link", "mavlink_unavailable", "sched_fifo_granted", "sched_fifo_refused", "executive_end"}
)
# what a copied event's text ends with: the replay did not do it, the recorded run did
COPIED = " [copied from the recording]"


def _copied(text: str) -> str:
    return text if text.endswith(COPIED) else text + COPIED  # a replay of a replay's log marks it once


def _fixed_key(key: str) -> str | None:
    """Why ``--set key`` cannot change a replay (None: it can)."""
    from bus.schema import ConfigError
    from flight_sw.apps.registry import task_sections
    from sim_plant.process import model_sections
    from tools.scenario import key_parts

    try:
        parts = key_parts(key)  # as --set reads it: '"aircraft".noise' is aircraft.noise
    except ConfigError:
        return None  # a malformed key: applying it says why
    section = parts[0]
    sub = parts[1] if len(parts) > 1 else ""
    if section in REPLAY_FIXED:
        return f"[{section}] (duration, mode, seed, the plant) is the recording's and cannot change"
    if section == "mc":
        return "[mc] is the Monte Carlo campaign's (fswemu mc), not the flight software's, and cannot change"
    if section == "bus" and sub in REPLAY_FIXED_BUS:
        return (
            f"[bus] {sub} is the recording's and cannot change: the replay feeds the recorded frames as the hub "
            "timed them, with the catalogue the run flew"
        )
    tasks = task_sections()
    # a section both a model and a task read ([robot]): only the task's keys change the flight software
    if section in model_sections() and (section not in tasks or sub not in tasks[section]):
        what = f"[{section}] {sub}" if section in tasks else f"[{section}]"
        return (
            f"{what} is the plant model's: the replay feeds the recorded sensor frames, so what the plant did is "
            "the recording's and cannot change"
        )
    return None


def _check_inject(before: list[Any], after: list[Any], realtime: bool) -> None:
    """A --set inject can add or change only what the replayed flight software does itself: its overruns
    (lockstep). A bus or plant fault is in the recorded frames; a realtime run's overruns are in its recorded
    execution times and in the frames each minor frame consumed."""
    from bus.faults import OWNER

    def fixed(f: Any) -> bool:
        kind = f.get("kind") if isinstance(f, dict) else None
        # an unknown kind is not judged here: building the flight software refuses it by name
        return isinstance(kind, str) and kind in OWNER and (OWNER[kind] != "fsw" or realtime)

    was = [f for f in before if fixed(f)]
    now = [f for f in after if fixed(f)]
    if was == now:
        return
    # the first fault added (or changed), else the first one taken away; else the same faults reordered
    hit = next((f for f in now if f not in was), None) or next((f for f in was if f not in now), None)
    hit = hit if hit is not None else (now or was)[0]
    kind = hit["kind"]
    if OWNER[kind] == "fsw":
        why = (
            "an overrun cannot change in a realtime replay: the recorded execution times hold the run's overruns, "
            "and which input frames each minor frame had is the recording's"
        )
    else:
        why = (
            f"a {kind} fault is the {OWNER[kind]}'s: the replay feeds the recorded frames, so what the {OWNER[kind]} "
            "did is the recording's and cannot change (a lockstep replay takes overrun faults)"
        )
    raise ReplayError(f"--set inject: {why}")


def load_recorded(path: Path, sets: Sequence[str] = ()) -> Recorded:
    try:
        return _load_recorded(path, sets)
    except ReplayError:
        raise
    except (FileNotFoundError, msgspec.DecodeError, KeyError, TypeError, ValueError) as exc:
        raise ReplayError(log_error_text(path, exc)) from None


def _load_recorded(path: Path, sets: Sequence[str]) -> Recorded:
    summ = read_run_summary(path)
    require_run_log(path, summ)  # an empty file, another program's MCAP: named as review names them
    atts = read_attachments(path)
    for need in ("scenario.resolved.json", "catalogue.dbc"):
        if need not in atts:
            raise ReplayError(f"{path}: no {need} attachment (not a fswemu run log, or one too old to replay)")
    resolved = json.loads(atts["scenario.resolved.json"])
    resolved = copy.deepcopy(resolved)
    if sets:
        from tools.scenario import apply_set

        realtime = resolved["run"]["mode"] == "realtime"
        before = copy.deepcopy(resolved.get("inject", []))
        for s in sets:
            key = s.split("=", 1)[0].strip()
            why = _fixed_key(key)
            if why is not None:
                raise ReplayError(
                    f"--set {key}: a replay flies the recorded run's inputs; {why} (--set a flight-software key: "
                    "lateral_law.design, executive.lateness_policy, ...)"
                )
            try:
                apply_set(resolved, s)
            except ConfigError as exc:
                raise ReplayError(str(exc)) from None
        after = resolved.get("inject", [])
        _check_inject(before, after if isinstance(after, list) else [], realtime)
    cat = recorded_catalogue(resolved, atts, path)
    # A run that ended wrote its summary; a crashed (or salvaged) log did not, and ends mid-run.
    rec = Recorded(
        resolved,
        cat,
        complete=summ.complete and "summary" in summ.metadata,
        attachments=atts,
        files_from_disk=touched_sections(sets),
        failed=summ.metadata.get("summary", {}).get("status") == "failed",
    )
    raw = [data for _topic, _t, data in iter_topic_data(path, ["/can/frames"])]
    # one JSON array for all of them: msgspec's decoder, without a call per message (a 120 s lateral log has 84k)
    for m in msgspec.json.decode(b"[" + b",".join(raw) + b"]"):
        fr = Frame(
            m["t_ns"], m["tq_ns"], m["seq"], m["id"], _flags(m), bytes.fromhex(m["data"]), m["sender"], m["message"]
        )
        # everything the flight software did not send itself was its input: the plant's, and any other
        # node's (a babbling one, a python-can tool on the bus)
        (rec.fsw if fr.sender == "fsw" else rec.plant).append(fr)
    del raw
    rec.plant.sort(key=lambda f: f.seq)
    rec.fsw.sort(key=lambda f: f.seq)
    rec.uplink = sorted(
        (json.loads(data) for _topic, _t, data in iter_topic_data(path, ["/fsw/uplink"])), key=lambda u: u["frame"]
    )
    applied = {r.get("action") for r in rec.uplink}
    logged = {_UPLINK_EVENTS[a] for a in applied if a in _UPLINK_EVENTS}
    if rec.realtime and "fault_armed" in applied:
        logged.add("fault_armed")  # lockstep re-arms the overrun, and the executive logs it again
    start: int | None = None
    for _topic, t, data in iter_topic_data(path, ["/fsw/events"]):
        ev = json.loads(data)
        name = ev.get("name")
        if name == "bus_off" and start is None:
            start = t
        elif name == "bus_restarted" and start is not None:
            rec.bus_off.append((start, t))
            start = None
        elif name in logged:
            task = str(ev.get("file", ""))
            rec.uplink_events.append(
                (t, int(ev.get("level", 2)), name, str(ev.get("message", "")), "" if task == "fsw" else task)
            )
        elif (
            (ev.get("file") == "mavlink" and name not in _EXECUTIVE_TASK_EVENTS)
            or (ev.get("file") == "fsw" and name in _PROCESS_EVENTS)
            # a realtime replay does not burn the injected overruns again (the recorded times hold them)
            or (rec.realtime and name == "injected_overrun")
        ):
            task = str(ev.get("file", ""))
            rec.copied_events.append(
                (t, int(ev.get("level", 2)), str(name), str(ev.get("message", "")), "" if task == "fsw" else task)
            )
    if start is not None:
        rec.bus_off.append((start, 1 << 62))
    for topic, t, data in iter_topic_data(path, ["/run/events", "/plant/events"]):
        ev = json.loads(data)
        copied = (t, int(ev.get("level", 2)), str(ev.get("name", "")), str(ev.get("message", "")), str(ev.get("file")))
        (rec.run_events if topic == "/run/events" else rec.plant_events).append(copied)
        hit = _JOINED.search(str(ev.get("message", ""))) if ev.get("name") == "node_joined" else None
        if hit:
            rec.node_ids[hit.group(1)] = int(hit.group(2))
    rec.copied_events.sort(key=lambda e: e[0])
    if rec.realtime:
        # Which input frames each minor frame consumed (last_seq) and how long each activation took on this
        # host (which moved the executive's clock): what makes a realtime run replayable.
        for topic, _t, data in iter_topic_data(path, ["/fsw/frame", "/fsw/timing"]):
            m = json.loads(data)
            if topic == "/fsw/frame":
                rec.frames.append(
                    (
                        m["frame"],
                        m["t_start_ns"],
                        m["t_ready_ns"],
                        bool(m["skipped"]),
                        bool(m["catch_up"]),
                        int(m["last_seq"]),
                    )
                )
            elif not m["safe_mode_skipped"]:
                rec.exec_ns.setdefault(m["task"], []).append(round(m["exec_target_us"] * 1000))
        rec.frames.sort(key=lambda f: f[0])
    if not rec.plant:
        raise ReplayError(f"{path}: no plant frames in /can/frames: nothing to replay")
    return rec


def _node_id(node_ids: dict[str, int], sender: str) -> int:
    nid = node_ids.get(sender)
    if nid is None:
        # a node the logger never saw join is logged by its id; a name it cannot place is the plant's
        nid = int(sender) if sender.isascii() and sender.isdigit() and int(sender) < 256 else PLANT_NODE_ID
    return nid


def _packets(frames: list[Frame], node_ids: dict[str, int], cuts: Sequence[int] = ()) -> list[bytes]:
    """The input packets as the hub forwarded them: from each SYNC, its run of consecutive sequence numbers
    from one sender (a babbling node's burst, a delayed frame's release, are packets of their own).

    ``cuts``: sequence numbers a packet must end at (a realtime minor frame consumed the frames up to one:
    one that a lost SYNC or a fault left in the middle of a run is where the frame saw it end)."""
    out: list[bytes] = []
    run: list[Frame] = []
    run_node = -1
    ends = sorted(set(cuts))
    ci = 0

    def flush() -> None:
        parts = [PACKET_HEADER.pack(PKT_FRAMES, run_node, len(run))]
        for f in run:
            parts.append(
                FRAME_HEADER.pack(f.t_ns, f.tq_ns, f.seq, f.can_id, f.flags, len(f.data), run_node, 0) + f.data
            )
        out.append(b"".join(parts))

    for f in frames:
        node = _node_id(node_ids, f.sender)
        while ci < len(ends) and run and ends[ci] < run[-1].seq:
            ci += 1
        cut = bool(run) and ci < len(ends) and run[-1].seq <= ends[ci] < f.seq
        # the plant sends one packet a tick, SYNC first
        if run and (
            cut or f.seq != run[-1].seq + 1 or node != run_node or f.message == "SYNC" or len(run) >= 255
        ):
            flush()
            run = []
        if not run:
            run_node = node
        run.append(f)
    if run:
        flush()
    return out


class _LogTee(TelemetryLink):
    """The executive's telemetry, straight into a RunLogger (as the logger process would get it)."""

    def __init__(self, logger: Any) -> None:
        super().__init__(None)
        self.logger = logger
        self.reader = RecordReader()

    def flush(self) -> None:
        if self._buf:
            self.reader.feed(bytes(self._buf))
            self._buf.clear()
            for r in self.reader:
                self.logger.on_record("fsw", r)


class _BusLog:
    """Both sides' frames into the replay's log: the recorded plant packets as they were, the replayed flight
    software's timed by the same bus model the hub uses, on a wire that also carries the plant's frames."""

    def __init__(self, logger: Any, bitrate: int, data_bitrate: int) -> None:
        from bus.model import BusModel

        self.logger = logger
        self.bus = BusModel(bitrate, data_bitrate)
        self.seq = 0

    def plant(self, pkt: bytes) -> None:
        copy_ = bytearray(pkt)
        self.seq = max(self.seq, self.bus.stamp(copy_, len(copy_), pkt[1], self.seq))
        self.logger.on_bus_frames(pkt)

    def fsw(self, frames: list[tuple[int, int, int, bytes]]) -> None:
        from bus.wire import FSW_NODE_ID, pack_frames

        buf = bytearray(pack_frames(FSW_NODE_ID, frames))
        s = self.bus.stamp(buf, len(buf), FSW_NODE_ID, self.seq)
        if s >= 0:
            self.seq = s
        self.logger.on_bus_frames(bytes(buf))


class _UplinkReplay:
    """The recorded ground commands, applied where the flight software applied them: a parameter change
    before the frame it was in force from, an abort at its frame boundary (hold, resume and faults change
    nothing a replay sees: simulation time stood still, and faults come in through the recorded frames)."""

    def __init__(self, ex: Any, rec: Recorded, copy_events: bool = True) -> None:
        from flight_sw.mavlink.params import ParamTable

        self.ex = ex
        self.params = ParamTable.collect(ex)
        self.todo = list(rec.uplink)
        self.events = list(rec.uplink_events)
        self.copied = list(rec.copied_events) if copy_events else []

    def __call__(self, _k: int) -> None:
        from flight_sw.mavlink.params import ParamError

        ex = self.ex
        while self.todo and int(self.todo[0]["frame"]) <= ex.next_frame:
            r = self.todo.pop(0)
            if r.get("action") == "param_set":
                try:
                    self.params.set(str(r["name"]), float(r["new"]))
                except (ParamError, KeyError) as exc:
                    raise ReplayError(
                        f"recorded parameter change at frame {r['frame']} cannot be re-applied: {exc}"
                    ) from None
            elif r.get("action") == "abort":
                ex.request_stop(str(r.get("text", "ended by the ground")))
            elif r.get("action") == "fault_armed" and ex.config.mode != "realtime":
                # a run-time overrun, with the frames it was armed for (a realtime recording's execution
                # times already hold it); the executive logs it again, record and event
                ex.control({"op": "inject", "fault": r["fault"]})
                continue
            self._log(r)
        self._copy(ex.next_frame * ex.period_ns)

    def _copy(self, until_ns: int) -> None:
        """The recorded link's (and process's) events up to ``until_ns`` into the replay's telemetry, marked:
        where the link logged them, after the frame the ground's message came in."""
        while self.copied and self.copied[0][0] <= until_ns:
            t, level, name, text, task = self.copied.pop(0)
            self.ex.event(level, name, _copied(text), t_ns=t, task=task)

    def drain(self) -> None:
        """What is left at the end of the replay (the recorded executive's end, a last command's answer)."""
        self._copy(1 << 62)

    def _log(self, r: dict[str, Any]) -> None:
        """The command's record and the flight software's events for it into the replay's telemetry, as the
        link put them (the replay's log is a recording of the same run: replayed, it applies them again)."""
        from bus.telemetry import REC_UPLINK

        ex = self.ex
        t = int(r["t_ns"])
        ex.telemetry.put(pack_json(REC_UPLINK, t, {k: v for k, v in r.items() if k != "t_ns"}))
        action = str(r.get("action"))
        name = "fault_armed" if action == "fault_armed" else _UPLINK_EVENTS.get(action)
        for i, (te, level, ename, text, task) in enumerate(self.events):
            if te == t and ename == name:
                del self.events[i]
                ex.event(level, ename, text, t_ns=t, task=task)
                break


def replay(
    rec: Recorded, logger: Any | None = None, *, apply_uplink: bool = True
) -> tuple[list[tuple[int, int, int, int, bytes]], dict[str, int]]:
    """Run the flight software on the recorded plant packets: its frames as (frame, tq, can_id, flags, data).

    ``logger``: a tools.logsink.RunLogger that gets the replay's telemetry and bus traffic (``--out``).
    ``apply_uplink``: re-apply the recorded ground commands (parameter changes, an abort) at their frames."""
    from flight_sw.config import build_flight_software
    from flight_sw.executive.executive import Executive

    with tempfile.TemporaryDirectory(prefix="fswemu-replay-") as tmp:
        # what flew, from the log: not what is on disk today (a gains file tuned since, a project moved)
        resolved, renames = from_recording(rec.resolved, rec.attachments, rec.files_from_disk, Path(tmp))
        try:
            fsw = build_flight_software(resolved, rec.catalogue)
        except (ConfigError, ValueError) as exc:
            raise ReplayError(recorded_text(str(exc), renames)) from None
        files: list[tuple[str, bytes, str]] = []
        attach_flight_files(lambda name, data, media: files.append((name, data, media)), fsw)
    sent: list[tuple[int, int, int, int, bytes]] = []
    holder: list[Executive] = []
    bus = (
        _BusLog(logger, int(rec.resolved["bus"]["bitrate"]), int(rec.resolved["bus"]["data_bitrate"]))
        if logger
        else None
    )

    def send(frames: list[tuple[int, int, int, bytes]]) -> None:
        k = holder[0].next_frame if holder else 0
        sent.extend((k, tq, cid, fl, data) for tq, cid, fl, data in frames)
        if bus is not None:
            bus.fsw(frames)

    cost = fsw.cost_model
    if rec.realtime:
        taken = dict.fromkeys(rec.exec_ns, 0)

        def recorded(a: Any, _wall: int, _cpu: int, _work: int) -> int:
            i = taken.get(a.task, 0)
            times = rec.exec_ns.get(a.task, [])
            taken[a.task] = i + 1
            return times[i] if i < len(times) else 0

        cost = recorded
    tel: TelemetryLink = _LogTee(logger) if logger is not None else TelemetryLink(None)
    ex = Executive(
        fsw.schedule,
        fsw.tasks,
        rec.catalogue,
        fsw.config,
        send,
        tel,
        # realtime: the recorded execution times already hold the injected overruns (burning them again
        # here would count them twice); lockstep: the cost model adds them, as in the run
        injections=() if rec.realtime else fsw.injections,
        cost_model=cost,
    )
    holder.append(ex)
    hook = None
    # the copies are for the replay's log only: without one, no hook a frame for them
    if apply_uplink and (rec.uplink or (logger is not None and rec.copied_events)):
        # no socket: the replay's only ground is the log
        hook = ex.post_frame = _UplinkReplay(ex, rec, copy_events=logger is not None)
    if logger is not None:
        hello = as_recorded(fsw.hello(ex.task_names, rec.resolved["run"]["mode"]), renames)  # not the temp copies
        tel.put(pack_json(REC_HELLO, 0, {**hello, "replay": True}))
        # the replay's log starts as a run's does, and says what it is
        ex.event(
            EVENT_INFO,
            "executive_start",
            f"executive started (replay of a recorded {rec.resolved['run']['mode']} run): "
            f"{fsw.schedule.minor_frame_hz:g} Hz minor frame, {len(ex.task_names)} tasks "
            f"({', '.join(ex.task_names)}), lateness policy {fsw.config.policy.kind}",
            t_ns=0,
        )
        logger.attach("scenario.resolved.json", json.dumps(rec.resolved, indent=1).encode(), "application/json")
        logger.attach("catalogue.dbc", rec.catalogue.text, "text/plain")
        for name, data, media in files:  # what this replay flew: its log replays the same way
            logger.attach(name, data, media)
    # As in the flight-software process: the recording and everything built so far out of the collector's
    # sight, or a full collection walking the recorded frames costs an activation tens of ms (a false overrun
    # in the replay's own timing)
    gc.collect()
    gc.freeze()
    try:
        _run_recorded(rec, ex, fsw, bus, hook.drain if hook is not None else None)
    finally:
        gc.unfreeze()
    return sent, ex.counters.as_dict()


def _run_recorded(rec: Recorded, ex: Any, fsw: Any, bus: _BusLog | None, drain: Any = None) -> None:
    """``drain``: called after the last frame, before the executive's final records."""
    from flight_sw.executive.timesource import LockstepBarrier, expected_inputs

    if rec.realtime:
        _replay_realtime(rec, ex, bus)
        if drain is not None:
            drain()
        ex.finish(ex.next_frame * ex.period_ns)
        return
    barrier = LockstepBarrier(
        ex,
        int(rec.resolved["run"]["n_ticks"]),
        expected_inputs(
            rec.catalogue, "PLANT", fsw.schedule.minor_period_ns, fsw.schedule.hyperperiod, fsw.consumed_messages
        ),
    )
    for pkt in _packets(rec.plant, rec.node_ids):
        if bus is not None:
            bus.plant(pkt)
        barrier.feed(pkt)
        if barrier.done:
            break
    if drain is not None:
        drain()
    ex.finish(ex.next_frame * ex.period_ns)


def _replay_realtime(rec: Recorded, ex: Any, bus: _BusLog | None) -> None:
    """Each minor frame as it ran: the input frames it had (up to its last_seq), then the frame (or its skip)."""
    frames = rec.frames
    # a packet ends where a minor frame's inputs did, so that each frame has exactly the frames up to its last_seq
    packets = _packets(rec.plant, rec.node_ids, [f[5] for f in frames])
    last_seqs = [_packet_last_seq(p) for p in packets]
    i = 0
    for j, (k, start, ready, skipped, catch_up, last_seq) in enumerate(frames):
        while i < len(packets) and last_seqs[i] <= last_seq:
            if bus is not None:
                bus.plant(packets[i])
            ex.inputs.ingest(packets[i])
            i += 1
        # One wake-up's decision is counted once, before its first frame, as Executive.apply_plan does:
        # a run of skipped frames is one skip event, a run of catch-up frames after a frame one catch-up.
        if skipped and (j == 0 or not frames[j - 1][3]):
            n = 1
            while j + n < len(frames) and frames[j + n][3]:
                n += 1
            ex.give_up(range(k, k + n), start, ex.config.policy.kind == "safe_mode")
        if not skipped and not catch_up and j + 1 < len(frames) and frames[j + 1][4]:
            ex.counters.multi_slot_catchups += 1
        if skipped:
            ex.skip_frame(k, start)
        else:
            ex.run_frame(k, start, ready, catch_up=catch_up)


def _packet_last_seq(pkt: bytes) -> int:
    """The sequence number of a rebuilt packet's last frame."""
    off = PACKET_HEADER.size
    seq = -1
    while off < len(pkt):
        _t, _tq, seq, _id, _fl, length, _snd, _r = FRAME_HEADER.unpack_from(pkt, off)
        off += FRAME_HEADER.size + length
    return seq


def compare(rec: Recorded, sent: list[tuple[int, int, int, int, bytes]]) -> dict[str, Any]:
    """Per message, frame by frame (paired by queue time in lockstep, in order otherwise): bytes and queue
    time; the first divergence in time order."""
    cat = rec.catalogue
    by_key = {(m.frame_id, m.is_extended): m for m in cat.messages}
    fsw_frames = rec.fsw
    realtime = rec.realtime
    beyond = 0
    if not rec.complete or rec.failed:
        # The log ends mid-run, possibly inside a tick, or the run's flight software died (the plant had sent
        # the next tick already): compare the ticks it holds completely, up to the last recorded FRAME_DONE;
        # what the replay sends later was never recorded.
        done = [f for f in fsw_frames if f.message == "FRAME_DONE"]
        if realtime:
            # The replay runs the minor frames the log's /fsw/frame records hold, and those can end before
            # the recorded traffic does (a crash cuts the telemetry and the bus records at different points):
            # compare up to the last frame both hold, by frame (the queue times were the host's clock).
            spec = cat.message("FRAME_DONE")
            last = rec.frames[-1][0] if rec.frames else -1
            done = [f for f in done if int(spec.decode(f.data)[0]) <= last]
            last = max((int(spec.decode(f.data)[0]) for f in done), default=-1)
            beyond = sum(1 for s in sent if s[0] > last)
            sent = [s for s in sent if s[0] <= last]
        horizon = max((f.tq_ns for f in done), default=-1)
        if not realtime:
            beyond = sum(1 for s in sent if s[1] > horizon)
            sent = [s for s in sent if s[1] <= horizon]
        fsw_frames = [f for f in fsw_frames if f.tq_ns <= horizon]
    recorded: dict[str, list[Frame]] = {}
    for f in fsw_frames:
        recorded.setdefault(f.message, []).append(f)
    replayed: dict[str, list[tuple[int, int, int, int, bytes]]] = {}
    for s in sent:
        m = by_key.get((s[2] & 0x1FFFFFFF, bool(s[3] & FLAG_EXTENDED)))
        replayed.setdefault(m.name if m else f"0x{s[2]:x}", []).append(s)
    differing: dict[str, int] = {}
    first: dict[str, Any] | None = None
    compared = 0
    bus_off_dropped = 0
    for name in sorted(set(recorded) | set(replayed)):
        a, b = recorded.get(name, []), replayed.get(name, [])
        n = 0
        pairs: list[tuple[Frame | None, tuple[int, int, int, int, bytes] | None]]
        if realtime:
            # the queue times were this host's clock: occurrence by occurrence, less what the replay sent while
            # the recorded controller was bus-off (its queue times follow the recorded frame starts, on the
            # clock the bus-off events were stamped with)
            kept = (
                b
                if name in HANDSHAKE_MESSAGES  # the simulation's own, which bus faults leave alone
                else [s for s in b if not any(t0 <= s[1] < t1 for t0, t1 in rec.bus_off)]
            )
            bus_off_dropped += len(b) - len(kept)
            b = kept
            pairs = [(a[i] if i < len(a) else None, b[i] if i < len(b) else None) for i in range(max(len(a), len(b)))]
        else:
            # lockstep: a frame is known by its simulated queue time, so a frame missing on one side (sent
            # while the controller was bus-off) does not shift every later one against the other
            pairs, bus_off_only = _pair_by_queue_time(a, b, rec.bus_off)
            bus_off_dropped += bus_off_only
        for ra, rb in pairs:
            if ra is not None and rb is not None:
                compared += 1
                # realtime: the queue time was this host's clock; the contents are what must be the same
                if ra.data == rb[4] and (realtime or ra.tq_ns == rb[1]):
                    continue
            n += 1
            t = ra.tq_ns if ra is not None else rb[1] if rb is not None else 0
            if first is None or t < first["t_ns"]:
                first = _divergence(cat, name, ra, rb)
        if n:
            differing[name] = n
    return {
        "bit_exact": not differing,
        "frames_compared": compared,
        "first_divergence": first,
        "differing_frames": differing,
        "recorded_frames": len(fsw_frames),
        "replayed_frames": len(sent),
        "log_complete": rec.complete,
        "run_failed": rec.failed,
        "replayed_beyond_log_end": beyond,
        # sent while the recorded run's controller was bus-off: the hub dropped them, the log cannot have them
        "replayed_while_bus_off": bus_off_dropped,
        "mode": rec.resolved["run"]["mode"],
        "compared": "bytes" if realtime else "bytes and queue times",
    }


def _pair_by_queue_time(
    a: list[Frame], b: list[tuple[int, int, int, int, bytes]], bus_off: list[tuple[int, int]]
) -> tuple[list[tuple[Frame | None, tuple[int, int, int, int, bytes] | None]], int]:
    """Recorded and replayed frames of one message paired by queue time (in order within one time); and how
    many replayed ones fell in a bus-off window with nothing recorded there (not a divergence)."""
    by_tq: dict[int, list[Frame]] = {}
    for f in a:
        by_tq.setdefault(f.tq_ns, []).append(f)
    pairs: list[tuple[Frame | None, tuple[int, int, int, int, bytes] | None]] = []
    dropped = 0
    unmatched: list[tuple[int, int, int, int, bytes]] = []
    for s in b:
        got = by_tq.get(s[1])
        if got:
            pairs.append((got.pop(0), s))
        elif any(t0 <= s[1] < t1 for t0, t1 in bus_off):
            dropped += 1
        else:
            unmatched.append(s)
    # what no queue time pairs (a what-if that moves the timing) pairs in order, as a divergence of its queue
    # time, not as a frame missing on one side and one extra on the other
    left = sorted((f for fs in by_tq.values() for f in fs), key=lambda f: f.seq)
    for i in range(max(len(left), len(unmatched))):
        pairs.append((left[i] if i < len(left) else None, unmatched[i] if i < len(unmatched) else None))
    return pairs, dropped


def _divergence(
    cat: Catalogue, name: str, ra: Frame | None, rb: tuple[int, int, int, int, bytes] | None
) -> dict[str, Any]:
    try:
        spec = cat.message(name)
    except Exception:
        spec = None
    out: dict[str, Any] = {
        "tick": rb[0] if rb is not None else None,
        "t_ns": ra.tq_ns if ra is not None else (rb[1] if rb is not None else None),
        "message": name,
        "signal": None,
        "recorded": None,
        "replayed": None,
    }
    if ra is None or rb is None or spec is None:
        out["signal"] = "(frame missing)" if spec is not None else "(unknown id)"
        out["recorded"] = ra.data.hex() if ra is not None else None
        out["replayed"] = rb[4].hex() if rb is not None else None
        return out
    va, vb = spec.decode(ra.data), spec.decode(rb[4])
    for sname, x, y in zip(spec.signal_names, va, vb, strict=True):
        if x != y and sname != "counter":
            out.update(signal=sname, recorded=x, replayed=y)
            return out
    if ra.tq_ns != rb[1]:
        out.update(signal="(queue time)", recorded=ra.tq_ns, replayed=rb[1])
    else:
        out.update(signal="counter", recorded=va[-1], replayed=vb[-1])
    return out


def _text(rep: dict[str, Any], path: str) -> str:
    cut = ""
    if not rep["log_complete"] or rep["run_failed"]:
        why = "the log ends mid-run" if not rep["log_complete"] else "the recorded run failed"
        cut = (
            f"\n  {why}: compared up to its last recorded minor frame; "
            f"{rep['replayed_beyond_log_end']} replayed frame(s) after it not compared"
        )
    if rep.get("replayed_while_bus_off"):
        cut += (
            f"\n  {rep['replayed_while_bus_off']} replayed frame(s) sent while the recorded run's CAN controller "
            "was bus-off (never on the bus): not compared"
        )
    if rep["bit_exact"]:
        return (
            f"{path}: replay bit-exact: {rep['frames_compared']} flight-software frames compared "
            f"({rep['recorded_frames']} recorded, {rep['replayed_frames']} replayed)" + cut
        )
    d = rep["first_divergence"]
    lines = [
        f"{path}: replay DIVERGES: {sum(rep['differing_frames'].values())} differing frames "
        f"of {rep['frames_compared']} compared",
        f"  first: tick {d['tick']}, t = {d['t_ns'] / 1e9 if d['t_ns'] is not None else float('nan'):.6f} s, "
        f"{d['message']}.{d['signal']}: recorded {d['recorded']}, replayed {d['replayed']}",
    ]
    for name, n in sorted(rep["differing_frames"].items(), key=lambda kv: -kv[1]):
        lines.append(f"  {name:<16} {n} differing")
    return "\n".join(lines) + cut


def _copy_run_events(logger: Any, rec: Recorded) -> None:
    """The plant's and the run's events (injected faults, a node that vanished, a process's exit) into the
    replay's log, marked: the replay has neither plant nor runner, and a review of its log must see them."""
    # each keeps its source (RunLogger.run_event would name every one "run", the hub's fault notices too)
    for ch, events in ((logger.plant_events_ch, rec.plant_events), (logger.run_events_ch, rec.run_events)):
        for t, level, name, text, file in events:
            logger.log_event(ch, t, level, name, _copied(text), file)


def _check_out(src: Path, d: Path) -> None:
    """--out DIR must not overwrite what it replays: DIR/run.mcap the input itself (the run's own directory, or
    a link to it) would be truncated before a byte of it was read."""
    if d.exists() and not d.is_dir():
        raise ReplayError(f"--out {d}: is a file, not a directory (name a directory for the replay's log)")
    target = d / "run.mcap"
    try:
        same = target.exists() and src.exists() and os.path.samefile(src, target)
    except OSError:
        same = False  # what cannot be compared is reported by whoever reads or writes it
    if same:
        raise ReplayError(
            f"--out {d}: {target} is the log being replayed ({src}): refusing to overwrite it "
            "(name another directory for the replay's log)"
        )
    if target.exists() and not _is_replay_log(target):
        # Another run's recording (or a file we cannot read): a replay's log may replace an earlier replay's only.
        raise ReplayError(
            f"--out {d}: {target} is a recorded run, not a replay's log: refusing to overwrite it "
            "(name another directory, or remove it first)"
        )


def _is_replay_log(path: Path) -> bool:
    from tools.runlog.reader import read_metadata

    try:
        return "replay_of" in read_metadata(path).get("run", {})
    except Exception:  # unreadable: not known to be a replay's, so it is kept
        return False


def main_replay(mcap: str, sets: Sequence[str], out: str | None, as_json: bool) -> int:
    from tools.logsink import RunLogger

    d = Path(out) if out else None
    try:
        if d is not None:
            _check_out(Path(mcap), d)
        rec = load_recorded(Path(mcap), sets)
    except ReplayError as exc:
        print(f"fswemu replay: {exc}", file=sys.stderr)
        return 2
    logger = None
    stream = None
    if d is not None:
        try:
            d.mkdir(parents=True, exist_ok=True)
            stream = (d / "run.mcap").open("wb")
        except OSError as exc:
            why = exc.strerror or exc
            print(f"fswemu replay: --out {d}: cannot write the replay's log there: {why}", file=sys.stderr)
            return 2
        bus = rec.resolved["bus"]
        logger = RunLogger(stream, rec.catalogue, bitrate=int(bus["bitrate"]), data_bitrate=int(bus["data_bitrate"]))
        # every sender as the recording named it (a babbling node's frames stay its own, not the plant's)
        logger.node_names.update({nid: name for name, nid in rec.node_ids.items()})
        logger.metadata(
            "run",
            {
                "scenario": rec.resolved["scenario"]["name"],
                "replay_of": str(Path(mcap).resolve()),
                "sets": list(sets),
                **rec.resolved["run"],
            },
        )
    try:
        sent, counters = replay(rec, logger)
        rep = compare(rec, sent)
    except ReplayError as exc:
        print(f"fswemu replay: {exc}", file=sys.stderr)
        return 2
    finally:
        if logger is not None and stream is not None:
            try:
                _copy_run_events(logger, rec)
            finally:  # the replay's log is closed whole, whatever happened
                logger.finish({"replay_of": str(mcap), "sets": list(sets)})
                stream.close()
    if rep["recorded_frames"] == 0 and rep["frames_compared"] == 0:
        # "bit-exact" over nothing would pass a replay no recorded frame confirms (a log cut in its first
        # second, a salvaged one whose bus records were lost)
        where = ""
        if not rep["log_complete"] or rep["run_failed"]:
            where = " (the log ends mid-run)" if not rep["log_complete"] else " (the recorded run failed)"
        sent_n = rep["replayed_frames"] + rep["replayed_beyond_log_end"]
        print(
            f"fswemu replay: {mcap}: nothing to compare: the log holds no complete minor frame of the recorded "
            f"flight software's output{where}; the replay sent {sent_n} frame(s), none of which the log can confirm",
            file=sys.stderr,
        )
        return 2
    rep["sets"] = list(sets)
    rep["counters"] = {k: v for k, v in counters.items() if v}
    if d is not None:
        rep["replay_log"] = str(d / "run.mcap")
        (d / "replay.json").write_text(json.dumps(rep, indent=2) + "\n")
    if as_json:
        print(
            json.dumps(
                {k: rep[k] for k in ("bit_exact", "frames_compared", "first_divergence", "differing_frames")}
                | {
                    k: v
                    for k, v in rep.items()
                    if k not in ("bit_exact", "frames_compared", "first_divergence", "differing_frames")
                },
                indent=2,
            )
        )
    else:
        print(_text(rep, mcap))
    return 0 if rep["bit_exact"] else 1
