"""The flexible two-link robot as a plant model: the six-joint chain, its joint drives, encoders, tracker, gauges.

The joint drives. The note's joint law cannot run at a flight-software rate on this plant: its rate gain on the
short rods next to the joints gives closed-loop poles of -1.6e4 and -1.9e4 s^-1, and sampled at 1 kHz with the
torque held the loop is unstable (docs/robot.md; ``closed_loop.sampled_radius``). So the law's feedback runs where
it would on a real arm, in the joint servo drives (analogue, or a current loop at tens of kHz), which the flight
software commands over the bus like a CANopen drive in cyclic synchronous mode:

    T = sat(T_ff + Mg [omega^2 (q_ref(t) - q) + 2 zeta omega (q_c' - q')]),   q_ref(t) = q_c + q_c' (t - t_latch)

q the actuated joint angles (the encoder side of the first spring), Mg a symmetric gain inertia. The flight
software sends q_c, q_c', T_ff and Mg every cycle (ROBOT_QREF, ROBOT_QDREF, ROBOT_TFF, ROBOT_GAINS) and omega,
zeta at 10 Hz (ROBOT_DRIVE). With Mg = diag(8/3, 1/3) m L^2 and T_ff = Mg q_c'' this is the note's Eqs. 7-8;
with Mg = M(q) of the rigid model and T_ff = M q_c'' + C it is Eq. 6 with the gains scheduled at the cycle rate.
Received set points take effect together at the next SYNC (synchronous PDOs: the drive latches on the sync), so
a command set never splits a plant step and a partly received set never flies. The drive is off (T = 0) until
the first ROBOT_GAINS with enable = 1; without a new set point for ``watchdog_ms`` it holds where its reference
is (q_c' = 0, T_ff = 0) and counts it.

The state (12 floats, x = q + q', q = [q1, e11, e12, q2, e21, e22]) is advanced by the 2-stage Gauss-Legendre
integrator in fixed steps of ``step_ms`` that the drive law is part of (``integrator.GaussIntegrator``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bus.schema import ConfigError, Field
from sim_plant.model import PlantModel
from sim_plant.robot.dynamics import ACTUATED, N_JOINTS
from sim_plant.robot.integrator import GaussIntegrator
from sim_plant.robot.params import DEFAULT_DATA, build_robot, load_params
from sim_plant.sensors import GaussianNoise

ELASTIC = tuple(i for i in range(N_JOINTS) if i not in ACTUATED)

# The [robot] section is shared with the flight software's robot_joint task (the experiment is one table);
# these are the plant's keys, tools.scenario checks the union.
SECTION = {
    "data": Field("str", "", doc="robot data file, relative to the scenario (default: sim_plant/robot/robot.toml)"),
    "start_xy": Field("list", [], doc="initial endpoint [x, y] (m) at rest on the elbow branch (default: corners[0])"),
    "corners": Field("list", [], doc="the commanded path's corners (robot_joint); the plant starts at the first"),
    # Shared with robot_joint (the branch its inverse kinematics commands): the plant starts on the same one, so
    # elbow = -1 flies the mirror pose from rest instead of slewing the arm through the singular pose at once.
    "elbow": Field("int", 1, choices=(1, -1), doc="inverse-kinematics branch: +1 elbow positive (plant's start)"),
    "step_ms": Field("float", 2.0, doc="Gauss-Legendre plant step (a divisor of the tick)", minimum=0.01),
    "noise": Field("bool", True, doc="sensor noise on (quantisation is always on)"),
    "encoder_counts_per_rev": Field("int", 1 << 20, doc="joint encoder resolution (20-bit absolute)", minimum=16),
    "rate_noise_rad_s": Field("float", 1e-3, doc="tachometer noise, 1 sigma", minimum=0.0),
    "rate_resolution_rad_s": Field("float", 1e-4, doc="tachometer quantisation step", minimum=0.0),
    "tip_noise_m": Field("float", 1e-5, doc="tip tracker noise, 1 sigma per axis", minimum=0.0),
    "strain_noise_rad": Field("float", 1e-6, doc="strain gauge noise (as spring rotation), 1 sigma", minimum=0.0),
    "drive_torque_limit_nm": Field(
        "list", [3.0, 1.0], doc="joint drives' peak torque (current limit), N m: ~3x the motors' continuous rating"
    ),
    "watchdog_ms": Field(
        "float",
        20.0,
        doc="drive holds position when a SYNC finds no new set point for longer than this; 0: at the first SYNC "
        "without one (no late set point tolerated; not 'off')",
        minimum=0,
    ),
}


def plant_keys(section: dict[str, Any]) -> dict[str, Any]:
    """The plant's part of the shared [robot] section."""
    return {k: v for k, v in section.items() if k in SECTION}


def _pair(v: Any, where: str) -> tuple[float, float]:
    if (
        not isinstance(v, list | tuple)
        or len(v) != 2
        or any(isinstance(a, bool) or not isinstance(a, int | float) or not math.isfinite(a) for a in v)
    ):
        raise ConfigError(f"{where} = {v!r} must be two numbers")
    return float(v[0]), float(v[1])


def elbow_up_ik(x: float, y: float, length: float, elbow: int = 1) -> tuple[float, float]:
    """Joint angles of the rigid arm with its tip at (x, y): elbow = +1 gives q2 in (0, pi), -1 the mirror pose."""
    c2 = (x * x + y * y - 2.0 * length * length) / (2.0 * length * length)
    if not -1.0 < c2 < 1.0:
        raise ConfigError(f"[robot] start ({x:g}, {y:g}) m is out of reach of two {length:g} m links (or singular)")
    q2 = math.acos(c2) if elbow >= 0 else -math.acos(c2)
    return math.atan2(y, x) - math.atan2(math.sin(q2), 1.0 + c2), q2


class Drive:
    """The two joint servo drives: latched set points, the feedback law, torque limits, watchdog."""

    def __init__(self, limits: tuple[float, float], watchdog_ns: int) -> None:
        self.limits = limits
        self.watchdog_ns = watchdog_ns
        self.enabled = False
        self.qc = (0.0, 0.0)
        self.qdc = (0.0, 0.0)
        self.tff = (0.0, 0.0)
        self.mg = (0.0, 0.0, 0.0)
        self.w2 = 0.0
        self.z2w = 0.0
        self.t_latch = 0.0  # s: where q_ref = q_c
        self.last_set_ns = -1
        self.pending: dict[str, tuple[float, ...]] = {}
        self.watchdog_trips = 0
        self.holding = False
        self.saturated_steps = 0

    def receive(self, message: str, values: Sequence[float], t_ns: int) -> None:
        self.pending[message] = tuple(values)

    def latch(self, t_ns: int, q_act: tuple[float, float], tick_ns: int = 0) -> None:
        """At a SYNC: the set points received since the last one take effect together.

        A set is for the start of the minor frame it names (ROBOT_QREF.valid_tick, mod 16). One that arrives a
        tick late (realtime: the flight software's frame ran late) ramps from its own time, not from now, so
        that arrival jitter does not step the reference by q_c' x tick."""
        p = self.pending
        t = t_ns * 1e-9
        if "ROBOT_DRIVE" in p:
            w, z = p["ROBOT_DRIVE"][0], p["ROBOT_DRIVE"][1]
            self.w2, self.z2w = w * w, 2.0 * z * w
        fresh = "ROBOT_QREF" in p
        if "ROBOT_GAINS" in p:
            g = p["ROBOT_GAINS"]
            self.mg = (g[0], g[1], g[2])
            was = self.enabled
            self.enabled = bool(g[3])
            if self.enabled and not was and not fresh:
                self.qc, self.qdc, self.tff, self.t_latch = q_act, (0.0, 0.0), (0.0, 0.0), t
        if fresh:
            self.qc = (p["ROBOT_QREF"][0], p["ROBOT_QREF"][1])
            if tick_ns > 0 and len(p["ROBOT_QREF"]) > 3:
                k = t_ns // tick_ns
                lag = (k - int(p["ROBOT_QREF"][2])) & 0xF
                t = (k - lag) * tick_ns * 1e-9
            self.qdc = (p["ROBOT_QDREF"][0], p["ROBOT_QDREF"][1]) if "ROBOT_QDREF" in p else (0.0, 0.0)
            self.tff = (p["ROBOT_TFF"][0], p["ROBOT_TFF"][1]) if "ROBOT_TFF" in p else (0.0, 0.0)
            self.t_latch = t
            self.last_set_ns = t_ns
            self.holding = False
        elif self.enabled and not self.holding and self.last_set_ns >= 0 and t_ns - self.last_set_ns > self.watchdog_ns:
            # Hold where the reference is now; no feedforward without a fresh command.
            dt = t - self.t_latch
            self.qc = (self.qc[0] + self.qdc[0] * dt, self.qc[1] + self.qdc[1] * dt)
            self.qdc, self.tff, self.t_latch = (0.0, 0.0), (0.0, 0.0), t
            self.holding = True
            self.watchdog_trips += 1
        p.clear()

    def reference(self, t: float) -> tuple[float, float]:
        dt = t - self.t_latch
        return self.qc[0] + self.qdc[0] * dt, self.qc[1] + self.qdc[1] * dt

    def torque(self, t: float, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float]:
        if not self.enabled:
            return 0.0, 0.0
        i1, i2 = ACTUATED
        dt = t - self.t_latch
        a1 = self.w2 * (self.qc[0] + self.qdc[0] * dt - q[i1]) + self.z2w * (self.qdc[0] - qd[i1])
        a2 = self.w2 * (self.qc[1] + self.qdc[1] * dt - q[i2]) + self.z2w * (self.qdc[1] - qd[i2])
        m11, m12, m22 = self.mg
        t1 = self.tff[0] + m11 * a1 + m12 * a2
        t2 = self.tff[1] + m12 * a1 + m22 * a2
        l1, l2 = self.limits
        return min(l1, max(-l1, t1)), min(l2, max(-l2, t2))


class RobotArm(PlantModel):
    name = "robot"
    truth_fields = (
        ("q", N_JOINTS),
        ("qd", N_JOINTS),
        ("tip_xy", 2),
        ("tip_xy_rigid", 2),
        ("torque", 2),
        ("q_ref", 2),
        ("drive_enabled", 1),
    )
    actuator_messages = ("ROBOT_QREF", "ROBOT_QDREF", "ROBOT_TFF", "ROBOT_GAINS", "ROBOT_DRIVE")
    sensor_messages = ("ROBOT_JOINTS", "ROBOT_RATES", "ROBOT_TIP", "ROBOT_STRAIN")
    # Set points act from the next SYNC (Drive.latch): the plant process need not split steps at deliveries.
    latched_inputs = True

    def __init__(self, cfg: dict[str, Any], base: Path, seed_seq: np.random.SeedSequence) -> None:
        self.data_path = (base / cfg["data"]) if cfg["data"] else DEFAULT_DATA
        self.params = load_params(self.data_path)
        self.robot = build_robot(self.params)
        start = cfg["start_xy"] or (cfg["corners"][0] if cfg["corners"] else None)
        if start is None:
            raise ConfigError("[robot] needs start_xy or corners (the plant starts at rest at that endpoint)")
        x0, y0 = _pair(start, "[robot] start_xy" if cfg["start_xy"] else "[robot] corners[0]")
        q1, q2 = elbow_up_ik(x0, y0, self.params.length_m, cfg["elbow"])
        self.x0 = [0.0] * (2 * N_JOINTS)
        self.x0[ACTUATED[0]], self.x0[ACTUATED[1]] = q1, q2
        self.step_ns = max(1, round(cfg["step_ms"] * 1e6))
        self.step_taken_ns = 0  # the longest step advance() took (a tick shorter than step_ms cuts it)
        limits = _pair(cfg["drive_torque_limit_nm"], "[robot] drive_torque_limit_nm")
        if min(limits) <= 0.0:
            raise ConfigError(f"[robot] drive_torque_limit_nm = {list(limits)} must be positive")
        self.drive = Drive(limits, round(cfg["watchdog_ms"] * 1e6))
        self.gauss = GaussIntegrator(self.robot, self.drive.torque)
        self.enc_res = 2.0 * math.pi / cfg["encoder_counts_per_rev"]
        self.rate_res = cfg["rate_resolution_rad_s"]
        on = cfg["noise"]
        s_rate, s_tip, s_strain = seed_seq.spawn(3)
        self.rate_noise = (GaussianNoise(s_rate), cfg["rate_noise_rad_s"]) if on else None
        self.tip_noise = (GaussianNoise(s_tip), cfg["tip_noise_m"]) if on else None
        self.strain_noise = (GaussianNoise(s_strain), cfg["strain_noise_rad"]) if on else None

    def initial_state(self) -> list[float]:
        return list(self.x0)

    def derivatives(self, t: float, x: Sequence[float]) -> list[float]:
        return self.robot.derivatives(x, self.drive.torque(t, x[:N_JOINTS], x[N_JOINTS:]))

    def actuate(self, message: str, values: Sequence[float], t_ns: int) -> None:
        self.drive.receive(message, values, t_ns)

    def advance(self, t0_ns: int, t1_ns: int, x: list[float]) -> list[float]:
        """Integrate over [t0, t1] in whole plant steps (the last one shorter if the tick is not a multiple),
        then latch the set points received meanwhile: they act from t1, the next SYNC."""
        t = t0_ns
        while t < t1_ns:
            h = min(self.step_ns, t1_ns - t)
            x = self.gauss.step(t * 1e-9, x, h * 1e-9)
            t += h
            if h > self.step_taken_ns:
                self.step_taken_ns = h  # what the summary reports: the step flown, not only the one asked for
        self.drive.latch(t1_ns, (x[ACTUATED[0]], x[ACTUATED[1]]), t1_ns - t0_ns)
        return x

    def _noise(self, src: tuple[GaussianNoise, float] | None) -> float:
        return src[0].next() * src[1] if src is not None else 0.0

    def sensors(self, message: str, t_ns: int, x: Sequence[float]) -> tuple[float, ...]:
        i1, i2 = ACTUATED
        if message == "ROBOT_JOINTS":
            r = self.enc_res
            return round(x[i1] / r) * r, round(x[i2] / r) * r
        if message == "ROBOT_RATES":
            r = self.rate_res
            v1 = x[N_JOINTS + i1] + self._noise(self.rate_noise)
            v2 = x[N_JOINTS + i2] + self._noise(self.rate_noise)
            return (round(v1 / r) * r, round(v2 / r) * r) if r > 0 else (v1, v2)
        if message == "ROBOT_TIP":
            tx, ty = self.robot.tip(x)
            return tx + self._noise(self.tip_noise), ty + self._noise(self.tip_noise)
        return tuple(x[i] + self._noise(self.strain_noise) for i in ELASTIC)

    def truth(self, t_ns: int, x: Sequence[float]) -> list[float]:
        t = t_ns * 1e-9
        q, qd = x[:N_JOINTS], x[N_JOINTS:]
        torque = self.drive.torque(t, q, qd)
        ref = self.drive.reference(t) if self.drive.enabled else (q[ACTUATED[0]], q[ACTUATED[1]])
        return [
            *q,
            *qd,
            *self.robot.tip(x),
            *self.robot.rigid_tip(x),
            *torque,
            *ref,
            1.0 if self.drive.enabled else 0.0,
        ]

    def results(self, t_ns: int, x: Sequence[float]) -> dict[str, object]:
        st = self.gauss.stats
        return {
            "plant": {
                "data": str(self.data_path),
                "plant_step_ms": (self.step_taken_ns or self.step_ns) / 1e6,
                "gauss_steps": st.steps,
                "newton_iterations_mean": round(st.iterations / st.steps, 3) if st.steps else 0.0,
                "newton_iterations_max": st.max_iterations,
                "step_splits": st.splits,
                "drive_watchdog_trips": self.drive.watchdog_trips,
            }
        }
