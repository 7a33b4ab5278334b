"""The ``mavlink`` task: what the ground station sees, gathered at the task's own rate (10 Hz as shipped).

Pure: no socket, no clock, no pymavlink. Each activation reads the executive's counters (the onboard
computer's view, as housekeeping reads them), the catalogue inputs this scenario has (the launch vehicle's
NAV_*, the aircraft's AIR_*, the robot's ROBOT_TIP, and the tasks' own GUID_*, ATT_REF, ACCEL_CMD and
ROBOT_QREF by loopback), and the frame's simulation time, and leaves in ``outbox`` the MAVLink messages due
now, each as (MESSAGE_NAME, the positional arguments of pymavlink's ``<message>_encode``). The adapter
(flight_sw/mavlink/link.py) encodes and sends them after the frame, in its slack.

Rates are in simulation time: in lockstep a 1 Hz HEARTBEAT is one per simulated second whatever the
real-time factor, and the same run gives the same messages. The inputs are declared optional (a ground
link must not make a task stale), and only those whose sender the scenario has are declared at all: a
plant message no model sends would otherwise hold the lockstep barrier.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.schema import ConfigError, Field, validate_section
from flight_sw.apps.robot.kinematics import forward
from flight_sw.executive.schedule import Schedule
from flight_sw.executive.task import Input, Task, TaskContext

# MAVLink common.xml values used here (the adapter owns pymavlink; this module stays importable without it).
MAV_TYPE_GENERIC = 0
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_ROCKET = 9
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_GENERIC = 0
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_POWEROFF = 7
MAV_STATE_FLIGHT_TERMINATION = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
# HEARTBEAT custom_mode: what the executive is doing
CUSTOM_MODE_RUNNING = 0
CUSTOM_MODE_SAFE = 1  # safe mode: only essential activities run
CUSTOM_MODE_HOLD = 2  # held by the ground (lockstep: simulation time stands still)
CUSTOM_MODE_ENDED = 3  # the run is over (aborted by the ground, or finished)
UINT16_MAX = 0xFFFF

DEFAULT_URL = "udpout:127.0.0.1:14550"
SECTION = {
    "enabled": Field(
        "bool", True, doc="open the ground link (with false the task still runs; nothing is sent or received)"
    ),
    "url": Field(
        "str",
        DEFAULT_URL,
        doc="udpout:HOST:PORT (send to a ground station listening there) or udpin:HOST:PORT (listen here)",
    ),
    "system_id": Field("int", 1, minimum=1, maximum=255, doc="MAVLink system id of the flight software"),
    "component_id": Field("int", 1, minimum=1, maximum=255, doc="MAVLink component id (1: autopilot)"),
    "heartbeat_hz": Field("float", 1.0, minimum=0.0, doc="HEARTBEAT rate, simulation time (0: off)"),
    "sys_status_hz": Field("float", 1.0, minimum=0.0, doc="SYS_STATUS rate"),
    "attitude_hz": Field("float", 10.0, minimum=0.0, doc="ATTITUDE rate (launch vehicle, aircraft)"),
    "position_hz": Field("float", 5.0, minimum=0.0, doc="LOCAL_POSITION_NED rate (launch vehicle, robot tip)"),
    "named_value_hz": Field("float", 2.0, minimum=0.0, doc="NAMED_VALUE_FLOAT rate (every app value each time)"),
    "system_time_hz": Field("float", 1.0, minimum=0.0, doc="SYSTEM_TIME rate (simulation time)"),
    "timesync_hz": Field("float", 1.0, minimum=0.0, doc="TIMESYNC request rate (simulation time, ns)"),
    "statustext_level": Field(
        "int", 1, minimum=1, maximum=5, doc="events at or above this level (1 debug .. 5 fatal) become STATUSTEXT"
    ),
    "max_tx_per_frame": Field("int", 8, minimum=1, doc="packets sent after one minor frame at most (the rest wait)"),
    "max_rx_per_frame": Field("int", 8, minimum=1, doc="datagrams taken in after one minor frame at most"),
    "post_frame_budget_us": Field(
        "float", 300.0, minimum=10.0, doc="wall time the link may take after one minor frame (the rest waits)"
    ),
    "hold_max_s": Field(
        "float", 300.0, minimum=0.0, doc="a ground hold (lockstep) ends by itself after this many wall seconds"
    ),
}

# The vehicle the HEARTBEAT announces: the first plant model of this list the scenario flies.
VEHICLES = (
    ("launch_vehicle", MAV_TYPE_ROCKET),
    ("aircraft", MAV_TYPE_FIXED_WING),
    ("robot", MAV_TYPE_GENERIC),
)
# Freshness of what is shown: about 2.5 periods of each message (older values are not sent).
MAX_AGE_MS = {
    "AIR_RATES": 25.0,
    "AIR_DATA": 25.0,
    "ACCEL_CMD": 25.0,
    "ATT_REF": 100.0,
    "NAV_ATT": 100.0,
    "NAV_POS_XY": 100.0,
    "NAV_POS_Z": 100.0,
    "NAV_VEL_XY": 100.0,
    "NAV_VEL_Z": 100.0,
    "GUID_CMD": 2500.0,
    "GUID_STATUS": 2500.0,
    "ROBOT_TIP": 25.0,
    "ROBOT_QREF": 10.0,
}
# NAMED_VALUE_FLOAT: (name, at most 10 characters; signal; what the scenario needs: "model:M" or "task:T")
NAMED_VALUES = (
    ("p", "AIR_RATES.p", "model:aircraft"),
    ("r", "AIR_RATES.r", "model:aircraft"),
    ("a_y", "AIR_DATA.a_y", "model:aircraft"),
    ("beta_dot", "AIR_DATA.beta_dot", "model:aircraft"),
    ("a_roll_cmd", "ACCEL_CMD.a_roll", "task:lateral_law"),
    ("a_yaw_cmd", "ACCEL_CMD.a_yaw", "task:lateral_law"),
    ("aug_active", "ACCEL_CMD.aug_active", "task:lateral_law"),
    ("alpha3", "ATT_REF.alpha3", "task:attitude_ref"),
    ("theta_r", "ATT_REF.theta_r", "task:attitude_ref"),
    ("omega", "GUID_CMD.omega", "task:guidance"),
    ("guid_mode", "GUID_CMD.mode", "task:guidance"),
    ("beta0", "GUID_STATUS.beta0", "task:guidance"),
    ("psg_resid", "GUID_STATUS.residual", "task:guidance"),
    ("stage", "NAV_POS_Z.stage", "model:launch_vehicle"),
    ("t_flight", "NAV_VEL_Z.t_flight", "model:launch_vehicle"),
)
LV_ATTITUDE = ("NAV_ATT.theta", "NAV_ATT.psi", "NAV_ATT.spin_rate")
LV_POSITION = (
    "NAV_POS_XY.x",
    "NAV_POS_XY.y",
    "NAV_POS_Z.z",
    "NAV_VEL_XY.vx",
    "NAV_VEL_XY.vy",
    "NAV_VEL_Z.vz",
    "NAV_VEL_Z.t_flight",  # the samples' time since lift-off: how far the Earth has turned under the launch frame
)
# The Earth's rotation rate (IERS conventional, the value sim_plant/launch_vehicle/vls.toml flies): the mission
# file carries the site's latitude and the azimuth, not this constant.
OMEGA_EARTH = 7.2921159e-5
AIR_ATTITUDE = ("AIR_RATES.p", "AIR_RATES.r")
ROBOT_TIP = ("ROBOT_TIP.x", "ROBOT_TIP.y")
ROBOT_QREF = ("ROBOT_QREF.q1c", "ROBOT_QREF.q2c")
RATE_KEYS = ("heartbeat", "sys_status", "system_time", "timesync", "attitude", "position", "named_value")

Message = tuple[str, tuple[Any, ...]]  # (MAVLink message name, positional arguments of its encoder)


def vehicle_type(models: Sequence[str]) -> int:
    for model, mav_type in VEHICLES:
        if model in models:
            return mav_type
    return MAV_TYPE_ONBOARD_CONTROLLER


def heartbeat(mav_type: int, state: int, custom_mode: int, armed: bool = True) -> Message:
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_AUTO_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return ("HEARTBEAT", (mav_type, MAV_AUTOPILOT_GENERIC, base, custom_mode, state))


def _u16(v: int) -> int:
    # MAVLink's uint16 counters saturate rather than wrap: a ground station would read a wrap as a reset.
    return min(int(v), UINT16_MAX)


@dataclass(frozen=True)
class LaunchSite:
    """The pad, as the onboard mission data gives it (flight_sw/apps/guidance/mission.py): what turns the
    navigation's launch frame L (inertial, origin the Earth's centre, x up at the pad, y downrange at the
    launch azimuth, z = x cross y; flight_sw/apps/guidance/frames.py) into a local NED frame at the pad."""

    latitude: float  # geocentric, rad
    azimuth: float  # launch azimuth, rad from north towards east
    omega: float = OMEGA_EARTH

    @classmethod
    def from_mission(cls, path: Path) -> LaunchSite:
        from flight_sw.apps.guidance.mission import load_mission

        m = load_mission(path)
        return cls(m.site_latitude, m.launch_azimuth)


def _rotate_back(u: Sequence[float], k: Sequence[float], c: float, s: float) -> tuple[float, float, float]:
    """u turned by -angle about the unit axis k (Rodrigues; c, s: the angle's cosine and sine)."""
    kx, ky, kz = k
    ux, uy, uz = u
    kd = (kx * ux + ky * uy + kz * uz) * (1.0 - c)
    return (
        ux * c - (ky * uz - kz * uy) * s + kx * kd,
        uy * c - (kz * ux - kx * uz) * s + ky * kd,
        uz * c - (kx * uy - ky * ux) * s + kz * kd,
    )


def earth_fixed(
    r: Sequence[float], v: Sequence[float], t_s: float, site: LaunchSite
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Position and velocity in L at t_s since lift-off -> in the Earth-fixed frame that coincides with L at
    lift-off: the Earth's turn since then taken back (r_ef = R(-w t) r) and its rotation taken out of the
    velocity (v_ef = R(-w t) (v - w k x r)), k the Earth's axis in L."""
    sl, cl = math.sin(site.latitude), math.cos(site.latitude)
    k = (sl, math.cos(site.azimuth) * cl, math.sin(site.azimuth) * cl)
    w = site.omega
    vr = (
        v[0] - w * (k[1] * r[2] - k[2] * r[1]),
        v[1] - w * (k[2] * r[0] - k[0] * r[2]),
        v[2] - w * (k[0] * r[1] - k[1] * r[0]),
    )
    c, s = math.cos(w * t_s), math.sin(w * t_s)
    return _rotate_back(r, k, c, s), _rotate_back(vr, k, c, s)


def local_ned(
    r: Sequence[float], v: Sequence[float], t_s: float, site: LaunchSite, pad_radius: float
) -> tuple[float, float, float, float, float, float]:
    """LOCAL_POSITION_NED's (x, y, z, vx, vy, vz): north, east, down from the pad (on L's x axis at
    pad_radius) and the velocity relative to the Earth, along the pad's geocentric north, east and down."""
    p, u = earth_fixed(r, v, t_s, site)
    ca, sa = math.cos(site.azimuth), math.sin(site.azimuth)
    # y = cos(az) north + sin(az) east, z = sin(az) north - cos(az) east (frames.earth_axis_in_launch_frame)
    return (
        ca * p[1] + sa * p[2],
        sa * p[1] - ca * p[2],
        pad_radius - p[0],
        ca * u[1] + sa * u[2],
        sa * u[1] - ca * u[2],
        -u[0],
    )


@dataclass(frozen=True)
class _Group:
    """Inputs that make one message: their indices in the task's input tuple."""

    idx: tuple[int, ...]


class MavlinkTask(Task):
    name = "mavlink"
    outputs = ()

    def __init__(
        self,
        cfg: dict[str, Any],
        task_period_ns: int,
        minor_period_ns: int,
        models: Sequence[str],
        tasks: Sequence[str],
        link_length_m: float = 1.0,
        site: LaunchSite | None = None,
    ) -> None:
        self.cfg = cfg
        self.site = site
        self.pad_radius: float | None = None  # the pad's distance from the Earth's centre: the first fix's
        self.minor_period_ns = minor_period_ns
        self.mav_type = vehicle_type(models)
        self.models = tuple(models)
        rate_hz = 1e9 / task_period_ns
        self.periods_ns: list[int] = []
        for key in RATE_KEYS:
            hz = float(cfg[f"{key}_hz"])
            if hz > rate_hz * (1 + 1e-9):
                raise ConfigError(
                    f"[mavlink] {key}_hz = {hz:g} is faster than the mavlink task runs ({rate_hz:g} Hz in the schedule)"
                )
            self.periods_ns.append(round(1e9 / hz) if hz > 0 else 0)
        self._next_ns = [0] * len(RATE_KEYS)
        have = {f"model:{m}" for m in models} | {f"task:{t}" for t in tasks}
        signals: list[str] = []

        def take(sigs: Sequence[str]) -> _Group:
            out = []
            for s in sigs:
                if s not in signals:
                    signals.append(s)
                out.append(signals.index(s))
            return _Group(tuple(out))

        self.attitude: tuple[str, _Group] | None = None
        self.position: tuple[str, _Group] | None = None
        if "launch_vehicle" in models and self.mav_type == MAV_TYPE_ROCKET:
            self.attitude = ("launch_vehicle", take(LV_ATTITUDE))
            if site is not None:
                self.position = ("launch_vehicle", take(LV_POSITION))
        elif self.mav_type == MAV_TYPE_FIXED_WING:
            self.attitude = ("aircraft", take(AIR_ATTITUDE))
        elif self.mav_type == MAV_TYPE_GENERIC:
            self.position = ("robot", take(ROBOT_TIP))
        self.named: list[tuple[bytes, int]] = [
            (name.encode(), take((sig,)).idx[0]) for name, sig, need in NAMED_VALUES if need in have
        ]
        self.tip_error: tuple[_Group, _Group] | None = None
        self.link_length_m = link_length_m
        if "model:robot" in have and "task:robot_joint" in have:
            self.tip_error = (take(ROBOT_TIP), take(ROBOT_QREF))
        self.inputs = tuple(Input(s, MAX_AGE_MS[s.split(".", 1)[0]], optional=True) for s in signals)
        self.outbox: list[Message] = []  # the messages of the last activation; the link takes them after the frame

    @classmethod
    def from_config(
        cls, section: dict[str, Any], base: Path, schedule: Schedule, resolved: dict[str, Any]
    ) -> MavlinkTask:
        cfg = validate_section(section, SECTION, "[mavlink]")
        parse_url(cfg["url"])  # a bad URL stops the run before any process starts
        # [plant] models' default is the plant's (sim_plant/process.py): the aircraft
        models = list(resolved.get("plant", {}).get("models", ["aircraft"]))
        length = float(resolved.get("robot", {}).get("link_length_m", 1.0))
        site = None
        if "launch_vehicle" in models:
            # the pad from the mission the launch tasks fly (the guidance's default without one)
            from flight_sw.apps.guidance.task import DEFAULT_MISSION

            mission = resolved.get("guidance", {}).get("mission") or resolved.get("attitude_ref", {}).get("mission")
            site = LaunchSite.from_mission(base / str(mission) if mission else DEFAULT_MISSION)
        return cls(
            cfg,
            schedule.task_period_ns("mavlink"),
            schedule.minor_period_ns,
            models,
            schedule.tasks,
            length,
            site,
        )

    def describe(self) -> dict[str, object]:
        return {
            "url": self.cfg["url"],
            "enabled": self.cfg["enabled"],
            "system_id": self.cfg["system_id"],
            "mav_type": self.mav_type,
            "rates_hz": {k: self.cfg[f"{k}_hz"] for k in RATE_KEYS},
            "named_values": [n.decode() for n, _i in self.named] + (["tip_err_mm"] if self.tip_error else []),
            **(
                {
                    "local_ned_site": {
                        "geocentric_latitude_deg": math.degrees(self.site.latitude),
                        "launch_azimuth_deg": math.degrees(self.site.azimuth),
                    }
                }
                if self.site is not None
                else {}
            ),
        }

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        t = ctx.t_ns
        due = []
        nxt = self._next_ns
        for i, period in enumerate(self.periods_ns):
            if period and t >= nxt[i]:
                due.append(True)
                n = nxt[i] + period
                nxt[i] = n if n > t else t + period  # after a gap: one message now, not a burst
            else:
                due.append(False)
        if not any(due):
            self.outbox = []
            return ()
        v = ctx.values
        f = ctx.fresh
        ms = t // 1_000_000
        c = ctx.counters
        out: list[Message] = []
        hb, status, systime, tsync, att, pos, named = due
        if hb:
            safe = bool(c["safe_mode"])
            state, mode = (MAV_STATE_CRITICAL, CUSTOM_MODE_SAFE) if safe else (MAV_STATE_ACTIVE, CUSTOM_MODE_RUNNING)
            out.append(heartbeat(self.mav_type, state, mode))
        if status:
            load = round(1000 * c["peak_frame_exec_ns"] / self.minor_period_ns)
            out.append(
                (
                    "SYS_STATUS",
                    (
                        0,
                        0,
                        0,
                        _u16(load),
                        UINT16_MAX,  # no battery
                        -1,
                        -1,
                        0,
                        _u16(c["lost_frames"]),
                        _u16(c["frame_overruns"]),
                        _u16(c["budget_overruns"]),
                        _u16(c["stale_inputs"]),
                        _u16(c["malformed_frames"]),
                    ),
                )
            )
        if systime:
            out.append(("SYSTEM_TIME", (t // 1000, ms & 0xFFFFFFFF)))
        if tsync:
            out.append(("TIMESYNC", (0, t)))
        if att and self.attitude is not None:
            kind, g = self.attitude
            if all(f[i] for i in g.idx):
                x = [v[i] for i in g.idx]
                if kind == "launch_vehicle":
                    # theta: the body axis' elevation (pitch), psi: out of the plane (yaw), spin about the axis
                    out.append(("ATTITUDE", (ms, 0.0, x[0], x[1], x[2], 0.0, 0.0)))
                else:
                    # the lateral bus carries body rates only: angles stay 0
                    out.append(("ATTITUDE", (ms, 0.0, 0.0, 0.0, x[0], 0.0, x[1])))
        if pos and self.position is not None:
            kind, g = self.position
            if all(f[i] for i in g.idx):
                x = [v[i] for i in g.idx]
                if kind == "launch_vehicle" and self.site is not None:
                    r, vel, t_s = (x[0], x[1], x[2]), (x[3], x[4], x[5]), x[6]
                    if self.pad_radius is None:
                        # the origin: the pad (L's x axis) at the radius of the first fix, taken at lift-off
                        # in a nominal run (within millimetres of the pad)
                        self.pad_radius = earth_fixed(r, vel, t_s, self.site)[0][0]
                    ned = local_ned(r, vel, t_s, self.site, self.pad_radius)
                    out.append(("LOCAL_POSITION_NED", (ms, *ned)))
                else:
                    out.append(("LOCAL_POSITION_NED", (ms, x[0], x[1], 0.0, 0.0, 0.0, 0.0)))
        if named:
            for name, i in self.named:
                if f[i]:
                    out.append(("NAMED_VALUE_FLOAT", (ms, name, float(v[i]))))
            if self.tip_error is not None:
                tip, qref = self.tip_error
                if all(f[i] for i in tip.idx + qref.idx):
                    # the rigid tip the joints are commanded to (for the next tick) against the measured tip
                    xc, yc = forward(v[qref.idx[0]], v[qref.idx[1]], self.link_length_m)
                    err = 1000.0 * math.hypot(v[tip.idx[0]] - xc, v[tip.idx[1]] - yc)
                    out.append(("NAMED_VALUE_FLOAT", (ms, b"tip_err_mm", err)))
        self.outbox = out
        return ()


def parse_url(url: str) -> tuple[str, str, int]:
    """'udpout:HOST:PORT' or 'udpin:HOST:PORT' -> (kind, host, port); ConfigError names the key."""
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udpout", "udpin") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"[mavlink] url = {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT (e.g. {DEFAULT_URL})")
    return kind, host, int(port)
