"""``fswemu design launch``: design the nominal ascent and write the guidance's mission file.

The onboard mission data (flight_sw/apps/guidance/vls_mission.toml) holds what the flight computer
knows before lift-off: the target, the nominal open-loop attitude program, the nominal 3rd-stage
motor table for the PSG predictor, the 4th-stage pointing and timing, and the 4th stage's delta-V
as the PSG equation needs it. All of it follows from the vehicle data (sim_plant/launch_vehicle/
vls.toml) and one nominal trajectory, which this tool designs by shooting: it flies the scenario
with the real flight software and plant (in process, guidance mode "none", no dispersions) and
adjusts three program parameters until the orbit after the 4th stage is the target:

    unknowns  pitch_rate   the pitch-over rate from the vertical rise to the hold (t = 5 s to 30 s;
                           the attitude reached is held through stage 2 and the coast): how lofted
                           the ascent is, where the vehicle's energy reserve is burnt
              omega3       the 3rd-stage pitch rate (the burnout flight-path angle)
              azimuth      the program plane turned about the vertical (the site's eastward speed
                           leaves the orbit out of the launch plane: this brings i to the target)
    targets   apogee and perigee altitude = target altitude, inclination = target

Per trial the 4th stage's pointing (the local horizontal at the coast apogee) and ignition time
(half its delta-V before the apogee) come from a short flight to stage-3 separation with the same
program. Newton's method with a finite-difference Jacobian; each flight is ~2 s.

What is our design, not the note's: the program's shape (vertical rise, constant-rate pitch-over to
a hold, constant 3rd-stage rate), the 4th stage fired centred on the apogee, and the effective
delta-V (circular speed at the target minus the nominal coast apogee speed) for the PSG equation.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bus.catalogue import load_catalogue
from bus.schema import ConfigError
from sim_plant.launch_vehicle.model import LaunchVehicle
from sim_plant.process import Plant
from tools.inproc import run_inprocess
from tools.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = REPO / "scenarios" / "launch.toml"
DEFAULT_MISSION = REPO / "flight_sw" / "apps" / "guidance" / "vls_mission.toml"
G0 = 9.80665


class DesignError(RuntimeError):
    pass


@dataclass(frozen=True)
class Program:
    """The nominal open-loop program and the 4th-stage settings derived from its coast.

    The pitch-over starts and ends on whole seconds (minor frames of attitude_ref): its *rate* is the
    continuous unknown (an end time would be quantised to the 40 ms sample interval).
    """

    pitch_rate_deg_s: float
    omega3_deg_s: float
    azimuth_deg: float
    t_vertical_s: float = 5.0
    t_hold_s: float = 30.0
    stage4_theta_deg: float = 0.0
    stage4_psi_deg: float = 0.0
    t_ignite4_s: float = 625.0
    dv4_mps: float = 2800.0
    aim_altitude_km: float = 750.0
    ignition_trim_s: float = 0.0  # the 4th stage fires this much later than centred on the Kepler apogee

    @property
    def x(self) -> np.ndarray:
        return np.array([self.pitch_rate_deg_s, self.omega3_deg_s, self.azimuth_deg, self.ignition_trim_s])

    def with_x(self, x: np.ndarray) -> Program:
        return replace(
            self,
            pitch_rate_deg_s=float(x[0]),
            omega3_deg_s=float(x[1]),
            azimuth_deg=float(x[2]),
            ignition_trim_s=float(x[3]),
        )

    @property
    def alpha_hold_deg(self) -> float:
        return 90.0 - self.pitch_rate_deg_s * (self.t_hold_s - self.t_vertical_s)

    def rates(self, t_ign3: float, t_bo3: float) -> list[list[float]]:
        return [
            [0.0, 0.0],
            [self.t_vertical_s, -self.pitch_rate_deg_s],
            [self.t_hold_s, 0.0],
            [t_ign3, self.omega3_deg_s],
            [t_bo3, 0.0],
        ]


@dataclass(frozen=True)
class Facts:
    """What the vehicle data fixes (nominal vehicle, no dispersions)."""

    mu: float
    r_earth: float
    target_km: float
    inclination_deg: float
    site_lat_deg: float  # geocentric
    azimuth_deg: float  # the launch frame's (inertial) azimuth
    t_ign3: float
    t_bo3: float
    t_sep2: float
    t_sep3: float
    stage3_t: tuple[float, ...]
    stage3_thrust: tuple[float, ...]
    stage3_isp: float
    stage3_mass_kg: float
    stage4_half_dv_s: float  # from ignition to half the 4th stage's ideal delta-V
    stage4_ideal_dv: float
    acs_lag_s: float  # the thrust axis's steady lag behind a ramped reference


def vehicle_facts(model: LaunchVehicle, attitude_sample_s: float) -> Facts:
    v = model.vehicle
    tl = model.timeline()
    s3 = v.stages[2].motor
    s4 = v.stages[3].motor
    m0 = model._m0[3] - model.m_fairing  # the fairing is gone by then
    isp_g0 = s4.isp_s * s4.g0
    ideal = isp_g0 * math.log(m0 / (m0 - s4.propellant_kg))
    lo, hi = 0.0, s4.burn_s
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if isp_g0 * math.log(m0 / (m0 - s4.impulse_until(mid) / isp_g0)) < 0.5 * ideal:
            lo = mid
        else:
            hi = mid
    t_ign3 = tl["stage3_ignition"]
    return Facts(
        mu=model.mu,
        r_earth=model.r_eq,
        target_km=v.target_altitude_km,
        inclination_deg=math.degrees(v.inclination),
        site_lat_deg=math.degrees(model.site_geocentric_latitude),
        azimuth_deg=math.degrees(model.azimuth),
        t_ign3=t_ign3,
        t_bo3=tl["stage3_burnout"],
        t_sep2=tl["stage2_separation"],
        t_sep3=tl["stage3_separation"],
        stage3_t=s3.t,
        stage3_thrust=s3.thrust,
        stage3_isp=s3.isp_s,
        stage3_mass_kg=model.mass_at(t_ign3 + 1e-9),
        stage4_half_dv_s=0.5 * (lo + hi),
        stage4_ideal_dv=ideal,
        # Second-order loop (sim_plant/launch_vehicle/model.py): a ramp is followed 2 zeta/omega_n
        # late; the 25 Hz zero-order hold of the reference adds half a sample.
        acs_lag_s=2.0 * model.acs["damping"] / model.acs["natural_frequency_rad_s"] + 0.5 * attitude_sample_s,
    )


# -- the mission file ------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def mission_text(f: Facts, p: Program, *, header: str = "", settings: dict[str, dict[str, Any]] | None = None) -> str:
    """The mission file for program ``p``; ``settings`` override the PSG/PA/sequencing defaults."""
    sections: dict[str, dict[str, Any]] = {
        "mission": {
            "description": "VLS-class launcher to a circular orbit (designed by fswemu design launch)",
            "mu": f.mu,
            "r_earth_m": f.r_earth,
            "target_altitude_km": f.target_km,
            "min_altitude_km": 300.0,
            "inclination_deg": f.inclination_deg,
            "site_geocentric_latitude_deg": round(f.site_lat_deg, 9),
            "launch_azimuth_deg": round(f.azimuth_deg, 9),
            "aim_altitude_km": round(p.aim_altitude_km, 4),
            "dv4_mps": round(p.dv4_mps, 4),
        },
        "stage3": {
            "source": "sim_plant/launch_vehicle/vls.toml stage 3, nominal (the predictor's motor model)",
            "t_s": [round(x, 6) for x in f.stage3_t],
            "thrust_n": [round(x, 3) for x in f.stage3_thrust],
            "isp_s": f.stage3_isp,
            "mass_ignition_kg": round(f.stage3_mass_kg, 3),
            "coast_before_ignition_s": round(f.t_ign3 - f.t_sep2, 6),
        },
        "program": {
            "source": "nominal trajectory designed by fswemu design launch (guidance mode none, no dispersions)",
            "alpha3_0_deg": 90.0,
            "rates": p.rates(f.t_ign3, f.t_bo3),
            "plane_azimuth_deg": round(p.azimuth_deg, 6),
            "stage4_theta_deg": round(p.stage4_theta_deg, 6),
            "stage4_psi_deg": round(p.stage4_psi_deg, 6),
            "t_spin_up_s": round(p.t_ignite4_s - 8.0, 3),
            "t_ignite4_s": round(p.t_ignite4_s, 3),
            "omega3_nominal_deg_s": p.omega3_deg_s,
            "t_ignite3_s": f.t_ign3,
        },
        "psg": {
            "start_after_ignition_s": 2.0,
            "stop_before_burnout_s": 4.0,
            "period_s": 1.0,
            "max_predictions": 8,
            "tolerance": 1e-7,
            "predictor_step_s": 1.0,
            "predictions_per_slice": 2,
            "omega_limit_deg_s": 3.0,
            "acs_lag_s": round(f.acs_lag_s, 6),
            "excess_energy": "round",
            "max_altitude_km": 1000.0,
        },
        "pa": {"after_stage2_separation_s": 2.0, "max_predictions": 8, "tolerance": 1e-7},
        "sequencing": {
            "spin_up_lead_s": 8.0,
            "ignition_lead_s": round(f.stage4_half_dv_s - p.ignition_trim_s, 4),
            "ignition_threshold_mps2": 2.0,
        },
    }
    for sec, vals in (settings or {}).items():
        sections[sec].update(vals)
    lines = [header.rstrip()] if header else []
    for name, vals in sections.items():
        lines.append(f"\n[{name}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in vals.items())
    return "\n".join(lines).lstrip("\n") + "\n"


# -- flights ---------------------------------------------------------------------------------------


@dataclass
class Flight:
    orbit: dict[str, Any]
    coast_rv_l: tuple[tuple[float, float, float], tuple[float, float, float]] | None  # after stage-3 separation
    guidance: dict[str, Any]
    wall_s: float
    stage3_mass_kg: float | None = None  # at ignition, as flown (the fairing may or may not be gone)


def fly(
    scenario: Path,
    mission: Path,
    mode: str,
    *,
    until_s: float | None = None,
    sets: tuple[str, ...] = (),
) -> Flight:
    """One in-process flight of ``scenario`` with ``mission`` and guidance ``mode``."""
    all_sets = (
        f"guidance.mode={mode!r}",
        f"guidance.mission={str(mission)!r}",
        f"attitude_ref.mission={str(mission)!r}",
        *sets,
    )
    scn = load_scenario(scenario, all_sets, duration_s=until_s)
    r = scn.resolved
    cat = load_catalogue(
        r["bus"]["dbc"], period_overrides_ms=r["bus"]["periods_ms"], offsets_ms=r["bus"].get("offsets_ms")
    )
    probe: dict[str, Any] = {}

    def on_tick(k: int, plant: Plant) -> None:
        if "rv" in probe:
            return
        m = plant.models[0]
        assert isinstance(m, LaunchVehicle)
        t = (k + 1) * plant.tick_ns * 1e-9
        if t >= m.timeline()["stage3_separation"] + 0.5:
            x = plant.states[0]
            c = m.C
            # ECI -> L: C's columns are L's axes in ECI.
            rl = tuple(sum(c[i][j] * x[i] for i in range(3)) for j in range(3))
            vl = tuple(sum(c[i][j] * x[3 + i] for i in range(3)) for j in range(3))
            probe["rv"] = (rl, vl)
            probe["m3"] = m.mass_at(m.timeline()["stage3_ignition"] + 1e-9)

    t0 = time.perf_counter()
    res = run_inprocess(r, cat, on_tick=on_tick)
    return Flight(
        orbit=dict(res.results.get("launch_vehicle", {})),
        coast_rv_l=probe.get("rv"),
        guidance=dict(res.task_summaries.get("guidance", {})),
        wall_s=time.perf_counter() - t0,
        stage3_mass_kg=probe.get("m3"),
    )


def coast_apogee(rv: Any, mu: float) -> tuple[np.ndarray, float, float]:
    """Keplerian coast from (r, v): (horizontal unit vector at apogee, apogee speed, time to apogee)."""
    from flight_sw.apps.guidance.predictor import coast_to_apogee

    r = np.array(rv[0])
    v = np.array(rv[1])
    h = np.cross(r, v)
    e_vec = ((v @ v - mu / np.linalg.norm(r)) * r - (r @ v) * v) / mu
    apo_dir = -e_vec / np.linalg.norm(e_vec)
    along = np.cross(h / np.linalg.norm(h), apo_dir)
    _ra, va, dt = coast_to_apogee(tuple(r), tuple(v), mu)
    return along / np.linalg.norm(along), va, dt


def coast_to_apogee_state(rv: Any, mu: float) -> tuple[float, float, float]:
    from flight_sw.apps.guidance.predictor import coast_to_apogee

    return coast_to_apogee(tuple(rv[0]), tuple(rv[1]), mu)


def derive_stage4(f: Facts, p: Program, rv: Any, t_probe: float) -> Program:
    along, va, dt = coast_apogee(rv, f.mu)
    theta = math.degrees(math.atan2(along[0], along[1]))
    psi = math.degrees(math.asin(max(-1.0, min(1.0, along[2]))))
    # The guidance equations are Keplerian and the 4th stage impulsive; the true coast has J2
    # (~400 s of it) and the burn lasts 68 s. So the equations are calibrated on the nominal
    # trajectory: their R_sat is the Kepler apogee of the nominal coast and their dV the circular
    # speed there minus the Kepler apogee speed. The nominal trajectory then solves them exactly
    # (the nominal omega is a root of f, with zero energy margin), and a dispersed vehicle is steered
    # to the same Kepler apogee, which J2 and the real burn turn into the target orbit as they do
    # for the nominal one.
    ra, va, _ = coast_to_apogee_state(rv, f.mu)
    dv4 = math.sqrt(f.mu / ra) - va
    return replace(
        p,
        aim_altitude_km=(ra - f.r_earth) / 1e3,
        stage4_theta_deg=theta,
        stage4_psi_deg=psi,
        t_ignite4_s=t_probe + dt - f.stage4_half_dv_s + p.ignition_trim_s,
        dv4_mps=dv4,
    )


# -- the design --------------------------------------------------------------------------------------


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def design(
    scenario: Path = DEFAULT_SCENARIO,
    guess: Program | None = None,
    *,
    tol_km: float = 1.0,
    tol_deg: float = 0.002,
    max_iterations: int = 12,
    quiet: bool = False,
) -> tuple[Facts, Program, Flight, list[dict[str, Any]]]:
    # the trial mission files live as long as the iteration, not in /tmp for good
    with tempfile.TemporaryDirectory(prefix="fswemu-design-") as tmp:
        return _design(Path(tmp), scenario, guess, tol_km, tol_deg, max_iterations, quiet)


def _design(
    tmp: Path,
    scenario: Path,
    guess: Program | None,
    tol_km: float,
    tol_deg: float,
    max_iterations: int,
    quiet: bool,
) -> tuple[Facts, Program, Flight, list[dict[str, Any]]]:
    scn = load_scenario(scenario, ("guidance.mode='none'",))
    r = scn.resolved
    cat = load_catalogue(
        r["bus"]["dbc"], period_overrides_ms=r["bus"]["periods_ms"], offsets_ms=r["bus"].get("offsets_ms")
    )
    plant = Plant(r, cat)
    model = plant.models[0]
    if not isinstance(model, LaunchVehicle):
        raise ConfigError(f"{scenario}: the plant's first model is {model.name}, not launch_vehicle")
    f = vehicle_facts(model, plant.tick_ns * 1e-9)
    # The default start is the last design (docs/launch.md): after a change of the vehicle data the
    # iteration starts near the old program.
    p = guess or Program(pitch_rate_deg_s=1.83818, omega3_deg_s=-0.65906, azimuth_deg=2.2317, ignition_trim_s=0.353)
    t_probe = f.t_sep3 + 0.5
    history: list[dict[str, Any]] = []
    n_flights = 0

    def evaluate(q: Program) -> tuple[np.ndarray, Program, Flight]:
        nonlocal n_flights, f
        path = tmp / f"trial{n_flights}.toml"
        path.write_text(mission_text(f, q))
        short = fly(scenario, path, "none", until_s=t_probe + 0.5)
        n_flights += 1
        if short.coast_rv_l is None:
            raise DesignError("the short flight did not reach stage-3 separation")
        if short.stage3_mass_kg is not None:
            f = replace(f, stage3_mass_kg=short.stage3_mass_kg)
        q = derive_stage4(f, q, short.coast_rv_l, math.ceil(t_probe / 0.04 - 1e-9) * 0.04)
        path.write_text(mission_text(f, q))
        full = fly(scenario, path, "none")
        n_flights += 1
        o = full.orbit
        if o.get("apogee_km") is None or o.get("perigee_km") is None:
            raise DesignError(f"trial {q} does not reach a closed orbit: {o}")
        res = np.array([o["apogee_km"] - f.target_km, o["perigee_km"] - f.target_km, o["i_deg"] - f.inclination_deg])
        return res, q, full

    steps = np.array([0.002, 0.002, 0.05, 0.5])
    limits = np.array([0.2, 0.1, 2.0, 5.0])
    weights = np.array([1.0, 1.0, 100.0])  # 0.01 deg of inclination weighs like 1 km of apsis
    t0 = time.perf_counter()
    res, p, flight = evaluate(p)
    for it in range(max_iterations):
        o = flight.orbit
        history.append({"iteration": it, "program": p, "orbit": o, "residual": res.tolist()})
        if not quiet:
            _say(
                f"  iteration {it}: pitch-over {p.pitch_rate_deg_s:.5f} deg/s (hold {p.alpha_hold_deg:.3f} deg), "
                f"omega3 {p.omega3_deg_s:.5f} deg/s, "
                f"azimuth {p.azimuth_deg:.4f} deg, ignition trim {p.ignition_trim_s:+.3f} s "
                f"-> {o['apogee_km']:.2f} x {o['perigee_km']:.2f} km, "
                f"i {o['i_deg']:.4f} deg ({time.perf_counter() - t0:.0f} s, {n_flights} flights)"
            )
        if abs(res[0]) < tol_km and abs(res[1]) < tol_km and abs(res[2]) < tol_deg:
            return f, p, flight, history
        # Four unknowns, three targets: the minimum-norm Newton step in units of the difference steps.
        # The 4th stage's timing is the knob for the eccentricity the three program parameters cannot
        # reach (the burn centred on a Kepler apogee that J2 moves).
        x = p.x
        jac = np.zeros((3, len(x)))
        for j in range(len(x)):
            xj = x.copy()
            xj[j] += steps[j]
            rj, _, _ = evaluate(p.with_x(xj))
            jac[:, j] = (rj - res) / steps[j]
        dz, *_ = np.linalg.lstsq(jac * steps, -res, rcond=None)
        dx = dz * steps
        # Stay where the linearisation holds, and only take a step that reduces the miss (backtracking):
        # the full Newton step overshoots along the valley where apogee and perigee trade against
        # each other.
        dx *= min(1.0, *(lim / max(abs(d), 1e-12) for lim, d in zip(limits, dx, strict=True)))
        cost = float(np.linalg.norm(weights * res))
        for _halving in range(4):
            trial = p.with_x(x + dx)
            res_n, p_n, flight_n = evaluate(trial)
            if float(np.linalg.norm(weights * res_n)) < cost:
                break
            dx *= 0.5
        else:
            raise DesignError(
                f"no step reduces the miss at iteration {it} (apogee {res[0]:+.2f} km, perigee {res[1]:+.2f} km, "
                f"i {res[2]:+.4f} deg): the best reachable orbit; the vehicle may lack the energy for the target"
            )
        res, p, flight = res_n, p_n, flight_n
    raise DesignError(
        f"no convergence in {max_iterations} iterations (last residuals: apogee {history[-1]['residual'][0]:+.2f} km, "
        f"perigee {history[-1]['residual'][1]:+.2f} km, i {history[-1]['residual'][2]:+.4f} deg): the vehicle may "
        "lack the energy for the target"
    )


def _check_writable(out: Path) -> None:
    """Said before a design of minutes: the mission file can be written there."""
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise ConfigError(f"--out {out}: is a directory")
    if not parent.is_dir():
        raise ConfigError(f"--out {out}: no such directory {parent}")
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise ConfigError(f"--out {out}: not writable")


def mission_differences(a: Path, b: Path) -> list[str]:
    """The values of mission file ``b`` that differ from ``a``'s (``section.key: a -> b``)."""
    import tomllib

    def flat(t: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in t.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    fa, fb = flat(tomllib.loads(a.read_text())), flat(tomllib.loads(b.read_text()))
    return [f"{k}: {fa.get(k)!r} -> {fb.get(k)!r}" for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]


def main_design_launch(scenario: Path | None, out: Path | None, *, verify: bool, quiet: bool) -> int:
    """Design, write the mission file (``out``, else the tracked one), and with ``verify`` fly it with PA and
    PA+PSG. ``verify`` without ``out`` writes nothing: it flies the new design from a temporary file and says how
    it differs from the tracked mission file, which the tests and the documented campaigns are measured with."""
    scenario = scenario or DEFAULT_SCENARIO
    try:
        if out is not None:
            _check_writable(out)
        with tempfile.TemporaryDirectory(prefix="fswemu-design-") as tmp:
            target = out if out is not None or not verify else Path(tmp) / "vls_mission.toml"
            return _design_and_write(scenario, target, verify=verify, quiet=quiet, dry=out is None and verify)
    except ConfigError as exc:
        print(f"fswemu design launch: {exc}", file=sys.stderr)
        return 2


def _design_and_write(scenario: Path, out: Path | None, *, verify: bool, quiet: bool, dry: bool) -> int:
    out = out or DEFAULT_MISSION
    try:
        f, p, flight, history = design(scenario, quiet=quiet)
    except DesignError as exc:
        print(f"fswemu design launch: {exc}", file=sys.stderr)
        return 1
    o = flight.orbit
    header = (
        "# Onboard mission data of the VLS guidance (flight_sw/apps/guidance), generated by\n"
        "#   fswemu design launch\n"
        f"# from {scenario.name} and the vehicle data. Nominal open-loop flight (guidance mode none): "
        f"{o['apogee_km']:.2f} x {o['perigee_km']:.2f} km, i = {o['i_deg']:.4f} deg.\n"
        "# Regenerate after changing sim_plant/launch_vehicle/vls.toml; see docs/launch.md."
    )
    out.write_text(mission_text(f, p, header=header))
    if dry:
        diffs = mission_differences(DEFAULT_MISSION, out)
        print(
            f"not written (--verify without --out): {DEFAULT_MISSION.relative_to(REPO)} "
            + ("is what this design writes" if not diffs else f"differs from this design in {len(diffs)} values:")
        )
        for d in diffs:
            print(f"  {d}")
    else:
        print(f"wrote {out}")
    print(
        f"nominal open loop: apogee {o['apogee_km']:.3f} km, perigee {o['perigee_km']:.3f} km, i {o['i_deg']:.4f} deg "
        f"({len(history)} iterations)"
    )
    print(
        f"program: vertical {p.t_vertical_s:g} s, pitch-over {p.pitch_rate_deg_s:.5f} deg/s to {p.alpha_hold_deg:.4f} "
        f"deg at {p.t_hold_s:g} s, stage 3 at {p.omega3_deg_s:.5f} deg/s, plane azimuth {p.azimuth_deg:+.4f} deg"
    )
    print(
        f"4th stage: theta {p.stage4_theta_deg:.4f} deg, psi {p.stage4_psi_deg:.4f} deg, "
        f"ignition {p.t_ignite4_s:.2f} s, "
        f"guidance aim (Kepler apogee) {p.aim_altitude_km:.3f} km, effective delta-V {p.dv4_mps:.2f} m/s "
        f"(ideal {f.stage4_ideal_dv:.2f})"
    )
    if verify:
        for mode in ("pa", "pa+psg"):
            fl = fly(scenario, out, mode)
            ob = fl.orbit
            g = fl.guidance
            print(
                f"nominal {mode:7s}: apogee {ob['apogee_km']:.3f} km, perigee {ob['perigee_km']:.3f} km, "
                f"i {ob['i_deg']:.4f} deg, coast apogee {ob['coast_apogee_km']:.3f} km; PSG solves "
                f"{g.get('psg_solves')}, converged {g.get('psg_converged')}, max iterations {g.get('max_iterations')}"
            )
    return 0
