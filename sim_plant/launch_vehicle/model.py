"""VLS-class four-stage solid launcher: point-mass ascent in ECI with a second-order attitude loop.

State (10 plain floats): r_ECI (m, 3), v_ECI (m/s, 3, inertial), theta, theta_dot, psi, psi_dot (the
thrust axis' Euler angles in the launch frame L and their rates). Frames and conventions:
sim_plant/launch_vehicle/earth.py and README.md; all vehicle numbers: vls.toml.

    dr/dt = v
    dv/dt = g_J2(r) + (T(t) d + D) / m(t)
    D = -1/2 rho(h) |v_rel| v_rel C_D(Mach) k_CD S_ref,   v_rel = v - omega_E x r
    theta'' = 2 zeta w_n (sat(w_n / (2 zeta) (theta_r - theta), +-rate_limit) - theta')   (and psi)

Unsaturated, the attitude loop is theta'' + 2 zeta w_n theta' + w_n^2 theta = w_n^2 theta_r; when
the proportional rate demand exceeds the limit the rate follows the limit (first order, 1/(2 zeta w_n)),
so |theta'| never exceeds it. The thrust d = (cos psi sin theta, cos psi cos theta, sin psi) in L.

Propulsion and staging are functions of time with exact event times, whatever the tick: stage 1
ignites at t = 0 (lift-off; the pad holds the vehicle, co-rotating with the Earth, until the thrust
exceeds the weight), every later time follows from the thrust tables (thrust = table of time since
ignition, mass flow = thrust / (Isp g0)): burnout = ignition + table length, separation = burnout +
1 s, stage 2 ignites at stage-1 separation, stage 3 ``stage3_coast_s`` after stage-2 separation,
stage 4 when STAGE_CMD.ignite_stage4 = 1 is delivered after stage-3 separation (earlier commands are
ignored and counted) or at the data file's fallback time. The reported stage (1..4) changes at each
separation. Events that depend on the state are taken at tick boundaries (discrete_update): the
fairing jettison (first tick at or above 110 km, at the latest at stage-3 separation), the records
of the coast apogee and of the burnout state.

4th stage (spin-stabilised, fixed impulse): at ignition the thrust direction freezes in inertial
space at the *commanded* attitude (theta_r, psi_r) held at that instant, turned by the misalignment
dispersion; it stays there through the burn. NAV_ATT then reports the frozen command (the
navigation, in the equipment bay, cannot see the misalignment); truth reports the real direction.
"""

from __future__ import annotations

import bisect
import cmath
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bus.schema import ConfigError, Field, config_number
from sim_plant.launch_vehicle import atmosphere
from sim_plant.launch_vehicle.data import DEFAULT_DATA, Vehicle, load_vehicle
from sim_plant.launch_vehicle.earth import (
    Vec,
    ellipsoid_height,
    euler,
    from_launch,
    geocentric_latitude,
    gravity,
    launch_azimuth,
    launch_frame,
    misaligned,
    site_ecef,
    to_launch,
)
from sim_plant.launch_vehicle.orbit import orbit_elements
from sim_plant.model import PlantModel
from sim_plant.sensors import GaussianNoise, SensorChannel

SENSED = ("x", "y", "z", "vx", "vy", "vz", "sensed_accel", "theta", "psi", "spin_rate")
GRAVITY = ("j2", "central", "none")
# m: no drag above this height. There the 1976 density is below 2e-11 kg/m^3: this vehicle's drag
# deceleration is below 3e-7 m/s^2 (1e-4 m/s over the whole coast), and the coast to the 4th-stage
# ignition, most of a flight's ticks, skips the atmosphere entirely (a Monte Carlo case runs ~10 % faster).
_ATM_TOP = 3.0e5
_PI = math.pi
_TWO_PI = 2.0 * math.pi


# rad: the largest attitude dispersion a case may set (20 deg; the note's are 1-2 deg at 3 sigma). Beyond it
# the angles wrap or turn the vehicle round, which is no dispersion but a configuration error.
MAX_ATTITUDE_DISPERSION_RAD = 0.35


def _two_angles(v: Any) -> str | None:
    if len(v) != 2 or any(isinstance(a, bool) or not isinstance(a, int | float) for a in v):
        return "must be two angles [pitch, yaw] in rad"
    for i, a in enumerate(v):
        if not math.isfinite(a):
            return f"element {i} ({a!r}) is not a finite number"
        if abs(a) > MAX_ATTITUDE_DISPERSION_RAD:
            return f"element {i} ({a!r}) is beyond +/-{MAX_ATTITUDE_DISPERSION_RAD:g} rad"
    return None


SECTION = {
    "data": Field("str", "", doc="vehicle data file, relative to the scenario (default: launch_vehicle/vls.toml)"),
    "acs_natural_frequency_rad_s": Field("float", 4.0, minimum=0.01, doc="attitude loop natural frequency"),
    "acs_damping": Field("float", 0.7, minimum=0.05, doc="attitude loop damping ratio"),
    "acs_rate_limit_deg_s": Field("float", 10.0, minimum=0.01, doc="attitude rate limit"),
    "noise_std": Field(
        "table",
        {},
        doc="1-sigma white noise per quantity: x, y, z (m), vx, vy, vz (m/s), "
        "sensed_accel (m/s^2), theta, psi (rad), spin_rate (rad/s); default none",
    ),
    "bias": Field("table", {}, doc="constant bias per quantity (same names); default none"),
    "impulse_factor_stage1": Field(
        "float",
        1.0,
        minimum=0.5,
        maximum=1.5,
        doc="dispersion: stage-1 thrust x factor (same burn time and propellant)",
    ),
    "impulse_factor_stage2": Field("float", 1.0, minimum=0.5, maximum=1.5, doc="dispersion: the same for stage 2"),
    "mass_factor": Field(
        "float",
        1.0,
        minimum=0.8,
        maximum=1.2,
        doc="dispersion: lift-off mass x factor, applied to the inert masses (not propellant, not payload)",
    ),
    "cd_factor": Field("float", 1.0, minimum=0.0, doc="dispersion: drag coefficient x factor"),
    "stage4_misalignment_rad": Field(
        "list", [0.0, 0.0], check=_two_angles, doc="dispersion: 4th-stage thrust misalignment [pitch, yaw] (rad)"
    ),
    "stage3_attitude_error_rad": Field(
        "float",
        0.0,
        minimum=-MAX_ATTITUDE_DISPERSION_RAD,
        maximum=MAX_ATTITUDE_DISPERSION_RAD,
        doc="dispersion: added to theta_r during the 3rd-stage burn",
    ),
    "gravity": Field("str", "j2", choices=GRAVITY, doc="j2 (default), central (mu/r^2) or none (tests)"),
    "drag": Field("bool", True, doc="aerodynamic drag on (false: tests)"),
    "integrator_max_step_ms": Field(
        "float", 40.0, minimum=0.01, doc="longest RK4 sub-step this model needs (set [plant] max_step_ms to it)"
    ),
}

TRUTH_FIELDS = (
    ("r_eci_m", 3),
    ("v_eci_mps", 3),
    ("stage", 1),
    ("mass_kg", 1),
    ("altitude_km", 1),
    ("speed_mps", 1),
    ("flight_path_angle_deg", 1),
    ("theta_deg", 1),
    ("psi_deg", 1),
    ("theta_r_deg", 1),
    ("psi_r_deg", 1),
    ("thrust_n", 1),
    ("dynamic_pressure_pa", 1),
    ("mach", 1),
    ("sensed_accel_mps2", 1),
    ("r_l_m", 3),
    ("v_l_mps", 3),
    ("spin_rate_rad_s", 1),
)


class LaunchVehicle(PlantModel):
    name = "launch_vehicle"
    truth_fields = TRUTH_FIELDS
    actuator_messages = ("ATT_REF", "STAGE_CMD")
    sensor_messages = ("NAV_POS_XY", "NAV_POS_Z", "NAV_VEL_XY", "NAV_VEL_Z", "NAV_ATT")

    def __init__(self, cfg: dict[str, Any], base: Path, seed_seq: np.random.SeedSequence) -> None:
        path = (base / cfg["data"]) if cfg["data"] else DEFAULT_DATA
        v = load_vehicle(path)
        self.vehicle: Vehicle = v
        self.data_path = path
        # -- dispersions -------------------------------------------------------------------------
        k1, k2 = cfg["impulse_factor_stage1"], cfg["impulse_factor_stage2"]
        fm = cfg["mass_factor"]
        self.inert_scale = 1.0 + (fm - 1.0) * v.liftoff_mass_kg / v.inert_total_kg
        self.cd_factor = cfg["cd_factor"]
        mis = cfg["stage4_misalignment_rad"]
        self.misalignment = (float(mis[0]), float(mis[1]))
        self.stage3_error = cfg["stage3_attitude_error_rad"]
        self.dispersions = {
            "impulse_factor_stage1": k1,
            "impulse_factor_stage2": k2,
            "mass_factor": fm,
            "inert_scale": self.inert_scale,
            "cd_factor": self.cd_factor,
            "stage4_misalignment_rad": list(self.misalignment),
            "stage3_attitude_error_rad": self.stage3_error,
        }
        # -- Earth, site, launch frame -----------------------------------------------------------
        self.mu, self.r_eq, self.j2, self.omega, self.flat = v.mu, v.r_equator, v.j2, v.omega_earth, v.flattening
        self.g0 = v.g0
        self._gmode = 2 - GRAVITY.index(cfg["gravity"])  # 2 j2, 1 central, 0 none
        self._j2k = 1.5 * self.j2 * self.r_eq * self.r_eq
        self._drag = bool(cfg["drag"])
        self.r_site = site_ecef(v.site_latitude, v.site_longitude, v.site_height_m, v.r_equator, v.flattening)
        self.site_geocentric_latitude = geocentric_latitude(self.r_site)
        self.azimuth = (
            v.azimuth if v.azimuth is not None else launch_azimuth(self.site_geocentric_latitude, v.inclination)
        )
        self.C = launch_frame(self.r_site, self.azimuth)
        # -- masses ------------------------------------------------------------------------------
        st = v.stages
        s = self.inert_scale
        self.inert = tuple(s * x.inert_kg for x in st)
        self.m_fairing = s * v.fairing_kg
        self.m_bay = s * v.equipment_bay_kg
        self.m_payload = v.payload_kg
        prop = tuple(x.motor.propellant_kg for x in st)
        self.liftoff_mass = sum(self.inert) + sum(prop) + self.m_fairing + self.m_bay + self.m_payload
        m0 = [self.liftoff_mass]
        m0.append(m0[0] - prop[0] - self.inert[0])
        m0.append(m0[1] - prop[1] - self.inert[1])
        m0.append(m0[2] - prop[2] - self.inert[2] - self.m_bay)
        self._m0 = tuple(m0)
        self._k = (k1, k2, 1.0, 1.0)
        # -- timeline (exact functions of the ignition times) -------------------------------------
        d = v.separation_delay_s
        self.t_ign = [0.0, 0.0, 0.0, 0.0]
        self.t_bo = [0.0, 0.0, 0.0, 0.0]
        self.t_sep = [0.0, 0.0, 0.0, math.inf]
        self.t_bo[0] = st[0].motor.burn_s
        self.t_sep[0] = self.t_bo[0] + d
        self.t_ign[1] = self.t_sep[0]
        self.t_bo[1] = self.t_ign[1] + st[1].motor.burn_s
        self.t_sep[1] = self.t_bo[1] + d
        self.t_ign[2] = self.t_sep[1] + v.stage3_coast_s
        self.t_bo[2] = self.t_ign[2] + st[2].motor.burn_s
        self.t_sep[2] = self.t_bo[2] + d
        if v.stage4_fallback_s < self.t_sep[2]:
            raise ConfigError(
                f"{path}: stage4_fallback_ignition_s = {v.stage4_fallback_s} s is before stage-3 "
                f"separation ({self.t_sep[2]:.3f} s)"
            )
        self._ph_start = (-math.inf, self.t_sep[0], self.t_sep[1], self.t_sep[2])
        self._ph: list[tuple[Any, ...]] = [()] * 4
        for i in range(3):
            self._set_phase(i, self.t_ign[i])
        self.stage4_source = "fallback"
        self._set_t4(v.stage4_fallback_s, "fallback")
        self.t_fairing = self.t_sep[2]  # at the latest
        self._fairing_detected = False
        self.fairing_altitude = v.fairing_altitude_m
        self._mach = v.mach
        self._cd = v.cd
        self._cd_slope = tuple((v.cd[i + 1] - v.cd[i]) / (v.mach[i + 1] - v.mach[i]) for i in range(len(v.mach) - 1))
        # -- attitude control --------------------------------------------------------------------
        wn, zeta = cfg["acs_natural_frequency_rad_s"], cfg["acs_damping"]
        self.acs = {"natural_frequency_rad_s": wn, "damping": zeta, "rate_limit_deg_s": cfg["acs_rate_limit_deg_s"]}
        self._kp = wn / (2.0 * zeta)
        self._kr = 2.0 * zeta * wn
        self._rl = math.radians(cfg["acs_rate_limit_deg_s"])
        self.theta_r = 0.5 * _PI  # hold vertical until the first ATT_REF
        self.psi_r = 0.0
        self.n_att_ref = 0
        self.d4_cmd: tuple[float, float] | None = None  # (theta_r, psi_r) frozen at 4th-stage ignition
        self.d4: Vec | None = None  # the real 4th-stage thrust direction in L
        self._d4_eci: Vec = (0.0, 0.0, 0.0)
        self.t_spin = math.inf
        self.ignored_ignition_cmds = 0
        self.ignored_spin_cmds = 0
        # -- pad hold: released when the thrust exceeds the weight --------------------------------
        self._t_release = self._release_time()
        # -- records -----------------------------------------------------------------------------
        self.coast_apogee_km: float | None = None
        self.burnout_record: tuple[float, list[float]] | None = None
        self._prev: tuple[float, float] | None = None
        self.max_step_ns = max(1, round(cfg["integrator_max_step_ms"] * 1e6))
        # The fastest dynamics is the attitude loop (omega_n ~ 4 rad/s): a sliver of under 1 ms before
        # a command delivered inside the tick is one Euler step (sim_plant/integrator.py).
        self.euler_below_ns = 1_000_000
        # -- navigation errors -------------------------------------------------------------------
        for key in ("noise_std", "bias"):
            for q, v in cfg[key].items():
                if q not in SENSED:
                    raise ConfigError(f"[launch_vehicle] {key}.{q}: unknown quantity (known: {', '.join(SENSED)})")
                config_number(v, f"[launch_vehicle] {key}.{q}", 0.0 if key == "noise_std" else None)
        streams = seed_seq.spawn(len(SENSED))
        self.channels = tuple(
            SensorChannel(
                float(cfg["noise_std"].get(q, 0.0)),
                float(cfg["bias"].get(q, 0.0)),
                GaussianNoise(streams[i]) if float(cfg["noise_std"].get(q, 0.0)) > 0 else None,
            )
            for i, q in enumerate(SENSED)
        )
        self._aux_key: tuple[float, ...] = ()
        self._aux_val: tuple[Any, ...] = ()

    # -- set-up helpers ------------------------------------------------------------------------------
    def _set_phase(self, i: int, t_ign: float) -> None:
        m = self.vehicle.stages[i].motor
        self._ph[i] = (
            m.t,
            m.thrust,
            m.cum,
            m.slope,
            m.burn_s,
            t_ign,
            self._k[i],
            1.0 / (m.isp_s * m.g0),
            self._m0[i],
            self.vehicle.stages[i].sref_m2,
            m.propellant_kg,
        )

    def _set_t4(self, t: float, source: str) -> None:
        self.t_ign[3] = t
        self.t_bo[3] = t + self.vehicle.stages[3].motor.burn_s
        self.t_end = self.t_bo[3] + self.vehicle.finish_after_s
        self.stage4_source = source
        self._set_phase(3, t)

    def _release_time(self) -> float:
        r = self.r_site
        g = self._gravity(r)
        w2 = self.omega * self.omega
        up = (r[0] / math.hypot(*r), r[1] / math.hypot(*r), r[2] / math.hypot(*r))
        g_up = (g[0] + w2 * r[0]) * up[0] + (g[1] + w2 * r[1]) * up[1] + g[2] * up[2]  # < 0: the weight
        if g_up >= 0.0:
            return 0.0
        motor = self.vehicle.stages[0].motor
        k = self._k[0]

        def excess(tau: float) -> float:
            return k * motor.thrust_at(tau) + (self.liftoff_mass - motor.propellant_used(tau)) * g_up

        for j in range(len(motor.t) - 1):
            a, b = motor.t[j], motor.t[j + 1]
            if excess(b) > 0.0:
                for _ in range(80):
                    mid = 0.5 * (a + b)
                    if excess(mid) > 0.0:
                        b = mid
                    else:
                        a = mid
                return b
        raise ConfigError(f"{self.data_path}: the stage-1 thrust never exceeds the lift-off weight")

    def _gravity(self, r: Sequence[float]) -> Vec:
        if self._gmode == 2:
            return gravity((r[0], r[1], r[2]), self.mu, self.r_eq, self.j2)
        if self._gmode == 1:
            return gravity((r[0], r[1], r[2]), self.mu, self.r_eq, 0.0)
        return (0.0, 0.0, 0.0)

    # -- public helpers ------------------------------------------------------------------------------
    def timeline(self) -> dict[str, float]:
        """Event times (s since lift-off) as currently scheduled."""
        return {
            "release": self._t_release,
            "stage1_burnout": self.t_bo[0],
            "stage1_separation": self.t_sep[0],
            "stage2_ignition": self.t_ign[1],
            "stage2_burnout": self.t_bo[1],
            "stage2_separation": self.t_sep[1],
            "stage3_ignition": self.t_ign[2],
            "stage3_burnout": self.t_bo[2],
            "stage3_separation": self.t_sep[2],
            "fairing_jettison": self.t_fairing,
            "stage4_ignition": self.t_ign[3],
            "stage4_burnout": self.t_bo[3],
            "end": self.t_end,
        }

    def stage_at(self, t: float) -> int:
        """The stage reported by navigation: 1 until stage-1 separation, 2, 3, then 4 after stage-3 separation."""
        ts = self.t_sep
        return 1 if t < ts[0] else 2 if t < ts[1] else 3 if t < ts[2] else 4

    def mass_at(self, t: float) -> float:
        return self._propulsion(t)[1]

    def thrust_at(self, t: float) -> float:
        return self._propulsion(t)[0]

    def spin_rate_at(self, t: float) -> float:
        ts = min(self.t_spin, self.t_ign[3])
        if t < ts:
            return 0.0
        dur = self.vehicle.spin_up_s
        return self.vehicle.spin_rate * (min(1.0, (t - ts) / dur) if dur > 0 else 1.0)

    def _propulsion(self, t: float) -> tuple[float, float, float]:
        """(thrust N, mass kg, S_ref m^2) at t: the same arithmetic as derivatives()."""
        i = bisect.bisect_right(self._ph_start, t) - 1
        mt, mth, mcum, msl, burn, t_ign, kf, inv_ig, m0, sref, mp = self._ph[i]
        tau = t - t_ign
        if tau <= 0.0:
            thrust, used = 0.0, 0.0
        elif tau >= burn:
            thrust, used = 0.0, mp
        else:
            j = bisect.bisect_right(mt, tau) - 1
            dt = tau - mt[j]
            t0 = mth[j]
            s = msl[j]
            thrust = kf * (t0 + s * dt)
            used = (mcum[j] + dt * (t0 + 0.5 * s * dt)) * inv_ig
        m = m0 - used
        if t >= self.t_fairing:
            m -= self.m_fairing
        return thrust, m, sref

    def _freeze(self) -> None:
        """4th-stage ignition: the thrust direction freezes at the held command plus the misalignment."""
        self.d4_cmd = (self.theta_r, self.psi_r)
        self.d4 = misaligned(self.theta_r, self.psi_r, self.misalignment[0], self.misalignment[1])
        self._d4_eci = from_launch(self.C, self.d4)

    # -- PlantModel ----------------------------------------------------------------------------------
    def initial_state(self) -> list[float]:
        r = self.r_site
        w = self.omega
        return [r[0], r[1], r[2], -w * r[1], w * r[0], 0.0, 0.5 * _PI, 0.0, 0.0, 0.0]

    def derivatives(self, t: float, x: Sequence[float]) -> list[float]:
        return self._eval(t, x, False)[0]

    def _eval(self, t: float, x: Sequence[float], full: bool) -> tuple[Any, ...]:
        rx, ry, rz, vx, vy, vz, th, thd, ps, psd = x
        w = self.omega
        r2 = rx * rx + ry * ry + rz * rz
        r = math.sqrt(r2)
        gm = self._gmode
        if gm == 2:
            k = -self.mu / (r2 * r)
            zr2 = rz * rz / r2
            f = self._j2k / r2
            kxy = k * (1.0 + f * (1.0 - 5.0 * zr2))
            gx, gy, gz = kxy * rx, kxy * ry, k * rz * (1.0 + f * (3.0 - 5.0 * zr2))
        elif gm == 1:
            k = -self.mu / (r2 * r)
            gx, gy, gz = k * rx, k * ry, k * rz
        else:
            gx = gy = gz = 0.0
        # propulsion (inline copy of _propulsion: this is the hot path)
        i = bisect.bisect_right(self._ph_start, t) - 1
        mt, mth, mcum, msl, burn, t_ign, kf, inv_ig, m0, sref, mp = self._ph[i]
        tau = t - t_ign
        if tau <= 0.0:
            thrust, used = 0.0, 0.0
        elif tau >= burn:
            thrust, used = 0.0, mp
        else:
            j = bisect.bisect_right(mt, tau) - 1
            dt = tau - mt[j]
            t0 = mth[j]
            s = msl[j]
            thrust = kf * (t0 + s * dt)
            used = (mcum[j] + dt * (t0 + 0.5 * s * dt)) * inv_ig
        m = m0 - used
        if t >= self.t_fairing:
            m -= self.m_fairing
        dx = dy = dz = 0.0
        if t < self._t_release:  # on the pad, turning with the Earth
            ax, ay, az = -w * vy, w * vx, 0.0
            dxs = [vx, vy, vz, ax, ay, az, 0.0, 0.0, 0.0, 0.0]
            if not full:
                return (dxs,)
            cm = self.C
            dx, dy, dz = cm[0][0], cm[1][0], cm[2][0]
            return (dxs, thrust, m, 0.0, 0.0, (ax - gx, ay - gy, az - gz), (dx, dy, dz), (0.0, 0.0, 0.0))
        # attitude
        if t >= self.t_ign[3]:
            a_th = a_thd = a_ps = a_psd = 0.0
            if thrust > 0.0 or full:
                if self.d4 is None:
                    d4 = from_launch(self.C, misaligned(self.theta_r, self.psi_r, *self.misalignment))
                else:
                    d4 = self._d4_eci
                dx, dy, dz = d4
        else:
            thr = self.theta_r
            if self.t_ign[2] <= t < self.t_bo[2]:
                thr += self.stage3_error
            e = thr - th
            if e > _PI:
                e -= _TWO_PI
            elif e < -_PI:
                e += _TWO_PI
            qc = self._kp * e
            rl = self._rl
            if qc > rl:
                qc = rl
            elif qc < -rl:
                qc = -rl
            a_th = thd
            a_thd = self._kr * (qc - thd)
            e = self.psi_r - ps
            qc = self._kp * e
            if qc > rl:
                qc = rl
            elif qc < -rl:
                qc = -rl
            a_ps = psd
            a_psd = self._kr * (qc - psd)
            if thrust > 0.0 or full:
                cp = math.cos(ps)
                lx, ly, lz = cp * math.sin(th), cp * math.cos(th), math.sin(ps)
                cm = self.C
                dx = cm[0][0] * lx + cm[0][1] * ly + cm[0][2] * lz
                dy = cm[1][0] * lx + cm[1][1] * ly + cm[1][2] * lz
                dz = cm[2][0] * lx + cm[2][1] * ly + cm[2][2] * lz
        # drag
        fx = fy = fz = 0.0
        q = mach = 0.0
        if self._drag:
            h = r - self.r_eq * (1.0 - self.flat * rz * rz / r2)
            if h < _ATM_TOP:
                vrx = vx + w * ry
                vry = vy - w * rx
                vr2 = vrx * vrx + vry * vry + vz * vz
                if vr2 > 0.0:
                    vr = math.sqrt(vr2)
                    rho, a_snd = atmosphere.density_and_sound_speed(h)
                    mach = vr / a_snd
                    ms = self._mach
                    if mach >= ms[-1]:
                        cd = self._cd[-1]
                    else:
                        jm = bisect.bisect_right(ms, mach) - 1
                        cd = self._cd[jm] + self._cd_slope[jm] * (mach - ms[jm])
                    q = 0.5 * rho * vr2
                    kd = -0.5 * rho * vr * cd * self.cd_factor * sref
                    fx, fy, fz = kd * vrx, kd * vry, kd * vz
        fx += thrust * dx
        fy += thrust * dy
        fz += thrust * dz
        im = 1.0 / m
        sx, sy, sz = fx * im, fy * im, fz * im
        dxs = [vx, vy, vz, gx + sx, gy + sy, gz + sz, a_th, a_thd, a_ps, a_psd]
        if not full:
            return (dxs,)
        return (
            dxs,
            thrust,
            m,
            q,
            mach,
            (sx, sy, sz),
            (dx, dy, dz),
            (fx - thrust * dx, fy - thrust * dy, fz - thrust * dz),
        )

    def forces(self, t: float, x: Sequence[float]) -> dict[str, Any]:
        """Everything derivatives() computes at (t, x): thrust (N), mass (kg), dynamic pressure (Pa), Mach,
        sensed (non-gravitational) acceleration (m/s^2, ECI), thrust direction (ECI), drag force (N, ECI)."""
        dxs, thrust, m, q, mach, sensed, d, drag = self._eval(t, x, True)
        return {
            "deriv": dxs,
            "thrust_n": thrust,
            "mass_kg": m,
            "q_pa": q,
            "mach": mach,
            "sensed": sensed,
            "direction": d,
            "drag_n": drag,
        }

    def actuate(self, message: str, values: Sequence[float], t_ns: int) -> None:
        t = t_ns * 1e-9
        if message == "ATT_REF":
            if t >= self.t_ign[3] and self.d4 is None:
                self._freeze()  # the command held at ignition, before this one replaces it
            self.theta_r = float(values[0])
            self.psi_r = float(values[1])
            self.n_att_ref += 1
        elif message == "STAGE_CMD":
            if values[1] > 0.5 and self.t_spin == math.inf:
                if t >= self.t_sep[2]:
                    self.t_spin = t
                else:
                    self.ignored_spin_cmds += 1
            if values[0] > 0.5 and self.stage4_source != "command" and t < self.t_ign[3]:
                if t >= self.t_sep[2]:
                    # The sequencer's timer: ignition ignition_delay after delivery, so that a 1 Hz
                    # guidance can time it to the millisecond.
                    delay = float(values[2]) if len(values) > 2 else 0.0
                    self._set_t4(t + delay, "command")
                    if delay <= 0.0:
                        self._freeze()
                else:
                    self.ignored_ignition_cmds += 1

    def fastest_modes(self) -> list[tuple[complex, str]]:
        """The attitude loop: s^2 + 2 zeta wn s + wn^2 while it tracks, and -2 zeta wn once the rate limit holds
        the commanded rate (the rate loop alone)."""
        wn, zeta = self.acs["natural_frequency_rad_s"], self.acs["damping"]
        keys = f"acs_natural_frequency_rad_s = {wn:g}, acs_damping = {zeta:g}"
        root = cmath.sqrt(complex(zeta * zeta - 1.0))
        return [(complex(-2.0 * zeta * wn), keys), (wn * (-zeta + root), keys), (wn * (-zeta - root), keys)]

    def discrete_update(self, t_ns: int, x: list[float]) -> list[float]:
        t = t_ns * 1e-9
        if t >= self.t_ign[3] and self.d4 is None:
            self._freeze()
        if not self._fairing_detected:
            if t >= self.t_fairing:
                self._fairing_detected = True
            elif ellipsoid_height((x[0], x[1], x[2]), self.r_eq, self.flat) >= self.fairing_altitude:
                self.t_fairing = t
                self._fairing_detected = True
        r = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        if self.coast_apogee_km is None and t >= self.t_ign[3]:
            t4 = self.t_ign[3]
            if self._prev is not None and self._prev[0] < t4 < t:
                tp, rp = self._prev
                r4 = rp + (r - rp) * (t4 - tp) / (t - tp)
            else:
                r4 = r
            self.coast_apogee_km = (r4 - self.r_eq) * 1e-3
        if self.burnout_record is None and t >= self.t_bo[3]:
            self.burnout_record = (t, list(x))
        self._prev = (t, r)
        return x

    def finished(self, t_ns: int, x: Sequence[float]) -> bool:
        return t_ns * 1e-9 >= self.t_end

    # -- outputs -------------------------------------------------------------------------------------
    def _aux(self, t_ns: int, x: Sequence[float]) -> tuple[Any, ...]:
        key = (float(t_ns), *x)
        if key == self._aux_key:
            return self._aux_val
        t = t_ns * 1e-9
        _d, thrust, m, q, mach, sensed, _dir, _drag = self._eval(t, x, True)
        c = self.C
        r_l = to_launch(c, (x[0], x[1], x[2]))
        v_l = to_launch(c, (x[3], x[4], x[5]))
        acc = math.sqrt(sensed[0] * sensed[0] + sensed[1] * sensed[1] + sensed[2] * sensed[2])
        if t >= self.t_ign[3]:
            if self.d4 is not None and self.d4_cmd is not None:
                nav_att = self.d4_cmd
                true_att = euler(self.d4)
            else:
                nav_att = (self.theta_r, self.psi_r)
                true_att = euler(misaligned(self.theta_r, self.psi_r, *self.misalignment))
        else:
            nav_att = true_att = (x[6], x[8])
        val = (t, thrust, m, q, mach, acc, r_l, v_l, nav_att, true_att, self.stage_at(t), self.spin_rate_at(t))
        self._aux_key, self._aux_val = key, val
        return val

    def sensors(self, message: str, t_ns: int, x: Sequence[float]) -> tuple[float, ...]:
        t, _T, _m, _q, _mach, acc, r_l, v_l, att, _true, stage, spin = self._aux(t_ns, x)
        ch = self.channels
        if message == "NAV_POS_XY":
            return (ch[0].measure(r_l[0]), ch[1].measure(r_l[1]))
        if message == "NAV_POS_Z":
            return (ch[2].measure(r_l[2]), float(stage), max(0.0, ch[6].measure(acc)))
        if message == "NAV_VEL_XY":
            return (ch[3].measure(v_l[0]), ch[4].measure(v_l[1]))
        if message == "NAV_VEL_Z":
            return (ch[5].measure(v_l[2]), max(0.0, t))
        if message == "NAV_ATT":
            return (ch[7].measure(att[0]), ch[8].measure(att[1]), ch[9].measure(spin))
        raise ValueError(f"launch_vehicle: {message} is not one of its sensor messages")

    def truth(self, t_ns: int, x: Sequence[float]) -> list[float]:
        _t, thrust, m, q, mach, acc, r_l, v_l, _nav, att, stage, spin = self._aux(t_ns, x)
        r = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        v = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5])
        rv = x[0] * x[3] + x[1] * x[4] + x[2] * x[5]
        fpa = math.degrees(math.asin(max(-1.0, min(1.0, rv / (r * v))))) if v > 0 else 0.0
        return [
            x[0],
            x[1],
            x[2],
            x[3],
            x[4],
            x[5],
            float(stage),
            m,
            (r - self.r_eq) * 1e-3,
            v,
            fpa,
            math.degrees(att[0]),
            math.degrees(att[1]),
            math.degrees(self.theta_r),
            math.degrees(self.psi_r),
            thrust,
            q,
            mach,
            acc,
            r_l[0],
            r_l[1],
            r_l[2],
            v_l[0],
            v_l[1],
            v_l[2],
            spin,
        ]

    def results(self, t_ns: int, x: Sequence[float]) -> dict[str, object]:
        if self.burnout_record is not None:
            t_el, xs = self.burnout_record
            at = "stage4_burnout"
        else:
            t_el, xs = t_ns * 1e-9, list(x)
            at = "end"
        el = orbit_elements((xs[0], xs[1], xs[2]), (xs[3], xs[4], xs[5]), self.mu)
        re_km = self.r_eq * 1e-3
        bound = el.e < 1.0
        return {
            "elements_at": at,
            "t_elements_s": t_el,
            "a_km": el.a * 1e-3,
            "e": el.e,
            "i_deg": math.degrees(el.i),
            "apogee_km": el.r_apogee * 1e-3 - re_km if bound else None,
            "perigee_km": el.r_perigee * 1e-3 - re_km,
            "raan_deg": math.degrees(el.raan),
            "argp_deg": math.degrees(el.argp),
            "true_anomaly_deg": math.degrees(el.nu),
            "coast_apogee_km": self.coast_apogee_km,
            "t_stage4_ignition_s": self.t_ign[3] if self.coast_apogee_km is not None else None,
            "stage4_ignition": self.stage4_source if self.coast_apogee_km is not None else "none",
            "ignored_ignition_cmds": self.ignored_ignition_cmds,
            "ignored_spin_cmds": self.ignored_spin_cmds,
            "t_spin_up_s": min(self.t_spin, self.t_ign[3]) if self.coast_apogee_km is not None else None,
            "liftoff_mass_kg": self.liftoff_mass,
            "launch_azimuth_deg": math.degrees(self.azimuth),
            # what happened by the end of the run; what was still to come is apart, and marked so
            "timeline_s": {k: v for k, v in self.timeline().items() if v <= t_ns * 1e-9 + 1e-9},
            "timeline_scheduled_s": {k: v for k, v in self.timeline().items() if v > t_ns * 1e-9 + 1e-9},
            "dispersions": dict(self.dispersions),
        }
