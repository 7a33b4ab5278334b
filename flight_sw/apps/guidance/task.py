"""The ``guidance`` task: VLS guidance — pointing algorithm (PA), pitch-rate guidance (PSG), sequencing.

Released at 1 Hz (the schedule's ``rate_hz = 1``, ``resumable = true``): at each release it reads
navigation, runs the sequencing and, in the 3rd-stage burn, starts a PSG solve; a solve is a job of
``predictions_per_slice`` predictor runs per activation, continued by the executive in the following
minor frames until done. Its deadline is the next release: a job still unfinished then is reported
by the executive (``deadline_missed``) and the guidance holds its last good omega (fallback code 3
in GUID_STATUS). The new omega goes out (GUID_CMD) in the slice where the solve finishes.

Phases, detected from navigation (stage number, sensed acceleration) and flight time:
  ascent   stages 1-2: the nominal pitch program (attitude_ref's own, GUID_CMD mode 0)
  coast23  after stage-2 separation: PA computes the 3rd-stage plane and initial attitude (mode 1)
  burn3    3rd stage: PA's attitude ramped at the nominal rate (mode "pa"), or PSG's omega (mode 2)
  coast34  after 3rd-stage burnout: hold the 4th-stage pointing (mode 3), spin up and ignite at apogee
  stage4   4th stage burning (spin-stabilised: nothing to steer)
In guidance mode "none" everything is the nominal open-loop program, with nominal 4th-stage
pointing and timing: the reference against which the Monte Carlo shows what guidance buys.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from bus.schema import Field, validate_section
from flight_sw.apps.attitude_ref.reference import plane_axes
from flight_sw.apps.guidance import frames, psg
from flight_sw.apps.guidance.mission import Mission, load_mission
from flight_sw.apps.guidance.predictor import coast_to_apogee, predict
from flight_sw.executive.task import EVENT_DEBUG, EVENT_INFO, EVENT_WARNING, Input, Output, Task, TaskContext

MODES = ("none", "pa", "pa+psg")
DEFAULT_MISSION = Path(__file__).with_name("vls_mission.toml")

SECTION = {
    "mode": Field("str", "pa+psg", choices=MODES, doc="none: nominal program; pa: pointing; pa+psg: and PSG"),
    "mission": Field("str", "", doc="mission data file (default: flight_sw/apps/guidance/vls_mission.toml)"),
    "alternate_altitude": Field("bool", True, doc="PSG may aim lower when the energy is short"),
    "predictions_per_slice": Field(
        "int", 0, minimum=0, doc="predictor runs per minor frame (0: the mission's; 1 fits a 2 ms minor frame)"
    ),
}

CMD_PROGRAM, CMD_PA, CMD_PSG, CMD_HOLD = 0, 1, 2, 3
ALTERNATE_REPORT_M = 1000.0

Vec = tuple[float, float, float]


class GuidanceTask(Task):
    name = "guidance"
    outputs = (Output("GUID_CMD"), Output("GUID_PLANE"), Output("GUID_STATUS"), Output("STAGE_CMD"))

    def __init__(self, mission: Mission, mode: str, alternate: bool) -> None:
        self.m = mission
        self.mode = mode
        self.alternate = alternate
        age = 100.0
        nav = (
            "NAV_POS_XY.x",
            "NAV_POS_XY.y",
            "NAV_POS_Z.z",
            "NAV_POS_Z.stage",
            "NAV_POS_Z.sensed_accel",
            "NAV_VEL_XY.vx",
            "NAV_VEL_XY.vy",
            "NAV_VEL_Z.vz",
        )
        self.inputs = (
            *(Input(sig, age) for sig in nav),
            Input("ATT_REF.alpha3", 1000.0),
            Input("NAV_ATT.theta", age),
            Input("NAV_ATT.psi", age),
        )
        self.phase = "ascent"
        self.t_sep2: float | None = None
        self.t_ign3: float | None = None
        self.t_bo3: float | None = None
        self.cmd_mode = CMD_PROGRAM
        self.omega = 0.0
        self.alpha3_hold = mission.alpha3_0
        self.n_target: Vec | None = None  # normal of the target orbit plane (PA)
        self.t_ramp = mission.t_ignite3  # set to the release grid when PA starts
        self.plane: tuple[float, float, float] | None = None  # azimuth, tilt, alpha3_0
        self.axes = plane_axes(0.0, 0.0)  # (h0, v) of the plane guidance steers in
        self.job: Generator[None, None, Any] | None = None
        self.job_kind = ""
        self.next_psg = 0.0
        self.job_done = False  # a solve finished in this activation: send the new command now
        self.last: psg.PsgSolution | None = None
        self.status_due = False
        self.spin_up = 0
        self.ignite = 0
        self.attitude: tuple[float, float] | None = None  # NAV_ATT (theta, psi) of this release
        self.ignition_delay = 0.0  # s after delivery (STAGE_CMD.ignition_delay: the sequencer's timer)
        self.t_apogee: float | None = None  # Kepler apogee predicted at 3rd-stage burnout (guided)
        self.nav_ok = True
        self.solves = 0
        self.misses = 0
        self.fallbacks = 0
        self.psg_solves = 0
        self.psg_converged = 0
        self.max_iterations = 0
        self.pa_converged: bool | None = None
        self.alternate_used = False
        self.t_ignite_cmd: float | None = None
        g = mission.sequencing
        self.thr = g["ignition_threshold_mps2"]
        self.spin_lead = g["spin_up_lead_s"]

    @classmethod
    def from_config(cls, section: dict[str, Any], base: Path) -> GuidanceTask:
        cfg = validate_section(section, SECTION, "[guidance]")
        path = base / cfg["mission"] if cfg["mission"] else DEFAULT_MISSION
        mission = load_mission(path)
        if cfg["predictions_per_slice"]:
            # The slicing is the schedule's business, not the mission's: a faster minor frame needs smaller slices.
            mission = replace(mission, psg={**mission.psg, "predictions_per_slice": cfg["predictions_per_slice"]})
        return cls(mission, cfg["mode"], cfg["alternate_altitude"])

    def describe(self) -> dict[str, object]:
        return {
            "mode": self.mode,
            "mission": str(self.m.path),
            "alternate_altitude": self.alternate,
            "target_altitude_km": (self.m.r_target - self.m.r_earth) / 1e3,
        }

    # -- the predictor, bound to the current plane and stage-3 timing --------------------------------
    def _predictor(self, r: Vec, v: Vec, t: float, alpha3_now: float, rate_fixed: float | None) -> Any:
        m = self.m
        # Staging follows the motors' burn times, which the dispersions do not change: the nominal
        # ignition time is exact, where detection at 1 Hz would be up to a second late.
        t_ign = m.t_ignite3
        h0, up = self.axes
        step = m.psg["predictor_step_s"]
        lag = m.psg["acs_lag_s"]

        if rate_fixed is None:  # PSG: the unknown is omega, from the current attitude on

            def f(omega: float) -> tuple[Vec, Vec]:
                rb, vb, _ = predict(r, v, t, t_ign, m.stage3, alpha3_now, omega, h0, up, m.mu, step_s=step, lag_s=lag)
                return rb, vb
        else:  # PA: the unknown is the attitude at ignition, the rate is the nominal one after it

            def f(omega: float) -> tuple[Vec, Vec]:  # 'omega' here is the attitude when the ramp starts
                a_now = omega - rate_fixed * (self.t_ramp - t)
                rb, vb, _ = predict(
                    r, v, t, t_ign, m.stage3, a_now, rate_fixed, h0, up, m.mu, step_s=step, lag_s=lag
                )
                return rb, vb

        return f

    def _start_pa(self, ctx: TaskContext, r: Vec, v: Vec, t: float) -> None:
        m = self.m
        k = frames.earth_axis_in_launch_frame(m.site_latitude, m.launch_azimuth)
        normal = frames.plane_with_inclination(r, v, k, m.inclination)
        self.n_target = normal
        # The velocity still has a component out of the target plane (the site's eastward speed, the
        # ascent flown in another plane): the 3rd stage thrusts in the target plane turned about the
        # radial by delta, which removes it over the burn (sin delta ~ -v_n / (dV3 cos(elevation))).
        v_n = frames.dot(v, normal)
        s3 = m.stage3
        dv3 = s3.isp_s * 9.80665 * math.log(s3.mass_ignition_kg / s3.mass_at(s3.burn_time))
        elevation = math.asin(max(-1.0, min(1.0, frames.dot(frames.unit(v), frames.unit(r)))))
        sin_d = max(-0.2, min(0.2, -v_n / (dv3 * math.cos(elevation))))
        thrust_plane = frames.yawed_plane(normal, r, math.asin(sin_d))
        az, tilt, h0, up = frames.plane_angles(thrust_plane)
        self.axes = (h0, up)
        # First guess: keep the current flight direction's elevation in the new plane.
        guess = frames.in_plane_angle(frames.unit(v), h0, up)
        f = self._predictor(r, v, t, 0.0, m.omega3_nominal)
        self.job = psg.solve(
            f,
            guess,
            R_sat=m.r_aim,
            R_min=m.r_min,
            dV=m.dv4,
            mu=m.mu,
            tol=m.pa["tolerance"],
            max_predictions=m.pa["max_predictions"],
            step=2e-3,
            limit=math.radians(20),
            allow_alternate=self.alternate,
            excess=m.psg["excess_energy"],
            R_max=m.r_aim + 1e3 * (m.psg["max_altitude_km"] - (m.r_target - m.r_earth) / 1e3),
        )
        self.job_kind = "pa"
        self.plane = (az, tilt, guess)
        self.omega = m.omega3_nominal
        period = ctx.period_ns * 1e-9
        self.t_ramp = math.ceil(m.t_ignite3 / period - 1e-9) * period
        ctx.event(
            "pa_start",
            f"pointing algorithm: plane azimuth {math.degrees(az):.3f} deg, tilt {math.degrees(tilt):.3f} deg "
            f"(out-of-plane velocity {v_n:.1f} m/s, yaw {math.degrees(math.asin(sin_d)):.3f} deg); "
            "solving the 3rd-stage attitude",
            EVENT_INFO,
        )

    def _start_psg(self, ctx: TaskContext, r: Vec, v: Vec, t: float, alpha3_now: float) -> None:
        m = self.m
        if m.psg["attitude"] == "measured" and self.attitude is not None:
            # Predict from the attitude the vehicle has, not the one it was told to have: an attitude
            # error of the 3rd stage (an ACS bias) is then in the prediction from the first solve,
            # instead of being learnt from the trajectory over the burn. The measured attitude lags
            # the ramp by omega * lag; adding that back gives the reference-equivalent the predictor's
            # lag model starts from (in the nominal case: the reference itself).
            th, ps = self.attitude
            d = (math.cos(ps) * math.sin(th), math.cos(ps) * math.cos(th), math.sin(ps))
            h0, up = self.axes
            alpha3_now = frames.in_plane_angle(d, h0, up) + self.omega * m.psg["acs_lag_s"]
        f = self._predictor(r, v, t, alpha3_now, None)
        self.job = psg.solve(
            f,
            self.omega,
            R_sat=m.r_aim,
            R_min=m.r_min,
            dV=m.dv4,
            mu=m.mu,
            tol=m.psg["tolerance"],
            max_predictions=m.psg["max_predictions"],
            limit=math.radians(m.psg["omega_limit_deg_s"]),
            allow_alternate=self.alternate,
            excess=m.psg["excess_energy"],
            R_max=m.r_aim + 1e3 * (m.psg["max_altitude_km"] - (m.r_target - m.r_earth) / 1e3),
        )
        self.job_kind = "psg"

    def _missed(self, ctx: TaskContext, t: float) -> None:
        """The executive found the job unfinished at this release (and has reported it): fall back."""
        self.misses += 1
        self.job = None
        ctx.event(
            "guidance_fallback",
            f"{self.job_kind} solve not finished by its deadline (t = {t:.2f} s): holding the last good command",
            EVENT_WARNING,
        )
        if self.last is not None:
            self.last = psg.PsgSolution(
                self.omega,
                self.last.beta0,
                self.last.residual,
                0,
                False,
                self.last.target_radius,
                self.last.alternate,
                psg.FALLBACK_DEADLINE,
            )
            self.status_due = True

    def _advance_job(self, ctx: TaskContext) -> None:
        if self.job is None:
            return
        for _ in range(self.m.psg["predictions_per_slice"]):
            ctx.work += 1  # one predictor run: the unit of the target-CPU cost model (cost_per_unit_us)
            try:
                next(self.job)
            except StopIteration as stop:
                self._finish(ctx, stop.value)
                return
        ctx.more = True  # continue in the next minor frame

    def _finish(self, ctx: TaskContext, sol: psg.PsgSolution) -> None:
        self.job = None
        self.job_done = True
        self.solves += 1
        self.max_iterations = max(self.max_iterations, sol.iterations)
        m = self.m
        if self.job_kind == "pa":
            az, tilt, _ = self.plane  # type: ignore[misc]
            self.plane = (az, tilt, sol.omega)  # the solved unknown is the attitude at ignition
            self.cmd_mode = CMD_PA
            self.pa_converged = sol.converged
            ctx.event(
                "pa_done",
                f"pointing algorithm: alpha3 at ignition {math.degrees(sol.omega):.4f} deg "
                f"({'converged' if sol.converged else 'NOT converged'}, {sol.iterations} predictions, "
                f"residual {sol.residual:.2e}, target {m.aimed_altitude_km(sol.target_radius):.1f} km)",
                EVENT_INFO if sol.converged else EVENT_WARNING,
            )
            self._note_alternate(ctx, sol, "PA")
        else:
            lim = math.radians(m.psg["omega_limit_deg_s"])
            self.psg_solves += 1
            if sol.converged:
                self.psg_converged += 1
                self.omega = max(-lim, min(lim, sol.omega))
            else:
                self.fallbacks += 1
                ctx.event(
                    "psg_not_converged",
                    f"PSG did not converge ({sol.iterations} predictions, residual "
                    f"{sol.residual:.2e}); holding omega {math.degrees(self.omega):.5f} deg/s",
                    EVENT_WARNING,
                )
            self._note_alternate(ctx, sol, "PSG")
            ctx.event(
                "psg_solution",
                f"PSG omega {math.degrees(self.omega):.5f} deg/s ({sol.iterations} predictions, residual "
                f"{sol.residual:.2e}, beta0 {math.degrees(sol.beta0):.3f} deg, target "
                f"{m.aimed_altitude_km(sol.target_radius):.1f} km)",
                EVENT_DEBUG,
            )
            self.cmd_mode = CMD_PSG
        self.last = sol
        self.status_due = True

    def _note_alternate(self, ctx: TaskContext, sol: psg.PsgSolution, who: str) -> None:
        """An alternate altitude aimed at (by PA's solve or PSG's): event once, ``alternate_altitude`` in the summary.

        The nominal vehicle has no energy margin by design (docs/launch.md), so it aims a few hundred metres
        low as often as not: reported as an alternate altitude only beyond 1 km."""
        m = self.m
        alternate = abs(m.r_aim - sol.target_radius) > ALTERNATE_REPORT_M
        if alternate and not self.alternate_used:
            ctx.event(
                "alternate_altitude",
                f"energy {'short' if sol.target_radius < m.r_aim else 'in excess'}: {who} aims at "
                f"{m.aimed_altitude_km(sol.target_radius):.1f} km "
                f"instead of {(m.r_target - m.r_earth) / 1e3:.1f} km",
                EVENT_WARNING,
            )
        self.alternate_used = self.alternate_used or alternate

    # -- one activation ------------------------------------------------------------------------------
    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        t = ctx.t_ns * 1e-9
        self.job_done = False
        if ctx.deadline_missed:
            self._missed(ctx, t)
        if ctx.slice > 0:  # a continuation: only the job's next predictions
            self._advance_job(ctx)
            return self._outputs(ctx, release=False)
        m = self.m
        val = ctx.values
        fresh = all(ctx.fresh[:8])
        if not fresh:
            if self.nav_ok:
                ctx.event("nav_stale", "navigation stale: guidance holds its last command", EVENT_WARNING)
            self.nav_ok = False
        else:
            if not self.nav_ok:
                ctx.event("nav_fresh", "navigation fresh again", EVENT_INFO)
            self.nav_ok = True
            r = (val[0], val[1], val[2])
            v = (val[5], val[6], val[7])
            stage = int(val[3])
            acc = val[4]
            # The schedule runs guidance after attitude_ref: ATT_REF.alpha3 is the reference at this frame's t.
            alpha3_ref = val[8] if ctx.fresh[8] else m.alpha3_0
            self.attitude = (val[9], val[10]) if ctx.fresh[9] and ctx.fresh[10] else None
            self._phases(ctx, t, r, v, stage, acc, alpha3_ref)
            self._advance_job(ctx)
        return self._outputs(ctx, release=True)

    def _phases(self, ctx: TaskContext, t: float, r: Vec, v: Vec, stage: int, acc: float, alpha3_ref: float) -> None:
        m = self.m
        burn = m.stage3.burn_time
        if self.phase == "ascent" and stage >= 3:
            self.phase = "coast23"
            self.t_sep2 = t
            ctx.event("stage2_separation", f"stage-2 separation detected at t = {t:.2f} s", EVENT_INFO)
        if self.phase == "coast23":
            if (
                self.mode != "none"
                and self.plane is None
                and t >= (self.t_sep2 or t) + m.pa["after_stage2_separation_s"]
            ):
                self._start_pa(ctx, r, v, t)
            if stage == 3 and acc > self.thr:
                self.phase = "burn3"
                self.t_ign3 = t
                self.next_psg = m.t_ignite3 + m.psg["start_after_ignition_s"]
                ctx.event("stage3_ignition", f"stage-3 ignition detected at t = {t:.2f} s", EVENT_INFO)
        if self.phase == "burn3":
            t_ign = m.t_ignite3
            if self.mode == "pa+psg" and t >= self.next_psg and t <= t_ign + burn - m.psg["stop_before_burnout_s"]:
                self.next_psg += m.psg["period_s"]
                self._start_psg(ctx, r, v, t, alpha3_ref)
            if t > t_ign + 0.8 * burn and acc < self.thr:
                self.phase = "coast34"
                self.t_bo3 = t
                if self.job is not None and self.job_kind == "psg":
                    self.job = None  # nothing left to steer
                ctx.event("stage3_burnout", f"stage-3 burnout detected at t = {t:.2f} s", EVENT_INFO)
                self._point_stage4(ctx, r, v, t)
        if self.phase == "coast34":
            # Ignition: open loop at the nominal time; guided, ``ignition_lead_s`` before the Kepler
            # apogee predicted at 3rd-stage burnout (_point_stage4). That prediction is the one the
            # nominal timing was designed with (fswemu design launch), so J2's shift of the true apogee
            # is in the calibrated lead and the nominal guided flight fires when the open loop does; a
            # prediction refreshed during the coast would move the burn by that shift (~1 s, ~4 km of
            # apsis in eccentricity).
            half = 0.5 * ctx.period_ns * 1e-9
            if self.mode == "none" or self.t_apogee is None:
                t_ignite = m.t_ignite4
                t_spin = m.t_spin_up
            else:
                t_ignite = self.t_apogee - m.sequencing["ignition_lead_s"]
                t_spin = t_ignite - self.spin_lead
            if not self.spin_up and t + half >= t_spin:
                self.spin_up = 1
                ctx.event("stage4_spin_up", f"4th-stage spin-up at t = {t:.2f} s", EVENT_INFO)
            if not self.ignite and t + 2 * half > t_ignite:
                # The last release before the instant arms the sequencer's timer for the remainder.
                self.ignite = 1
                self.ignition_delay = min(1.023, max(0.0, t_ignite - t))
                self.t_ignite_cmd = t + self.ignition_delay
                ctx.event(
                    "stage4_ignition_cmd",
                    f"4th-stage ignition commanded at t = {t:.2f} s "
                    f"(altitude {(math.sqrt(frames.dot(r, r)) - m.r_earth) / 1e3:.2f} km)",
                    EVENT_INFO,
                )
            if stage == 4 and acc > self.thr:
                self.phase = "stage4"

    def _point_stage4(self, ctx: TaskContext, r: Vec, v: Vec, t: float) -> None:
        """The 4th stage fires along its spin axis, frozen at ignition. Open loop: the nominal direction.
        Guided: the local horizontal at the coming apogee, turned out of the orbit plane just enough to
        null the velocity still out of the target plane (its fixed impulse cannot be aimed any better)."""
        m = self.m
        self.cmd_mode = CMD_HOLD
        if self.mode == "none" or self.n_target is None:
            ct, st, cp, sp = (
                math.cos(m.stage4_theta),
                math.sin(m.stage4_theta),
                math.cos(m.stage4_psi),
                math.sin(m.stage4_psi),
            )
            d = (cp * st, cp * ct, sp)
        else:
            mu = m.mu
            n = frames.unit(frames.cross(r, v))
            rn = math.sqrt(frames.dot(r, r))
            rv = frames.dot(r, v)
            v2 = frames.dot(v, v)
            ev = frames.add(frames.scale(r, (v2 - mu / rn) / mu), frames.scale(v, -rv / mu))
            ra_dir = frames.scale(frames.unit(ev), -1.0) if math.sqrt(frames.dot(ev, ev)) > 1e-9 else frames.unit(r)
            along = frames.unit(frames.cross(n, ra_dir))  # horizontal at apogee, in the orbit plane
            _, va, t_to_apogee = coast_to_apogee(r, v, mu)
            self.t_apogee = t + t_to_apogee
            nt = self.n_target
            v_na = va * frames.dot(along, nt)  # out of the target plane at apogee
            in_plane = frames.unit(frames.add(along, frames.scale(nt, -frames.dot(along, nt))))
            sg = max(-0.2, min(0.2, -v_na / m.dv4))
            d = frames.add(frames.scale(in_plane, math.sqrt(1.0 - sg * sg)), frames.scale(nt, sg))
        az, a4 = frames.plane_containing(d)
        self.plane = (az, 0.0, a4)
        self.alpha3_hold = a4
        theta, psi = math.atan2(d[0], d[1]), math.asin(max(-1.0, min(1.0, d[2])))
        ctx.event(
            "stage4_pointing",
            f"4th-stage pointing theta {math.degrees(theta):.4f} deg, psi {math.degrees(psi):.4f} deg "
            f"({'nominal' if self.mode == 'none' else 'horizontal at the predicted apogee'})",
            EVENT_INFO,
        )

    def _outputs(self, ctx: TaskContext, release: bool) -> Sequence[Sequence[float] | None]:
        m = self.m
        if self.mode == "none":
            mode = CMD_HOLD if self.phase in ("coast34", "stage4") else CMD_PROGRAM
        else:
            mode = self.cmd_mode if self.phase != "ascent" else CMD_PROGRAM
        # The 3rd-stage ramp starts at the first release at or after the nominal ignition (PA's design).
        ramping = self.phase in ("coast23", "burn3") and ctx.t_ns * 1e-9 >= self.t_ramp - 1e-6
        omega = self.omega if (ramping and self.mode != "none" and mode in (CMD_PA, CMD_PSG)) else 0.0
        plane_valid = 1 if (self.plane is not None and mode in (CMD_PA, CMD_PSG, CMD_HOLD)) else 0
        # GUID_CMD at every release and as soon as a solve has a new answer; the plane at every release.
        cmd = (omega, self.alpha3_hold, mode, plane_valid) if (release or self.job_done) else None
        plane = None
        if self.plane is not None and (release or self.job_done):
            plane = self.plane
        status = None
        if self.status_due and self.last is not None:
            s = self.last
            status = (
                s.beta0,
                max(-0.0327, min(0.0327, s.residual)),
                m.aimed_altitude_km(s.target_radius),
                min(31, s.iterations),
                1 if s.converged else 0,
                s.fallback,
            )
            self.status_due = False
        stage_cmd = (
            (self.ignite, self.spin_up, self.ignition_delay) if (release and (self.ignite or self.spin_up)) else None
        )
        return (cmd, plane, status, stage_cmd)

    def summary(self) -> dict[str, object]:
        """Guidance statistics of the run (Monte Carlo cases.csv; summary.json of a SIL run)."""
        m = self.m
        last = self.last
        return {
            "mode": self.mode,
            "pa_converged": self.pa_converged,
            "psg_solves": self.psg_solves,
            "psg_converged": self.psg_converged,
            "psg_fallbacks": self.fallbacks,
            "deadline_misses": self.misses,
            "max_iterations": self.max_iterations,
            "last_residual": last.residual if last is not None else None,
            "target_alt_km": m.aimed_altitude_km(last.target_radius if last is not None else m.r_aim),
            "mission_target_alt_km": (m.r_target - m.r_earth) / 1e3,
            "alternate_altitude": self.alternate_used,
            "omega_final_deg_s": math.degrees(self.omega),
            "t_stage3_ignition_s": self.t_ign3,
            "t_stage4_ignition_cmd_s": self.t_ignite_cmd,
        }
