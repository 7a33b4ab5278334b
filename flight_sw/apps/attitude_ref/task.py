"""The ``attitude_ref`` task: propagate alpha3 at the sample rate and send theta_r, psi_r.

alpha3[k+1] = alpha3[k] + omega_k dt, dt = the task's period from the schedule, so the integration
is exact for a piecewise-constant omega. Where omega comes from depends on guidance (GUID_CMD):

  no fresh GUID_CMD, or mode 0   the nominal pitch-rate program (scenario, or the mission file's)
  mode 1 (PA), 2 (PSG)           GUID_CMD.omega, in the plane of GUID_PLANE; entering mode 1 sets
                                 alpha3 to the pointing algorithm's alpha3_0 (during the coast)
  mode 3 (hold)                  alpha3 = GUID_CMD.alpha3_hold, omega = 0

Going from mode 1 to mode 2 changes only the rate: PSG starts without a jump in the attitude command.
The frame transformation to Euler angles is in reference.py (shared with the pointing algorithm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.schema import ConfigError, Field, validate_section
from flight_sw.apps.attitude_ref.reference import euler_from_alpha3, plane_axes, program_rate, propagate
from flight_sw.executive.task import EVENT_INFO, Input, Output, Task, TaskContext

SECTION = {
    "alpha3_0_deg": Field("float", 90.0, doc="initial in-plane attitude (90 = vertical)"),
    "program": Field(
        "list",
        [[0.0, 0.0], [10.0, -0.8], [60.0, -0.4], [120.0, 0.0]],
        doc="pitch-rate program [[t_s, omega_deg_s], ...], piecewise constant",
    ),
    "mission": Field("str", "", doc="take alpha3_0 and the program from this guidance mission file instead"),
    "plane_azimuth_deg": Field("float", 0.0, doc="trajectory plane turned about the vertical"),
    "plane_tilt_deg": Field("float", 0.0, doc="trajectory plane tilted about its horizontal axis"),
}

MODE_PROGRAM, MODE_PA, MODE_PSG, MODE_HOLD = 0, 1, 2, 3


class AttitudeRefTask(Task):
    name = "attitude_ref"
    outputs = (Output("ATT_REF"),)
    # Guidance commands are optional: without them (no guidance task, or before it speaks) the
    # reference flies its program, which is not a stale-input condition.
    inputs = tuple(
        Input(sig, age, optional=True)
        for sig, age in (
            # Guidance speaks at 1 Hz: a command is good for two and a half of its periods.
            ("GUID_CMD.omega", 2500.0),
            ("GUID_CMD.alpha3_hold", 2500.0),
            ("GUID_CMD.mode", 2500.0),
            ("GUID_CMD.plane_valid", 2500.0),
            ("GUID_PLANE.azimuth", 2500.0),
            ("GUID_PLANE.tilt", 2500.0),
            ("GUID_PLANE.alpha3_0", 2500.0),
        )
    )

    def __init__(
        self,
        alpha3_0: float,
        program: list[tuple[float, float]],
        azimuth: float,
        tilt: float,
        mission_path: Path | None = None,
    ) -> None:
        self.mission_path = mission_path  # the mission file alpha3_0 and the program came from (the log attaches it)
        self.alpha3 = alpha3_0
        self.program = program
        self.h, self.v = plane_axes(azimuth, tilt)
        self.mode = MODE_PROGRAM
        self.plane: tuple[float, float] | None = None
        self._cfg = {"alpha3_0": alpha3_0, "program": program, "azimuth": azimuth, "tilt": tilt}

    @classmethod
    def from_config(cls, section: dict[str, Any], base: Path) -> AttitudeRefTask:
        cfg = validate_section(section, SECTION, "[attitude_ref]")
        if cfg["mission"]:
            from flight_sw.apps.guidance.mission import load_mission

            mission = load_mission(base / cfg["mission"])
            return cls(
                mission.alpha3_0,
                list(mission.program),
                mission.plane_azimuth + math.radians(cfg["plane_azimuth_deg"]),
                math.radians(cfg["plane_tilt_deg"]),
                base / cfg["mission"],
            )
        prog = []
        last = -math.inf
        for i, row in enumerate(cfg["program"]):
            if (
                not isinstance(row, list)
                or len(row) != 2
                or any(isinstance(x, bool) or not isinstance(x, int | float) for x in row)
            ):
                raise ConfigError(f"[attitude_ref] program[{i}] = {row!r} must be [t_s, omega_deg_s]")
            if row[0] < last:
                raise ConfigError(f"[attitude_ref] program[{i}]: times must not decrease ({row[0]} after {last})")
            last = row[0]
            prog.append((float(row[0]), math.radians(row[1])))
        return cls(
            math.radians(cfg["alpha3_0_deg"]),
            prog,
            math.radians(cfg["plane_azimuth_deg"]),
            math.radians(cfg["plane_tilt_deg"]),
        )

    def describe(self) -> dict[str, object]:
        return dict(self._cfg)

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        v, f = ctx.values, ctx.fresh
        guided = f[2]
        mode = int(v[2]) if guided else MODE_PROGRAM
        if mode != MODE_PROGRAM and v[3] and f[4]:
            plane = (v[4], v[5])
            if plane != self.plane:
                self.plane = plane
                self.h, self.v = plane_axes(plane[0], plane[1])
                ctx.event(
                    "plane_set",
                    f"trajectory plane from guidance: azimuth {math.degrees(plane[0]):.4f} deg, "
                    f"tilt {math.degrees(plane[1]):.4f} deg",
                    EVENT_INFO,
                )
        if mode == MODE_PA and self.mode != MODE_PA and f[6]:
            self.alpha3 = v[6]  # the pointing algorithm's attitude, taken during the coast
        if mode == MODE_HOLD:
            self.alpha3 = v[1]
        if mode != self.mode:
            ctx.event("reference_mode", f"attitude reference mode {self.mode} -> {mode}", EVENT_INFO)
            self.mode = mode
        theta, psi = euler_from_alpha3(self.alpha3, self.h, self.v)
        out = (theta, psi, self.alpha3)
        if mode in (MODE_PA, MODE_PSG):
            omega = v[0]
        elif mode == MODE_HOLD:
            omega = 0.0
        else:
            omega = program_rate(self.program, ctx.t_ns * 1e-9)
        self.alpha3 = propagate(self.alpha3, omega, ctx.period_ns * 1e-9)
        return (out,)
