"""Launch-vehicle plant model: staging, bookkeeping, ACS, open-loop flight, 4th stage, dispersions, outputs."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bus.catalogue import load_catalogue
from bus.schema import ConfigError, validate_section
from sim_plant.integrator import integrate, rk4_step
from sim_plant.launch_vehicle.earth import direction, from_launch, gravity
from sim_plant.launch_vehicle.flight import Flight, fly, pitch_program
from sim_plant.launch_vehicle.model import SECTION, LaunchVehicle
from sim_plant.launch_vehicle.orbit import orbit_elements, state_from_elements

TICK = 40_000_000
PROGRAM = pitch_program(10.0, 1.0, 30.0)  # the brief's open-loop test program


def make(**kw: Any) -> LaunchVehicle:
    return LaunchVehicle(validate_section(kw, SECTION, "[launch_vehicle]"), Path("."), np.random.SeedSequence(7))


def truth_dict(m: LaunchVehicle, t_ns: int, x: list[float]) -> dict[str, Any]:
    vals = m.truth(t_ns, x)
    out: dict[str, Any] = {}
    i = 0
    for name, n in m.truth_fields:
        out[name] = vals[i] if n == 1 else vals[i : i + n]
        i += n
    assert i == len(vals)
    return out


def speed(x: list[float]) -> float:
    return math.sqrt(x[3] ** 2 + x[4] ** 2 + x[5] ** 2)


@pytest.fixture(scope="module")
def stage3_burnout() -> tuple[LaunchVehicle, Flight]:
    m = make()
    return m, fly(m, m.t_bo[2], reference=PROGRAM)


# -- staging and bookkeeping ---------------------------------------------------------------------------


def test_staging_timeline_is_fixed_by_the_thrust_tables() -> None:
    m = make()
    tl = m.timeline()
    want = {
        "stage1_burnout": 59.0,
        "stage1_separation": 60.0,
        "stage2_ignition": 60.0,
        "stage2_burnout": 119.0,
        "stage2_separation": 120.0,
        "stage3_ignition": 135.0,
        "stage3_burnout": 191.0,
        "stage3_separation": 192.0,
        "stage4_ignition": 700.0,  # never commanded: the sequencer's backup timer
        "stage4_burnout": 768.0,
        "end": 773.0,
    }
    for k, v in want.items():
        assert tl[k] == pytest.approx(v, abs=1e-12), k
    assert 0.0 < tl["release"] < 0.3  # thrust exceeds the weight a fraction of a second after ignition
    assert [m.stage_at(t) for t in (0.0, 59.99, 60.0, 119.99, 120.0, 191.99, 192.0, 700.0)] == [1, 1, 2, 2, 3, 3, 4, 4]
    for t in (59.0, 59.5, 119.0, 119.99, 120.0, 134.99, 191.0, 191.9, 300.0):
        assert m.thrust_at(t) == 0.0, t
    for t in (0.5, 60.1, 135.1, 700.1):
        assert m.thrust_at(t) > 0.0, t


def test_results_timeline_lists_only_what_happened(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    """A run stopped at 50 s (fswemu run --duration 50) did not ignite the 4th stage at 700 s nor end at 773 s."""
    m = make()
    f = fly(m, 50.0, reference=PROGRAM)
    res = m.results(f.t_ns, f.x)
    happened, scheduled = res["timeline_s"], res["timeline_scheduled_s"]
    assert isinstance(happened, dict) and isinstance(scheduled, dict)
    assert set(happened) == {"release"} and all(v <= 50.0 for v in happened.values())
    assert scheduled["stage4_ignition"] == 700.0 and scheduled["end"] == 773.0 and "stage1_burnout" in scheduled
    m3, f3 = stage3_burnout
    done = m3.results(f3.t_ns, f3.x)["timeline_s"]
    assert isinstance(done, dict) and "stage3_burnout" in done and "stage4_ignition" not in done


def test_mass_bookkeeping_per_stage() -> None:
    m = make()
    st = m.vehicle.stages
    eps = 1e-9
    assert m.mass_at(0.0) == pytest.approx(49800.0)
    # propellant exactly used at burnout, inert masses dropped at separation
    assert m.mass_at(59.0) == pytest.approx(49800.0 - st[0].motor.propellant_kg, abs=1e-9)
    assert m.mass_at(60.0 - eps) - m.mass_at(60.0) == pytest.approx(4 * 1450.0, abs=1e-6)
    assert m.mass_at(60.0) - m.mass_at(119.0) == pytest.approx(7100.0, abs=1e-9)
    m_fairing = m.mass_at(m.t_fairing - eps) - m.mass_at(m.t_fairing)
    assert m_fairing == pytest.approx(350.0 + 1000.0 + 200.0)  # not detected here: at stage-3 separation
    assert m.mass_at(120.0 - eps) - m.mass_at(120.0) == pytest.approx(1500.0, abs=1e-6)
    assert m.mass_at(135.0) - m.mass_at(191.0) == pytest.approx(4200.0, abs=1e-9)
    assert m.mass_at(191.5) == pytest.approx(1000.0 + 200.0 + 350.0 + 1110.0 + 140.0)
    assert m.mass_at(192.0) == pytest.approx(1110.0 + 140.0)
    assert m.mass_at(700.0) - m.mass_at(768.0) == pytest.approx(810.0, abs=1e-9)
    assert m.mass_at(770.0) == pytest.approx(440.0)


@pytest.mark.parametrize(("stage", "t0", "factor"), [(0, 0.0, 1.0), (1, 60.0, 1.0), (2, 135.0, 1.0), (0, 0.0, 1.02)])
def test_rocket_equation_in_free_space(stage: int, t0: float, factor: float) -> None:
    """No gravity, no drag, thrust held vertical: delta-V = k Isp g0 ln(m0/mf), with the plant's RK4 at 40 ms."""
    m = make(gravity="none", drag=False, impulse_factor_stage1=factor)
    motor = m.vehicle.stages[stage].motor
    t1 = t0 + motor.burn_s
    x0 = m.initial_state()
    x = integrate(m.derivatives, round(t0 * 1e9), round(t1 * 1e9), x0, TICK)
    dv = math.dist(x[3:6], x0[3:6])
    m0, mf = m.mass_at(t0 + 1e-12), m.mass_at(t1)
    assert m0 - mf == pytest.approx(motor.propellant_kg, rel=1e-12)
    assert dv == pytest.approx(factor * motor.isp_s * m.g0 * math.log(m0 / mf), rel=1e-3)


def test_coast_conserves_energy_without_drag_and_j2() -> None:
    m = make(gravity="central", drag=False)
    r, v = state_from_elements(6378137.0 + 475e3, 0.04, math.radians(25), 1.0, 2.0, 0.3, m.mu)
    x = [*r, *v, 0.5, 0.0, 0.0, 0.0]

    def energy(s: list[float]) -> float:
        return 0.5 * speed(s) ** 2 - m.mu / math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)

    e0 = energy(x)
    t0 = 2_000_000_000_000  # 2000 s: every motor has burnt out
    for k in range(15_000):  # 600 s of 40 ms ticks
        x = integrate(m.derivatives, t0 + k * TICK, t0 + (k + 1) * TICK, x, TICK)
    assert abs(energy(x) / e0 - 1.0) < 1e-9
    assert m.forces(2600.0, x)["thrust_n"] == 0.0


def test_gravity_in_the_model_is_the_j2_function() -> None:
    m = make(drag=False)
    x = [4.0e6, -3.0e6, 4.5e6, 1.0, 2.0, 3.0, 0.5, 0.0, 0.0, 0.0]
    d = m.derivatives(2000.0, x)  # coasting: no thrust
    assert d[3:6] == pytest.approx(gravity((x[0], x[1], x[2]), m.mu, m.r_eq, m.j2), rel=1e-13)
    assert d[0:3] == x[3:6]


# -- attitude control ----------------------------------------------------------------------------------


def _acs_response(m: LaunchVehicle, theta_r: float, t_end: float = 6.0) -> tuple[list[float], list[float]]:
    x = m.initial_state()
    t0 = 1_000_000_000
    m.actuate("ATT_REF", (theta_r, 0.0, 0.0), t0)
    th, rate = [], []
    step = 5_000_000
    for k in range(round(t_end * 1e9 / step)):
        x = integrate(m.derivatives, t0 + k * step, t0 + (k + 1) * step, x, step)
        th.append(x[6])
        rate.append(x[7])
    return th, rate


def test_acs_second_order_overshoot() -> None:
    m = make(gravity="none", drag=False)
    step = math.radians(1.0)
    th, rate = _acs_response(m, 0.5 * math.pi - step)
    overshoot = (0.5 * math.pi - step - min(th)) / step
    zeta = 0.7
    assert overshoot == pytest.approx(math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta)), abs=0.002)  # 4.6 %
    assert th[-1] == pytest.approx(0.5 * math.pi - step, abs=1e-5)
    assert max(abs(r) for r in rate) < math.radians(10.0)  # unsaturated
    # a faster, less damped loop overshoots more
    th2, _ = _acs_response(
        make(gravity="none", drag=False, acs_damping=0.4, acs_natural_frequency_rad_s=8.0), 0.5 * math.pi - step
    )
    assert (0.5 * math.pi - step - min(th2)) / step == pytest.approx(
        math.exp(-0.4 * math.pi / math.sqrt(0.84)), abs=0.003
    )


def test_acs_rate_limit() -> None:
    m = make(gravity="none", drag=False)
    th, rate = _acs_response(m, 0.5 * math.pi - math.radians(40.0), t_end=8.0)
    limit = math.radians(10.0)
    assert max(abs(r) for r in rate) <= limit * (1 + 1e-9)
    assert max(abs(r) for r in rate) > 0.99 * limit
    assert th[-1] == pytest.approx(0.5 * math.pi - math.radians(40.0), abs=1e-4)
    m5 = make(gravity="none", drag=False, acs_rate_limit_deg_s=5.0)
    _, rate5 = _acs_response(m5, 0.5 * math.pi - math.radians(40.0), t_end=2.0)
    assert max(abs(r) for r in rate5) <= math.radians(5.0) * (1 + 1e-9)


def test_vertical_hold_before_the_first_att_ref() -> None:
    m = make()
    f = fly(m, 8.0)
    t = truth_dict(m, f.t_ns, f.x)
    assert t["theta_deg"] == pytest.approx(90.0, abs=1e-12) and t["theta_r_deg"] == 90.0
    v0 = truth_dict(m, 0, m.initial_state())["v_l_mps"]
    dv = [a - b for a, b in zip(t["v_l_mps"], v0, strict=True)]  # the pad's eastward speed stays: L is inertial
    assert dv[0] > 100.0 and abs(dv[1]) < 1e-3 * dv[0] and abs(dv[2]) < 1e-3 * dv[0]


# -- open-loop flight ----------------------------------------------------------------------------------


def test_open_loop_program_reaches_space(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    """Vertical 10 s, pitch at 1 deg/s to 30 deg above the L horizontal, hold: state at stage-3 burnout."""
    m, f = stage3_burnout
    assert f.t_ns == round(191.0e9)
    t = truth_dict(m, f.t_ns, f.x)
    print(
        f"\nstage-3 burnout (t = {f.t_ns * 1e-9:.2f} s): altitude {t['altitude_km']:.2f} km, inertial speed "
        f"{t['speed_mps']:.1f} m/s, flight-path angle {t['flight_path_angle_deg']:.2f} deg, mass "
        f"{t['mass_kg']:.1f} kg, downrange(y_L) {t['r_l_m'][1] / 1e3:.1f} km, fairing at {m.t_fairing:.2f} s"
    )
    assert t["altitude_km"] > 100.0
    assert t["speed_mps"] > 4000.0
    assert t["stage"] == 3.0 and t["mass_kg"] == pytest.approx(2450.0)
    assert 100.0 < m.t_fairing < 191.0  # detected at 110 km, not left to stage-3 separation


def test_integration_step_and_tick_phase() -> None:
    """40 ms RK4 steps against 10 ms: the same stage-3 burnout to < 1 m; delivery phase inside the tick: < 1 m."""
    ref = pitch_program(10.0, 1.0, 30.0)
    a = fly(make(), 191.0, reference=ref)
    b = fly(make(), 191.0, reference=ref, max_step_ns=10_000_000)
    c = fly(make(), 191.0, reference=ref, delivery_offset_ns=13_000_000)
    assert math.dist(a.x[:3], b.x[:3]) < 1.0 and math.dist(a.x[3:6], b.x[3:6]) < 0.01
    assert math.dist(a.x[:3], c.x[:3]) < 1.0 and math.dist(a.x[3:6], c.x[3:6]) < 0.01


# -- 4th stage -----------------------------------------------------------------------------------------


def test_stage4_ignition_freezes_the_commanded_direction(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    mis = (0.01, -0.02)
    m = make(stage4_misalignment_rad=list(mis))
    th4 = math.radians(5.0)

    def ref(t: float) -> tuple[float, float]:
        if t < 191.0:
            return PROGRAM(t)
        return (th4, 0.002) if t < 200.013 else (th4 + 0.3, -0.1)  # commands after ignition are ignored

    t_ign = 200.013
    f = fly(m, 300.0, reference=ref, stage_cmds=[(150.0, 1, 1), (197.0, 0, 1), (t_ign, 1, 0), (250.0, 1, 0)])
    assert m.ignored_ignition_cmds == 1 and m.ignored_spin_cmds == 1  # at 150 s stage 3 is still attached
    assert m.t_ign[3] == pytest.approx(t_ign, abs=1e-9) and m.stage4_source == "command"
    assert m.t_bo[3] == pytest.approx(t_ign + 68.0, abs=1e-9)
    assert f.t_ns * 1e-9 == pytest.approx(273.04, abs=1e-9)  # first tick after burnout + 5 s: finished
    assert m.finished(f.t_ns, f.x)
    assert m.spin_rate_at(197.0) == 0.0 and m.spin_rate_at(200.0) == pytest.approx(15.7)
    d_cmd = from_launch(m.C, direction(th4, 0.002))
    for tt in (200.5, 230.0, 268.0):
        d = m.forces(tt, f.x)["direction"]
        assert math.acos(min(1.0, sum(a * b for a, b in zip(d, d_cmd, strict=True)))) == pytest.approx(
            math.hypot(*mis), rel=1e-6
        )
    t = truth_dict(m, f.t_ns, f.x)
    assert t["theta_r_deg"] == pytest.approx(math.degrees(th4 + 0.3))  # the command moved on, the thrust did not
    nav = m.sensors("NAV_ATT", f.t_ns, f.x)
    assert nav[0] == pytest.approx(th4) and nav[1] == pytest.approx(0.002) and nav[2] == pytest.approx(15.7)
    assert t["theta_deg"] == pytest.approx(math.degrees(th4 + 0.01), abs=0.01)
    res = m.results(f.t_ns, f.x)
    assert res["elements_at"] == "stage4_burnout" and res["t_stage4_ignition_s"] == pytest.approx(t_ign)
    assert res["t_elements_s"] == pytest.approx(268.04, abs=1e-9)
    coast_km = res["coast_apogee_km"]
    assert isinstance(coast_km, float) and 150.0 < coast_km < 400.0
    for k in ("a_km", "e", "i_deg", "apogee_km", "perigee_km", "raan_deg", "dispersions"):
        assert k in res


def test_stage4_commanded_ignition_and_nominal_orbit() -> None:
    """The README reference trajectory (the designed program of fswemu design launch, flown in the launch
    frame's x-y plane): ignition commanded at 604.17 s, before the backup timer (700 s)."""
    m = make()
    th2, w3 = math.radians(44.0455), math.radians(-0.65906)

    def ref(t: float) -> tuple[float, float]:
        if t < 135.0:
            return max(th2, 0.5 * math.pi - max(0.0, t - 5.0) * math.radians(1.83818)), 0.0
        if t < 192.0:
            return th2 + w3 * min(56.0, t - 135.0), 0.0
        return math.radians(-21.2292), 0.0  # the local horizontal at the coast apogee

    t0 = time.perf_counter()
    f = fly(m, 800.0, reference=ref, stage_cmds=[(190.0, 0, 1), (604.17, 1, 0)])
    cpu = time.perf_counter() - t0
    res = m.results(f.t_ns, f.x)
    print(
        f"\nreference flight: {cpu:.2f} s CPU; "
        + ", ".join(f"{k} {res[k]:.4g}" for k in ("a_km", "e", "i_deg", "apogee_km", "perigee_km", "coast_apogee_km"))
    )
    assert res["stage4_ignition"] == "command" and res["t_stage4_ignition_s"] == pytest.approx(604.17, abs=0.04)
    assert m.finished(f.t_ns, f.x) and abs(f.t_ns - 677.17e9) <= 40e6
    perigee, apogee = res["perigee_km"], res["apogee_km"]
    assert isinstance(perigee, float) and isinstance(apogee, float)
    assert 650.0 < perigee < apogee < 800.0
    inc = res["i_deg"]
    assert isinstance(inc, float) and 22.0 < inc < 24.0  # flown in the x_L-y_L plane: Earth rotation lowers i


# -- dispersions ---------------------------------------------------------------------------------------


def test_impulse_factor_raises_stage1_burnout_speed() -> None:
    nominal = fly(make(), 59.0, reference=PROGRAM)
    hot = fly(make(impulse_factor_stage1=1.02), 59.0, reference=PROGRAM)
    assert speed(hot.x) > speed(nominal.x) + 20.0
    m = make(impulse_factor_stage1=1.02, impulse_factor_stage2=0.98)
    n = make()
    assert m.thrust_at(30.0) == pytest.approx(1.02 * n.thrust_at(30.0))
    assert m.thrust_at(90.0) == pytest.approx(0.98 * n.thrust_at(90.0))
    assert m.mass_at(59.0) == pytest.approx(n.mass_at(59.0))  # same propellant, same burn time


def test_cd_factor_scales_drag(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    f = fly(make(), 30.0, reference=PROGRAM)
    d1 = make().forces(30.0, f.x)
    d2 = make(cd_factor=1.1).forces(30.0, f.x)
    assert d1["mach"] > 1.0 and d1["q_pa"] > 50e3
    assert d2["drag_n"] == pytest.approx(tuple(1.1 * c for c in d1["drag_n"]), rel=1e-12)
    drag = math.sqrt(sum(c * c for c in d1["drag_n"]))
    assert drag > 10e3
    assert make(drag=False).forces(30.0, f.x)["drag_n"] == (0.0, 0.0, 0.0)


def test_mass_factor_scales_liftoff_mass_through_inert_masses() -> None:
    m = make(mass_factor=1.005)
    n = make()
    assert m.liftoff_mass == pytest.approx(1.005 * n.liftoff_mass, rel=1e-12)
    assert m.m_payload == n.m_payload
    assert m.mass_at(59.0) - n.mass_at(59.0) == pytest.approx(0.005 * n.liftoff_mass, rel=1e-9)
    assert m.mass_at(700.0) > n.mass_at(700.0)
    assert m.results(0, m.initial_state())["dispersions"]["inert_scale"] == pytest.approx(  # type: ignore[index]
        1.0 + 0.005 * 49800.0 / 9150.0
    )


def test_stage3_attitude_error_only_during_the_stage3_burn() -> None:
    err = math.radians(2.0)
    m = make(stage3_attitude_error_rad=err)
    f = fly(m, 170.0, reference=PROGRAM)
    t = truth_dict(m, f.t_ns, f.x)
    assert t["theta_deg"] == pytest.approx(30.0 + 2.0, abs=1e-3) and t["theta_r_deg"] == pytest.approx(30.0)
    f = fly(m, 200.0, reference=PROGRAM, x0=f.x, t0_ns=f.t_ns)
    assert truth_dict(m, f.t_ns, f.x)["theta_deg"] == pytest.approx(30.0, abs=1e-3)


# -- outputs -------------------------------------------------------------------------------------------


def test_navigation_messages_encode_and_match_truth(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    m, f = stage3_burnout
    cat = load_catalogue()
    t = truth_dict(m, f.t_ns, f.x)
    got: dict[str, float] = {}
    for name in m.sensor_messages:
        spec = cat.message(name)
        vals = m.sensors(name, f.t_ns, f.x)
        dec = spec.decode_dict(spec.encode_c(vals, 0))
        for s, v in zip([s for s in spec.signal_names if s != "counter"], vals, strict=True):
            sig = next(x for x in spec.signals if x.name == s)
            assert dec[s] == pytest.approx(v, abs=sig.scale), (name, s)  # in range, not clamped
            got[s] = v
    assert (got["x"], got["y"], got["z"]) == pytest.approx(tuple(t["r_l_m"]))
    assert (got["vx"], got["vy"], got["vz"]) == pytest.approx(tuple(t["v_l_mps"]))
    assert got["stage"] == 3.0 and got["t_flight"] == pytest.approx(191.0)
    assert got["theta"] == pytest.approx(math.radians(30.0), abs=1e-6)
    assert math.sqrt(got["x"] ** 2 + got["y"] ** 2 + got["z"] ** 2) == pytest.approx(
        math.sqrt(sum(c * c for c in t["r_eci_m"]))
    )
    # during the burn the sensed acceleration is thrust / mass (+ drag)
    x = fly(m, 170.0, reference=PROGRAM).x
    fo = m.forces(170.0, x)
    assert m.sensors("NAV_POS_Z", 170_000_000_000, x)[2] == pytest.approx(fo["thrust_n"] / fo["mass_kg"], rel=1e-6)


def test_navigation_noise_and_bias() -> None:
    kw: dict[str, Any] = {"noise_std": {"x": 5.0, "vy": 0.1}, "bias": {"theta": 0.001}}
    a, b = make(**kw), make(**kw)
    x = a.initial_state()
    xs = [a.sensors("NAV_POS_XY", k * TICK, x)[0] for k in range(400)]
    assert xs == [b.sensors("NAV_POS_XY", k * TICK, x)[0] for k in range(400)]  # seeded
    ideal = make().sensors("NAV_POS_XY", 0, x)[0]
    assert float(np.std(xs)) == pytest.approx(5.0, rel=0.15) and abs(float(np.mean(xs)) - ideal) < 1.5
    assert a.sensors("NAV_ATT", 0, x)[0] == pytest.approx(0.5 * math.pi + 0.001)
    assert a.sensors("NAV_POS_XY", 0, x)[1] == make().sensors("NAV_POS_XY", 0, x)[1]  # y has no noise
    with pytest.raises(ConfigError, match="unknown quantity"):
        make(noise_std={"altitude": 1.0})
    with pytest.raises(ConfigError, match="two angles"):
        make(stage4_misalignment_rad=[0.1])


def test_results_at_end_without_stage4_and_truth_layout() -> None:
    m = make()
    x = m.initial_state()
    assert len(m.truth(0, x)) == sum(n for _f, n in m.truth_fields)
    names = [f for f, _n in m.truth_fields]
    for need in (
        "r_eci_m",
        "v_eci_mps",
        "stage",
        "mass_kg",
        "altitude_km",
        "speed_mps",
        "flight_path_angle_deg",
        "theta_deg",
        "psi_deg",
        "theta_r_deg",
        "psi_r_deg",
        "thrust_n",
        "dynamic_pressure_pa",
        "mach",
    ):
        assert need in names
    t = truth_dict(m, 0, x)
    assert t["speed_mps"] == pytest.approx(7.2921159e-5 * math.hypot(x[0], x[1]))  # at rest on the rotating Earth
    assert t["sensed_accel_mps2"] == pytest.approx(9.78, abs=0.01)  # the pad holds the vehicle up
    res = m.results(0, x)
    assert res["elements_at"] == "end" and res["stage4_ignition"] == "none" and res["coast_apogee_km"] is None
    el = orbit_elements((x[0], x[1], x[2]), (x[3], x[4], x[5]), m.mu)
    assert res["a_km"] == pytest.approx(el.a / 1e3)


def test_cost_of_one_rk4_step(stage3_burnout: tuple[LaunchVehicle, Flight]) -> None:
    m, _f = stage3_burnout
    x = fly(m, 30.0, reference=PROGRAM).x
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        rk4_step(m.derivatives, 30.0, x, 0.04)
    us = (time.perf_counter() - t0) / n * 1e6
    print(f"\none RK4 step in the atmosphere: {us:.1f} us")
    assert us < 150.0  # ~20-25 us on the development machine; loose for loaded CI hosts
