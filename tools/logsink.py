"""The run logger: turns bus frames and telemetry records into one run.mcap.

Runs in the ``fswemu run`` process, off the critical path: the hub hands it every frame in
batches (it is a monitor on the bus), the flight software and the plant send it binary records.
Every message is JSON with a JSON schema, so Foxglove plots the fields directly; events use the
``foxglove.Log`` schema. Chunks close every simulated second (or 1 MiB) and are flushed to disk,
so a crash of this process loses at most about a second.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any, BinaryIO

import msgspec

from bus.catalogue import Catalogue, MessageSpec
from bus.model import BusModel
from bus.telemetry import (
    ACT_DEADLINE_MISSED,
    ACT_INJECTED,
    ACT_MORE,
    ACT_OVERRUN,
    ACT_SAFE_SKIPPED,
    ACT_SLICE,
    ACT_STALE,
    ACT_TARGET_OVERRUN,
    FRAME_BODY,
    FRM_BARRIER_MISS,
    FRM_CATCH_UP,
    FRM_OVERRUN,
    FRM_SAFE_MODE,
    FRM_SKIPPED,
    FRM_TARGET_OVERRUN,
    JSON_BODY,
    MAV_RX,
    MAVLINK_BODY,
    REC_COUNTERS,
    REC_EVENT,
    REC_FINAL,
    REC_FRAME,
    REC_HELLO,
    REC_MAVLINK,
    REC_ORBIT,
    REC_TIMING,
    REC_TRUTH,
    REC_UPLINK,
    TIMING_BODY,
    TRUTH_BODY,
)
from bus.wire import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FRAME_HEADER, FRAME_HEADER_SIZE, PACKET_HEADER_SIZE
from tools.runlog.writer import McapWriter
from tools.runstats import RunStats

_enc = msgspec.json.Encoder()
encode = _enc.encode

FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "DEBUG", "const": 1},
                {"title": "INFO", "const": 2},
                {"title": "WARNING", "const": 3},
                {"title": "ERROR", "const": 4},
                {"title": "FATAL", "const": 5},
            ],
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}


def _obj_schema(title: str, props: dict[str, str], description: str = "") -> bytes:
    kinds = {
        "i": {"type": "integer"},
        "n": {"type": "number"},
        "b": {"type": "boolean"},
        "s": {"type": "string"},
        "a": {"type": "array", "items": {"type": "number"}},
    }
    return json.dumps(
        {
            "title": title,
            "description": description,
            "type": "object",
            "properties": {k: kinds[v] for k, v in props.items()},
        }
    ).encode()


TIMING_FIELDS = {
    "t_ns": "i",
    "frame": "i",
    "task": "s",
    "t_sched_ns": "i",
    "t_start_ns": "i",
    "lateness_us": "n",
    "exec_wall_us": "n",
    "exec_cpu_us": "n",
    "exec_target_us": "n",
    "budget_us": "n",
    "margin_us": "n",
    "overrun": "b",
    "target_overrun": "b",
    "stale_inputs": "b",
    "injected": "b",
    "safe_mode_skipped": "b",
}
FRAME_FIELDS = {
    "t_ns": "i",
    "frame": "i",
    "t_sched_ns": "i",
    "t_start_ns": "i",
    "t_ready_ns": "i",
    "lateness_us": "n",
    "input_latency_us": "n",
    "exec_wall_us": "n",
    "exec_cpu_us": "n",
    "exec_target_us": "n",
    "target_utilisation_pct": "n",
    "utilisation_pct": "n",
    "slack_us": "n",
    "activations": "i",
    "overrun": "b",
    "target_overrun": "b",
    "skipped": "b",
    "safe_mode": "b",
    "catch_up": "b",
    "barrier_miss": "b",
    "last_seq": "i",
    "inputs": "i",
}
UPLINK_FIELDS = {"t_ns": "i", "frame": "i", "action": "s", "name": "s", "old": "n", "new": "n", "text": "s"}
MAVLINK_SCHEMA = json.dumps(
    {
        "title": "fswemu.Mavlink",
        "description": "One MAVLink packet of the ground link (t_ns: simulation time it was sent or taken in); "
        "fields as pymavlink decodes them",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer"},
            "msg": {"type": "string"},
            "sysid": {"type": "integer"},
            "compid": {"type": "integer"},
            "seq": {"type": "integer"},
            "fields": {"type": "object"},
        },
    }
).encode()
TLOG_STAMP = struct.Struct(">Q")
CAN_FIELDS = {
    "t_ns": "i",
    "id": "i",
    "extended": "b",
    "fd": "b",
    "error": "b",
    "dlc": "i",
    "data": "s",
    "sender": "s",
    "tq_ns": "i",
    "seq": "i",
    "message": "s",
}


class RunLogger:
    def __init__(
        self,
        stream: BinaryIO,
        catalogue: Catalogue,
        *,
        bitrate: int,
        data_bitrate: int,
        tlog_path: str | Path | None = None,
    ) -> None:
        self.w = McapWriter(stream, profile="", library="fswemu", chunk_span_ns=1_000_000_000)
        # The ground link's traffic, if there is one: /mavlink/tx, /mavlink/rx and a standard .tlog (opened at
        # its first packet, so that a run without the link leaves no empty file).
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._tlog: BinaryIO | None = None
        self._mav_ch: dict[int, int] = {}
        self._mav_parser: Any = None
        self._uplink_ch = -1
        self.uplink: list[dict[str, Any]] = []  # ground commands as the flight software applied them
        self.mavlink_packets = {"tx": 0, "rx": 0}
        self.catalogue = catalogue
        self.stats = RunStats()
        self.bus = BusModel(bitrate, data_bitrate)
        self.node_names: dict[int, str] = {0: "hub"}
        self.task_names: list[str] = []
        self.fsw_hello: dict[str, Any] = {}
        self.plant_hello: dict[str, Any] = {}
        self.fsw_final: dict[str, Any] = {}
        self.plant_final: dict[str, Any] = {}
        self.results: dict[str, Any] = {}
        self.latest_t_ns = 0
        self.frames_ch = self._channel(
            "/can/frames",
            "fswemu.CanFrame",
            _obj_schema(
                "fswemu.CanFrame",
                CAN_FIELDS,
                "Every frame seen on the bus. t_ns: delivery (end of frame), "
                "tq_ns: queued by the sender, both simulation ns; data: hex.",
            ),
        )
        self._msg_ch: dict[int, tuple[int, MessageSpec, Any]] = {}
        for m in catalogue.messages:
            props = {"t_ns": "i", **{s.name: ("i" if s.is_integer else "n") for s in m.signals}}
            ch = self._channel(
                f"/can/{m.name}", f"fswemu.can.{m.name}", _obj_schema(f"fswemu.can.{m.name}", props, m.comment)
            )
            key = m.frame_id | (1 << 31 if m.is_extended else 0)
            self._msg_ch[key] = (ch, m, _json_encoder_for(m))
        self.timing_ch = self._channel(
            "/fsw/timing",
            "fswemu.Timing",
            _obj_schema("fswemu.Timing", TIMING_FIELDS, "One task activation: times in simulation ns, execution in µs"),
        )
        self.frame_ch = self._channel(
            "/fsw/frame",
            "fswemu.MinorFrame",
            _obj_schema("fswemu.MinorFrame", FRAME_FIELDS, "One minor frame of the cyclic executive"),
        )
        log_schema = json.dumps(FOXGLOVE_LOG_SCHEMA).encode()
        self.events_ch = self._channel("/fsw/events", "foxglove.Log", log_schema)
        self.plant_events_ch = self._channel("/plant/events", "foxglove.Log", log_schema)
        self.run_events_ch = self._channel("/run/events", "foxglove.Log", log_schema)
        self.counters_ch = self._channel(
            "/fsw/counters", "fswemu.Counters", _obj_schema("fswemu.Counters", {"t_ns": "i"}, "Executive counters")
        )
        self.truth_ch: list[tuple[int, list[tuple[str, int]]]] = []
        self.events: list[dict[str, Any]] = []

    def _channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        sid = self.w.add_schema(schema_name, "jsonschema", schema)
        return self.w.add_channel(topic, "json", sid)

    # -- run-level ---------------------------------------------------------------------------------
    def metadata(self, name: str, values: dict[str, Any]) -> None:
        self.w.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()})

    def attach(self, name: str, data: bytes, media_type: str = "text/plain") -> None:
        self.w.add_attachment(name, media_type, data)

    def run_event(self, level: int, name: str, text: str, t_ns: int | None = None) -> None:
        t = self.latest_t_ns if t_ns is None else t_ns
        self._log(self.run_events_ch, t, level, name, text, "run")

    def log_event(self, ch: int, t_ns: int, level: int, name: str, text: str, source: str) -> None:
        """An event on the events channel ``ch`` with its own source (a replay copies the recording's this way:
        run_event would name every source "run")."""
        self._log(ch, t_ns, level, name, text, source)

    def _log(self, ch: int, t_ns: int, level: int, name: str, text: str, file: str) -> None:
        self.w.add_message(
            ch,
            t_ns,
            encode(
                {
                    "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
                    "level": level,
                    "message": text,
                    "name": name,
                    "file": file,
                    "line": 0,
                }
            ),
        )
        self.events.append({"t_ns": t_ns, "level": level, "name": name, "text": text, "source": file})
        self.stats.add_event(name)

    # -- bus ----------------------------------------------------------------------------------------
    def on_bus_frames(self, pkt: bytes) -> None:
        count = pkt[2] | (pkt[3] << 8)
        off = PACKET_HEADER_SIZE
        n = len(pkt)
        unpack = FRAME_HEADER.unpack_from
        add = self.w.add_message
        frames_ch = self.frames_ch
        msg_ch = self._msg_ch
        names = self.node_names
        dur = self.bus.duration_ns
        stats = self.stats
        for _ in range(count):
            if off + FRAME_HEADER_SIZE > n:
                break
            t_ns, tq, seq, can_id, flags, length, sender, _r = unpack(pkt, off)
            off += FRAME_HEADER_SIZE
            data = pkt[off : off + length]
            off += length
            key = can_id | (1 << 31 if flags & FLAG_EXTENDED else 0)
            hit = msg_ch.get(key)
            spec = hit[1] if hit is not None and hit[1].length == length else None
            add(
                frames_ch,
                t_ns,
                encode(
                    {
                        "t_ns": t_ns,
                        "id": can_id,
                        "extended": bool(flags & FLAG_EXTENDED),
                        "fd": bool(flags & FLAG_FD),
                        "error": bool(flags & FLAG_ERROR),
                        "dlc": length,
                        "data": data.hex(),
                        "sender": names.get(sender, str(sender)),
                        "tq_ns": tq,
                        "seq": seq,
                        "message": spec.name if spec is not None else "",
                    }
                ),
            )
            stats.add_bus_frame(spec.name if spec is not None else None, t_ns, tq, dur(length, flags))
            if spec is not None and hit is not None:
                add(hit[0], t_ns, hit[2](t_ns, spec.decode(data)))
            if t_ns > self.latest_t_ns:
                self.latest_t_ns = t_ns

    def on_node_event(self, info: dict[str, Any]) -> None:
        nid = int(info.get("node_id", 0))
        if info.get("event") == "joined" and info.get("role") == "node":
            self.node_names[nid] = str(info.get("name"))
        # an orderly leave (the node said BYE: why = "left") is news, not a warning; a vanished node is
        level = 2 if info.get("event") == "joined" or info.get("why") == "left" else 3
        self.run_event(
            level,
            f"node_{info.get('event')}",
            f"{info.get('role')} {info.get('name')!r} (node {nid}) {info.get('event')} the bus"
            + (f": {info['why']}" if info.get("why") else ""),
        )

    def on_fault_notice(self, note: dict[str, Any]) -> None:
        """The hub took up (or ended) a bus fault: an event at the fault's simulation time."""
        fault = note.get("fault") or {}
        kind = str(fault.get("kind", "?"))
        t = note.get("t_ns")
        t_ns = int(t) if isinstance(t, int) and not isinstance(t, bool) and t >= 0 else self.latest_t_ns
        name = f"injected_{kind}" if note.get("state") == "start" else "fault_end"
        self._log(self.run_events_ch, t_ns, 2, name, str(note.get("text", kind)), "hub")

    # -- telemetry ---------------------------------------------------------------------------------
    def on_record(self, source: str, rec: bytes) -> str:
        """Handle one telemetry record; returns the source name (known after HELLO)."""
        rtype = rec[0]
        if rtype == REC_TIMING:
            _t, frame, ti, t_sched, t_start, wall, cpu, target, budget, flags = TIMING_BODY.unpack_from(rec)
            task = self.task_names[ti] if ti < len(self.task_names) else str(ti)
            self.w.add_message(
                self.timing_ch,
                t_start,
                encode(
                    {
                        "t_ns": t_start,
                        "frame": frame,
                        "task": task,
                        "t_sched_ns": t_sched,
                        "t_start_ns": t_start,
                        "lateness_us": (t_start - t_sched) / 1000,
                        "exec_wall_us": wall / 1000,
                        "exec_cpu_us": cpu / 1000,
                        "exec_target_us": target / 1000,
                        "budget_us": budget / 1000,
                        "margin_us": (budget - (cpu if self.stats.overrun_clock == "cpu" else wall)) / 1000,
                        "overrun": bool(flags & ACT_OVERRUN),
                        "target_overrun": bool(flags & ACT_TARGET_OVERRUN),
                        "stale_inputs": bool(flags & ACT_STALE),
                        "injected": bool(flags & ACT_INJECTED),
                        "safe_mode_skipped": bool(flags & ACT_SAFE_SKIPPED),
                        "slice": bool(flags & ACT_SLICE),
                        "more": bool(flags & ACT_MORE),
                        "deadline_missed": bool(flags & ACT_DEADLINE_MISSED),
                    }
                ),
            )
            self.stats.add_activation(task, wall, cpu, budget, flags, target)
            return source
        if rtype == REC_FRAME:
            (_t, frame, t_sched, t_start, t_ready, wall, cpu, target, n_act, flags, last_seq, n_in) = (
                FRAME_BODY.unpack_from(rec)
            )
            period = self.stats.period_ns or 1
            exec_ns = cpu if self.stats.overrun_clock == "cpu" else wall
            self.w.add_message(
                self.frame_ch,
                t_sched,
                encode(
                    {
                        "t_ns": t_sched,
                        "frame": frame,
                        "t_sched_ns": t_sched,
                        "t_start_ns": t_start,
                        "t_ready_ns": t_ready,
                        "lateness_us": (t_start - t_sched) / 1000,
                        "input_latency_us": (t_ready - t_sched) / 1000,
                        "exec_wall_us": wall / 1000,
                        "exec_cpu_us": cpu / 1000,
                        "exec_target_us": target / 1000,
                        "utilisation_pct": 100.0 * exec_ns / period,
                        "target_utilisation_pct": 100.0 * target / period,
                        "slack_us": (period - exec_ns) / 1000,
                        "activations": n_act,
                        "overrun": bool(flags & FRM_OVERRUN),
                        "target_overrun": bool(flags & FRM_TARGET_OVERRUN),
                        "skipped": bool(flags & FRM_SKIPPED),
                        "safe_mode": bool(flags & FRM_SAFE_MODE),
                        "catch_up": bool(flags & FRM_CATCH_UP),
                        "barrier_miss": bool(flags & FRM_BARRIER_MISS),
                        "last_seq": last_seq,
                        "inputs": n_in,
                    }
                ),
            )
            self.stats.add_frame(frame, t_sched, t_start, t_ready, wall, cpu, flags, target)
            if t_sched > self.latest_t_ns:
                self.latest_t_ns = t_sched
            return source
        if rtype == REC_MAVLINK:
            self._on_mavlink(rec)
            return source
        if rtype == REC_TRUTH:
            _t, mi, t_ns = TRUTH_BODY.unpack_from(rec)
            vals = memoryview(rec)[TRUTH_BODY.size :].cast("d")
            ch, fields = self.truth_ch[mi]
            obj: dict[str, Any] = {"t_ns": t_ns}
            i = 0
            for name, size in fields:
                if size == 1:
                    obj[name] = vals[i]
                else:
                    obj[name] = vals[i : i + size].tolist()
                i += size
            self.w.add_message(ch, t_ns, encode(obj))
            return source
        _t, t_ns = JSON_BODY.unpack_from(rec)
        obj = json.loads(rec[JSON_BODY.size :])
        if rtype == REC_EVENT:
            ch = self.plant_events_ch if source == "plant" else self.events_ch
            self._log(
                ch,
                t_ns,
                int(obj.get("level", 2)),
                str(obj.get("name", "")),
                str(obj.get("text", "")),
                obj.get("task") or source,
            )
        elif rtype == REC_COUNTERS:
            self.w.add_message(self.counters_ch, t_ns, encode({"t_ns": t_ns, **obj}))
            self.stats.counters = obj
        elif rtype == REC_HELLO:
            source = str(obj.get("source", source))
            if source == "fsw":
                self.fsw_hello = obj
                self.task_names = list(obj.get("tasks", []))
                self.stats.period_ns = int(obj.get("minor_period_ns", 0))
                self.stats.overrun_clock = str(obj.get("overrun_clock", "cpu"))
                for t in self.task_names:
                    self.stats.task(t).budget_ns = int(obj.get("budgets_ns", {}).get(t, 0))
                self.metadata(
                    "fsw",
                    {
                        "tasks": self.task_names,
                        "mode": obj.get("mode"),
                        "minor_period_ns": obj.get("minor_period_ns"),
                        "overrun_clock": obj.get("overrun_clock"),
                        "lateness_policy": obj.get("lateness_policy"),
                        "budgets_ns": obj.get("budgets_ns"),
                        "task_periods_ns": obj.get("task_periods_ns"),
                        "cost_model": obj.get("cost_model"),
                        "cpu_scale": obj.get("cpu_scale"),
                        "task_config": obj.get("task_config"),
                    },
                )
            elif source == "plant":
                self.plant_hello = obj
                for m in obj.get("models", []):
                    fields = [(str(f[0]), int(f[1])) for f in m["fields"]]
                    props = {"t_ns": "i", **{f: ("n" if s == 1 else "a") for f, s in fields}}
                    ch = self._channel(
                        f"/plant/{m['name']}/truth",
                        f"fswemu.truth.{m['name']}",
                        _obj_schema(f"fswemu.truth.{m['name']}", props, "Plant truth state"),
                    )
                    self.truth_ch.append((ch, fields))
        elif rtype == REC_FINAL:
            if obj.get("source") == "plant" or source == "plant":
                self.plant_final = obj
            else:
                self.fsw_final = obj
                if "counters" in obj:
                    self.stats.counters = obj["counters"]
        elif rtype == REC_ORBIT:
            self.results.update(obj)
            self.metadata("results", obj)
        elif rtype == REC_UPLINK:
            if self._uplink_ch < 0:
                self._uplink_ch = self._channel(
                    "/fsw/uplink",
                    "fswemu.Uplink",
                    _obj_schema(
                        "fswemu.Uplink",
                        UPLINK_FIELDS,
                        "A ground command as the flight software applied it: frame = the first minor frame it held "
                        "for; param_set: name, old, new",
                    ),
                )
            obj = {"t_ns": t_ns, **obj}
            self.w.add_message(self._uplink_ch, t_ns, encode(obj))
            self.uplink.append(obj)
        return source

    def _on_mavlink(self, rec: bytes) -> None:
        """One ground-link packet: decoded into /mavlink/tx or /mavlink/rx, and its bytes into the .tlog."""
        _t, t_ns, direction = MAVLINK_BODY.unpack_from(rec)
        raw = rec[MAVLINK_BODY.size :]
        if self._mav_parser is None:
            from pymavlink.dialects.v20 import common

            self._mav_parser = common.MAVLink(None)
        try:
            msg = self._mav_parser.decode(bytearray(raw))
        except Exception:  # not a MAVLink packet (a ground station's garbage): logged as such, not in the tlog
            msg = None
        key = MAV_RX if direction == MAV_RX else 0
        ch = self._mav_ch.get(key)
        if ch is None:
            topic = "/mavlink/rx" if key == MAV_RX else "/mavlink/tx"
            ch = self._mav_ch[key] = self._channel(topic, "fswemu.Mavlink", MAVLINK_SCHEMA)
        self.mavlink_packets["rx" if key == MAV_RX else "tx"] += 1
        if msg is None:
            obj: dict[str, Any] = {"t_ns": t_ns, "msg": "BAD_DATA", "sysid": 0, "compid": 0, "seq": 0}
            obj["fields"] = {"data": raw.hex()}
        else:
            fields = msg.to_dict()
            fields.pop("mavpackettype", None)
            obj = {
                "t_ns": t_ns,
                "msg": msg.get_type(),
                "sysid": msg.get_srcSystem(),
                "compid": msg.get_srcComponent(),
                "seq": msg.get_seq(),
                "fields": {k: (v.hex() if isinstance(v, bytes | bytearray) else v) for k, v in fields.items()},
            }
            if self.tlog_path is not None:
                if self._tlog is None:
                    self._tlog = open(self.tlog_path, "wb")  # noqa: SIM115 - closed in finish()
                # the standard tlog record: big-endian µs timestamp (simulation time), then the packet
                self._tlog.write(TLOG_STAMP.pack(t_ns // 1000) + raw)
        self.w.add_message(ch, t_ns, encode(obj))

    def finish(self, summary: dict[str, Any]) -> None:
        self.metadata("summary", summary)
        self.w.finish()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None


def _json_encoder_for(m: MessageSpec) -> Any:
    """A per-message function (t_ns, values) -> JSON bytes, built once: the logger's hottest path."""
    names = [s.name for s in m.signals]
    body = ", ".join(f"{n!r}: v[{i}]" for i, n in enumerate(names))
    src = f"def enc(t_ns, v):\n    return encode({{'t_ns': t_ns, {body}}})\n"
    ns: dict[str, Any] = {"encode": encode}
    exec(compile(src, f"<json {m.name}>", "exec"), ns)
    return ns["enc"]


def finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


__all__ = ["RunLogger"]
