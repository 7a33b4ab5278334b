"""The ``robot_joint`` task: endpoint path -> command shaper -> inverse kinematics -> joint-drive commands.

Every activation (default 500 Hz) computes the set point that takes effect at the next SYNC, t + period (the
drives latch on the sync, sim_plant/robot/model.py):

1. the periodic endpoint path p, p', p'' at that time (``path.PeriodicPath``: time-optimal rest-to-rest
   segments on the rigid model under the torque limits, a dwell at each corner);
2. the command shaper (ZV, ZVD or EI per mode, the modes' shapers convolved) applied to p, p', p'' in real time
   (``shaping.ShapingFilter``: the shaped command is sum A_i p(t - t_i), and shaping commutes with d/dt);
3. inverse kinematics of the shaped endpoint command to q_c, q_c', q_c'' (``kinematics.joint_command``);
4. the law, selectable (``law``):
   - ``pd``, the note's Eqs. 7-8 with the damping sign corrected: gain inertia diag(8/3, 1/3) m L^2 and
     feedforward T_ff = J q_c'';
   - ``fblin``, Eq. 6: gain inertia M(q) and T_ff = M(q) q_c'' + C(q, q') from the measured joints;
   the drive closes T = T_ff + Mg [omega^2 (q_c - q) + 2 zeta omega (q_c' - q')] (why the feedback is in the
   drive: docs/robot.md);
5. torque limits: T_ff is limited to ``torque_limit_nm`` (ROBOT_GAINS.saturated says which joint was).

Stale joint measurements: ``fblin`` cannot form M(q) and C, so it flies the ``pd`` gains (an event each way);
``pd`` needs no measurement (the drive has its own encoders). The shaper's modes are the closed-loop pairs of
``fswemu design robot``; ``mode_error`` designs it for frequencies that much off (the robustness runs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.schema import Field, validate_section
from flight_sw.apps.robot.kinematics import joint_command, rigid_bias, rigid_mass_matrix
from flight_sw.apps.robot.path import PeriodicPath
from flight_sw.apps.robot.shaping import KINDS, Shaper, ShapingFilter, design
from flight_sw.executive.task import EVENT_INFO, EVENT_WARNING, Input, Output, Task, TaskContext, Tunable

LAWS = ("pd", "fblin")

# The [robot] section is shared with the plant's robot model; these are the flight software's keys.
SECTION = {
    "law": Field("str", "pd", choices=LAWS, doc="pd: the note's Eqs. 7-8; fblin: Eq. 6 (feedback linearising)"),
    "shaper": Field("str", "zvd", choices=KINDS, doc="command shaper: none, zv, zvd, ei (one per mode, convolved)"),
    "modes": Field(
        "list",
        [[7.380, 0.0019], [15.99, 0.016]],
        doc="[[omega_n rad/s, zeta], ...]: the closed-loop modes to shape (fswemu design robot)",
    ),
    "mode_error": Field(
        "float", 0.0, doc="design the shaper for omega_n * (1 + mode_error): a modelling error", minimum=-0.9
    ),
    "ei_v_tol": Field("float", 0.05, doc="EI shaper's vibration tolerance", minimum=1e-4, maximum=0.5),
    "corners": Field("list", [], doc="the closed path's corners [[x, y], ...] (m), traversed repetitively"),
    "dwell_s": Field("float", 3.0, doc="rest at each corner", minimum=0.0),
    "start_s": Field("float", 0.5, doc="rest before the first segment", minimum=0.0),
    "link_length_m": Field("float", 1.0, doc="L of the controller's rigid model (Eqs. 3-4)", minimum=1e-3),
    "link_mass_kg": Field("float", 1.0, doc="m of the controller's rigid model", minimum=1e-6),
    "omega_hz": Field("float", 8.21, doc="joint loop omega (the note: 8.21 Hz, the first open-loop mode)", minimum=0),
    "zeta": Field("float", 0.707, doc="joint loop damping", minimum=0.0),
    "torque_limit_nm": Field(
        "list",
        [1.0, 0.3],
        doc="motors' continuous torque, N m: the path plans with torque_fraction of it, T_ff is limited to it",
    ),
    "torque_fraction": Field(
        "float", 0.7, doc="share of the limits the time-optimal path may use", minimum=0.05, maximum=1.0
    ),
    "elbow": Field("int", 1, choices=(1, -1), doc="inverse-kinematics branch: +1 elbow positive"),
    "max_age_ms": Field("float", 5.0, doc="freshness limit of the joint measurements", minimum=0.0),
    "drive_every": Field("int", 50, doc="send ROBOT_DRIVE (omega, zeta) every this many activations", minimum=1),
}

_SHAPER_CODE = {"none": 0, "zv": 1, "zvd": 2, "ei": 3}

# The plant's [robot] step_ms default (sim_plant/robot/model.py; the flight software does not import the plant,
# a test fails if the two differ). The drives latch set points on the tick: the plant's steps must tile it.
PLANT_STEP_MS_DEFAULT = 2.0


def check_plant_step(section: dict[str, Any], tick_ns: int) -> None:
    """[robot] step_ms (a plant key of the shared table) must divide the tick the drives latch on.

    The plant cannot see the schedule; the task can, so the table is checked here, at load. A step longer than
    the tick, or one that does not divide it, would be cut to fit it while the summary reported the one asked."""
    v = section.get("step_ms", PLANT_STEP_MS_DEFAULT)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0 or tick_ns <= 0:
        return  # the plant's own check names a step that is no positive number
    step_ns = max(1, round(v * 1e6))
    if step_ns > tick_ns or tick_ns % step_ns:
        divisors = [tick_ns // n / 1e6 for n in range(1, 9) if tick_ns % n == 0]
        raise ValueError(
            f"[robot] step_ms = {v:g} must divide the {tick_ns / 1e6:g} ms tick (the drives latch on it), "
            f"e.g. {', '.join(f'{d:g}' for d in divisors[:4])}"
        )


def task_keys(section: dict[str, Any]) -> dict[str, Any]:
    """The flight software's part of the shared [robot] section."""
    return {k: v for k, v in section.items() if k in SECTION}


def pairs(v: Any, key: str, count: int | None = None) -> list[tuple[float, float]]:
    ok = isinstance(v, list) and (count is None or len(v) == count) and len(v) > 0
    if ok:
        for p in v:
            if (
                not isinstance(p, list)
                or len(p) != 2
                or any(isinstance(a, bool) or not isinstance(a, int | float) or not math.isfinite(a) for a in p)
            ):
                ok = False
    if not ok:
        raise ValueError(f"[robot] {key} = {v!r} must be a list of [a, b] number pairs")
    return [(float(a), float(b)) for a, b in v]


def path_from_config(cfg: dict[str, Any]) -> PeriodicPath:
    """The periodic endpoint path a validated [robot] section describes."""
    lim = pairs([cfg["torque_limit_nm"]], "torque_limit_nm")[0]
    if min(lim) <= 0:
        raise ValueError(f"[robot] torque_limit_nm = {list(lim)} must be positive")
    corners = pairs(cfg["corners"], "corners")
    if len(corners) < 2:
        raise ValueError("[robot] corners: a closed path needs at least two corners")
    try:
        return PeriodicPath(
            corners,
            cfg["link_length_m"],
            cfg["link_mass_kg"],
            lim,
            torque_fraction=cfg["torque_fraction"],
            dwell_s=cfg["dwell_s"],
            start_s=cfg["start_s"],
            elbow=cfg["elbow"],
        )
    except ValueError as exc:
        raise ValueError(f"[robot] corners: {exc}") from None


def shaper_for(kind: str, modes: Sequence[tuple[float, float]], mode_error: float, v_tol: float) -> Shaper:
    return design(kind, [(w * (1.0 + mode_error), z) for w, z in modes], v_tol)


class RobotJointTask(Task):
    name = "robot_joint"

    def __init__(self, cfg: dict[str, Any], period_s: float, minor_ns: int = 0) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self.minor_ns = minor_ns or round(period_s * 1e9)  # the tick the drives latch on
        self.law = cfg["law"]
        self.L = cfg["link_length_m"]
        self.m = cfg["link_mass_kg"]
        self.omega = 2.0 * math.pi * cfg["omega_hz"]
        self.zeta = cfg["zeta"]
        self.elbow = cfg["elbow"]
        self.path = path_from_config(cfg)
        self.limits = self.path.tau_max
        self.modes = pairs(cfg["modes"], "modes")
        self.shaper = shaper_for(cfg["shaper"], self.modes, cfg["mode_error"], cfg["ei_v_tol"])
        self.filter = ShapingFilter(self.shaper, period_s) if cfg["shaper"] != "none" else None
        ml2 = self.m * self.L * self.L
        self.j_pd = (8.0 / 3.0 * ml2, 0.0, ml2 / 3.0)  # the note's rigid inertias at q2 = 0
        self.inputs = tuple(
            Input(s, cfg["max_age_ms"])
            for s in ("ROBOT_JOINTS.q1", "ROBOT_JOINTS.q2", "ROBOT_RATES.qd1", "ROBOT_RATES.qd2")
        )
        self.fallback = False
        self.activations = 0
        self.saturations = 0
        self.fallback_frames = 0
        self.drive_every = cfg["drive_every"]
        # Per instance: ROBOT_DRIVE's decimation is configuration, and the bus analysis reads it from here.
        self.outputs = (
            Output("ROBOT_QREF"),
            Output("ROBOT_QDREF"),
            Output("ROBOT_TFF"),
            Output("ROBOT_GAINS"),
            Output("ROBOT_DRIVE", every=self.drive_every),
        )
        self.drive_msg = (self.omega, self.zeta, LAWS.index(self.law), _SHAPER_CODE[cfg["shaper"]])

    @classmethod
    def from_config(cls, section: dict[str, Any], base: Path, period_ns: int, minor_ns: int = 0) -> RobotJointTask:
        cfg = validate_section(task_keys(section), SECTION, "[robot]")
        check_plant_step(section, minor_ns or period_ns)
        return cls(cfg, period_ns * 1e-9, minor_ns)

    def describe(self) -> dict[str, object]:
        return {
            "law": self.law,
            "shaper": self.cfg["shaper"],
            "shaper_impulses": self.shaper.as_dict(),
            "shaper_duration_s": self.shaper.duration,
            "modes": [list(m) for m in self.modes],
            "mode_error": self.cfg["mode_error"],
            "path_period_s": self.path.period_s,
            "torque_limit_nm": list(self.limits),
        }

    def tunables(self) -> dict[str, Tunable]:
        return {
            "ROB_SHAPER": Tunable(
                lambda: float(KINDS.index(self.cfg["shaper"])),
                self._set_shaper,
                0,
                len(KINDS) - 1,
                "robot_joint: command shaper, " + ", ".join(f"{i} {k}" for i, k in enumerate(KINDS)),
                integer=True,
            )
        }

    def _set_shaper(self, v: float) -> None:
        kind = KINDS[int(v)]
        shaper = shaper_for(kind, self.modes, self.cfg["mode_error"], self.cfg["ei_v_tol"])
        old = self.filter
        self.filter = ShapingFilter(shaper, self.period_s) if kind != "none" else None
        if self.filter is not None and old is not None:
            # The filter's memory is the unshaped command: the new shaper takes it over, so the shaped command
            # changes by what the impulses change, not by a restart (from 'none' it starts held, continuous).
            self.filter.history = old.history[-self.filter.depth :]
        self.shaper = shaper
        self.cfg = {**self.cfg, "shaper": kind}
        self.drive_msg = (*self.drive_msg[:3], _SHAPER_CODE[kind])

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        self.activations += 1
        t_eff_ns = ctx.t_ns + ctx.period_ns
        t_eff = t_eff_ns * 1e-9
        p, pd, pdd = self.path.sample(t_eff)
        if self.filter is not None:
            y = self.filter.step((p[0], p[1], pd[0], pd[1], pdd[0], pdd[1]))
            p, pd, pdd = (y[0], y[1]), (y[2], y[3]), (y[4], y[5])
        (qc1, qc2), (qdc1, qdc2), (qddc1, qddc2) = joint_command(p, pd, pdd, self.L, self.elbow)
        v, f = ctx.values, ctx.fresh
        use_model = self.law == "fblin"
        if use_model:
            fresh = f[0] and f[1] and f[2] and f[3]
            if not fresh and not self.fallback:
                self.fallback = True
                ctx.event(
                    "robot_fblin_fallback", "robot_joint: joint measurements stale, flying the PD gains", EVENT_WARNING
                )
            elif fresh and self.fallback:
                self.fallback = False
                ctx.event(
                    "robot_fblin_resumed",
                    "robot_joint: joint measurements fresh, feedback linearising again",
                    EVENT_INFO,
                )
            use_model = fresh
        if use_model:
            m11, m12, m22 = rigid_mass_matrix(v[1], self.m, self.L)
            c1, c2 = rigid_bias(v[1], v[2], v[3], self.m, self.L)
        else:
            if self.law == "fblin":
                self.fallback_frames += 1
            m11, m12, m22 = self.j_pd
            c1 = c2 = 0.0
        t1 = m11 * qddc1 + m12 * qddc2 + c1
        t2 = m12 * qddc1 + m22 * qddc2 + c2
        l1, l2 = self.limits
        sat = (1 if abs(t1) > l1 else 0) | (2 if abs(t2) > l2 else 0)
        if sat:
            self.saturations += 1
            t1, t2 = min(l1, max(-l1, t1)), min(l2, max(-l2, t2))
        drive = self.drive_msg if (self.activations - 1) % self.drive_every == 0 else None
        return (
            (qc1, qc2, (t_eff_ns // self.minor_ns) & 0xF),
            (qdc1, qdc2),
            (t1, t2),
            (m11, m12, m22, 1, sat),
            drive,
        )

    def summary(self) -> dict[str, object]:
        return {
            "law": self.law,
            "shaper": self.cfg["shaper"],
            "mode_error": self.cfg["mode_error"],
            "activations": self.activations,
            "feedforward_saturations": self.saturations,
            "fblin_fallback_frames": self.fallback_frames,
        }
