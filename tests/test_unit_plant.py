"""sim_plant: exact ZOH propagation vs RK4 and analytic solutions, pilot profiles, sensor noise, Plant."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.catalogue import load_catalogue
from bus.wire import FRAME_HEADER, PACKET_HEADER, PKT_FRAMES
from sim_plant.aircraft.pilot import PilotInput, pilot_command
from sim_plant.integrator import integrate, rk4_step
from sim_plant.linear import LinearZoh
from sim_plant.process import Plant
from sim_plant.sensors import GaussianNoise, SensorChannel
from tools.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
NOTE = json.loads((REPO / "sim_plant" / "aircraft" / "lateral_note.json").read_text())
Matrix = tuple[tuple[float, ...], ...]


def _matrix(rows: list[list[float]]) -> Matrix:
    return tuple(tuple(float(v) for v in r) for r in rows)


A = _matrix(NOTE["A"])
B = _matrix(NOTE["B"])
M = _matrix(NOTE["M"])
N = _matrix(NOTE["N"])
LATERAL = REPO / "scenarios" / "lateral.toml"
CAT = load_catalogue()
TICK = 10_000_000


Segments = Sequence[tuple[int, tuple[float, float]]]


def deriv(u: Sequence[float]) -> Callable[[float, Sequence[float]], list[float]]:
    def f(_t: float, x: Sequence[float]) -> list[float]:
        return [sum(A[i][j] * x[j] for j in range(4)) + B[i][0] * u[0] + B[i][1] * u[1] for i in range(4)]

    return f


def rk4_piecewise(x: Sequence[float], segments: Segments, step_ns: int) -> list[float]:
    t = 0
    xs = list(x)
    for h, u in segments:
        xs = integrate(deriv(u), t, t + h, xs, step_ns)
        t += h
    return xs


def zoh_piecewise(zoh: LinearZoh, x: Sequence[float], segments: Segments) -> list[float]:
    xs = list(x)
    for h, u in segments:
        xs = zoh.step(xs, u, h)
    return xs


# -- LinearZoh --------------------------------------------------------------------------------------


def test_zoh_matches_fine_rk4_on_the_aircraft() -> None:
    zoh = LinearZoh(A, B)
    x0 = [0.01, 0.02, -0.01, 0.05]
    segs = [(3_000_000, (0.5, 0.0)), (7_000_000, (0.5, -0.3)), (240_000_000, (-1.0, 0.2)), (750_000_000, (0.0, 0.0))]
    ref = rk4_piecewise(x0, segs, 250_000)
    got = zoh_piecewise(zoh, x0, segs)
    assert got == pytest.approx(ref, abs=1e-9, rel=0)
    assert max(abs(v) for v in got) > 1e-3  # the states did move


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(-0.2, 0.2), min_size=4, max_size=4),
    st.lists(
        st.tuples(st.integers(1, 60_000_000), st.tuples(st.floats(-3, 3), st.floats(-3, 3))),
        min_size=1,
        max_size=4,
    ),
)
def test_zoh_matches_rk4_property(x0: list[float], segs: list[tuple[int, tuple[float, float]]]) -> None:
    zoh = LinearZoh(A, B)
    assert zoh_piecewise(zoh, x0, segs) == pytest.approx(rk4_piecewise(x0, segs, 250_000), abs=1e-9, rel=0)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(1e-3, 50.0),
    st.integers(1, 2_000_000_000),
    st.floats(-10, 10),
    st.floats(-10, 10),
)
def test_zoh_scalar_analytic(a: float, h_ns: int, x0: float, u: float) -> None:
    """A = [[-a]], B = [[1]]: x(h) = e^{-ah} x0 + (1 - e^{-ah}) / a u."""
    h = h_ns * 1e-9
    expected = math.exp(-a * h) * x0 + (-math.expm1(-a * h)) / a * u
    (got,) = LinearZoh(((-a,),), ((1.0,),)).step([x0], [u], h_ns)
    scale = abs(x0) + abs(u) / a
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-13 * scale)


def test_zoh_integrator_analytic() -> None:
    """A = 0: x(h) = x0 + h B u exactly."""
    (got,) = LinearZoh(((0.0,),), ((2.0,),)).step([1.0], [3.0], 500_000_000)
    assert got == pytest.approx(1.0 + 0.5 * 2.0 * 3.0, rel=1e-15)


@pytest.mark.parametrize("h_ns", [1_000_000, 100_000_000, 1_000_000_000, 7_000_000_000])
def test_zoh_rotation_analytic(h_ns: int) -> None:
    w = 2.0
    zoh = LinearZoh(((0.0, w), (-w, 0.0)), ((0.0,), (1.0,)))
    t = h_ns * 1e-9
    x0 = (0.3, -0.4)
    u = 0.5
    # x1' = w x2, x2' = -w x1 + u: rotation about the fixed point (u / w, 0).
    c, s = math.cos(w * t), math.sin(w * t)
    e1, e2 = x0[0] - u / w, x0[1]
    expected = [u / w + c * e1 + s * e2, -s * e1 + c * e2]
    assert zoh.step(list(x0), [u], h_ns) == pytest.approx(expected, rel=1e-12, abs=1e-13)
    phi, gam = zoh.matrices(h_ns)
    assert np.array(phi) == pytest.approx(np.array([[c, s], [-s, c]]), abs=1e-13)
    assert np.array(gam)[:, 0] == pytest.approx([(1 - c) / w, s / w], abs=1e-13)


def test_zoh_steps_compose() -> None:
    zoh = LinearZoh(A, B)
    x0 = [0.01, -0.02, 0.03, 0.0]
    u = (0.2, -0.1)
    two = zoh.step(zoh.step(x0, u, 4_000_000), u, 6_000_000)
    assert two == pytest.approx(zoh.step(x0, u, 10_000_000), abs=1e-15)


def test_zoh_zero_and_negative_step_is_identity() -> None:
    zoh = LinearZoh(A, B)
    x0 = [1.0, 2.0, 3.0, 4.0]
    assert zoh.step(x0, (1.0, 1.0), 0) == x0
    assert zoh.step(x0, (1.0, 1.0), -5) == x0


def test_zoh_shape_mismatch() -> None:
    with pytest.raises(ValueError, match="do not fit"):
        LinearZoh(((1.0, 0.0), (0.0, 1.0)), ((1.0,), (0.0,), (0.0,)))


def test_rk4_step_exact_for_cubic_polynomial() -> None:
    # x' = 3 t^2 -> x = t^3; RK4 integrates polynomials up to degree 3 in t exactly.
    (x,) = rk4_step(lambda t, _x: [3 * t * t], 1.0, [1.0], 0.5)
    assert x == pytest.approx(1.5**3, rel=1e-15)


def test_integrate_substeps_and_empty_span() -> None:
    f = deriv((0.0, 0.0))
    x0 = [0.1, 0.0, 0.0, 0.0]
    assert integrate(f, 5, 5, x0, 1000) == x0
    assert integrate(f, 5, 3, x0, 1000) == x0
    # One RK4 step per 2.5 ms: same result whatever the sub-step limit's remainder.
    a = integrate(f, 0, 10_000_000, x0, 2_500_000)
    b = x0
    for i in range(4):
        b = rk4_step(f, i * 0.0025, b, 0.0025)
    assert a == pytest.approx(b, abs=1e-15)


# -- pilot profiles -----------------------------------------------------------------------------------


def test_doublet() -> None:
    d = PilotInput("roll", "doublet", start_s=1.0, width_s=0.5, amplitude=0.4)
    assert [d.value(t) for t in (0.0, 0.999, 1.0, 1.25, 1.4999)] == [0.0, 0.0, 0.4, 0.4, 0.4]
    assert [d.value(t) for t in (1.5, 1.75, 1.9999)] == [-0.4, -0.4, -0.4]
    assert [d.value(t) for t in (2.0, 5.0, 1e6)] == [0.0, 0.0, 0.0]


def test_step() -> None:
    s = PilotInput("yaw", "step", start_s=2.0, width_s=0.5, amplitude=-0.3)
    assert [s.value(t) for t in (0.0, 1.999)] == [0.0, 0.0]
    assert [s.value(t) for t in (2.0, 2.6, 100.0)] == [-0.3, -0.3, -0.3]  # a step does not end


def test_pulse() -> None:
    p = PilotInput("roll", "pulse", start_s=0.0, width_s=0.2, amplitude=1.0)
    assert [p.value(t) for t in (0.0, 0.1, 0.1999)] == [1.0, 1.0, 1.0]
    assert [p.value(t) for t in (0.2, 0.3, 10.0)] == [0.0, 0.0, 0.0]
    assert PilotInput("roll", "pulse", 1.0, 0.2, 1.0).value(0.5) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 10), st.floats(0.01, 5), st.floats(-3, 3), st.floats(0, 30))
def test_doublet_integrates_to_zero(start: float, width: float, amp: float, t: float) -> None:
    d = PilotInput("roll", "doublet", start, width, amp)
    v = d.value(t)
    assert v in (0.0, amp, -amp)
    if t < start or t >= start + 2 * width:
        assert v == 0.0
    # Over the whole doublet the positive and negative halves cancel.
    n = 2000
    area = sum(d.value(start + (i + 0.5) * 2 * width / n) for i in range(n)) * 2 * width / n
    assert area == pytest.approx(0.0, abs=1e-9 * max(1.0, abs(amp) * width))


def test_pilot_command_sums_per_axis() -> None:
    profile = (
        PilotInput("roll", "step", 0.0, 1.0, 0.25),
        PilotInput("roll", "pulse", 1.0, 1.0, 0.5),
        PilotInput("yaw", "doublet", 1.0, 1.0, 0.3),
    )
    assert pilot_command(profile, 0.5) == (0.25, 0.0)
    assert pilot_command(profile, 1.5) == (0.75, 0.3)
    assert pilot_command(profile, 2.5) == (0.25, -0.3)
    assert pilot_command((), 1.0) == (0.0, 0.0)


# -- sensors ----------------------------------------------------------------------------------------


def draws(noise: GaussianNoise, n: int) -> list[float]:
    return [noise.next() for _ in range(n)]


def test_same_seed_same_sequence_across_blocks() -> None:
    a = draws(GaussianNoise(np.random.SeedSequence(42), block=7), 30)
    b = draws(GaussianNoise(np.random.SeedSequence(42), block=7), 30)
    assert a == b
    assert len(set(a)) == 30


def test_different_seeds_differ() -> None:
    a = draws(GaussianNoise(np.random.SeedSequence(1)), 20)
    b = draws(GaussianNoise(np.random.SeedSequence(2)), 20)
    assert all(x != y for x, y in zip(a, b, strict=True))
    spawned = np.random.SeedSequence(1).spawn(2)
    c = draws(GaussianNoise(spawned[0]), 20)
    d = draws(GaussianNoise(spawned[1]), 20)
    assert c != d and c != a


def test_noise_is_standard_normal() -> None:
    x = np.array(draws(GaussianNoise(np.random.SeedSequence(7)), 20_000))
    # 5-sigma bounds for the sample mean and variance of 20 000 N(0, 1) draws.
    assert abs(x.mean()) < 5 / math.sqrt(x.size)
    assert abs(x.var() - 1.0) < 5 * math.sqrt(2 / x.size)


def test_sensor_channel() -> None:
    assert SensorChannel(0.0, 0.5, GaussianNoise(np.random.SeedSequence(1))).measure(1.0) == 1.5
    ch = SensorChannel(0.1, -0.2, GaussianNoise(np.random.SeedSequence(3)))
    ref = GaussianNoise(np.random.SeedSequence(3))
    for v in (0.0, 1.0, -2.0):
        assert ch.measure(v) == v - 0.2 + 0.1 * ref.next()


# -- the plant process ---------------------------------------------------------------------------------


def plant(*sets: str) -> Plant:
    return Plant(load_scenario(LATERAL, list(sets)).resolved, CAT)


def decoded(frames: list[tuple[int, int, int, bytes]]) -> list[tuple[str, dict[str, float], int, int]]:
    out = []
    for tq, cid, flags, data in frames:
        m = CAT.lookup(cid, False)
        assert m is not None
        out.append((m.name, m.decode_dict(data), tq, flags))
    return out


def test_sensor_frames_tick_0() -> None:
    pl = plant()
    frames = decoded(pl.sensor_frames(0, 0))
    assert [f[0] for f in frames] == ["SYNC", "PILOT_INPUT", "AIR_RATES", "AIR_DATA"]
    sync = frames[0][1]
    assert sync["tick"] == 0 and sync["n_frames"] == 3 and sync["counter"] == 0
    assert {f[2] for f in frames} == {0}  # all queued at t_k
    assert {f[1]["counter"] for f in frames} == {0}


def test_sensor_frames_counters_and_ticks() -> None:
    pl = plant()
    for k in range(20):
        frames = decoded(pl.sensor_frames(k, k * TICK))
        assert frames[0][0] == "SYNC" and frames[0][1]["tick"] == k and frames[0][1]["n_frames"] == len(frames) - 1
        assert {f[1]["counter"] for f in frames} == {k % 16}
        assert {f[2] for f in frames} == {k * TICK}


def test_sensor_values_without_noise_are_m_x_plus_n_u() -> None:
    pl = plant("aircraft.noise=false", "aircraft.x0=[0.01, 0.02, -0.03, 0.04]")
    pl.models[0].actuate("ACCEL_CMD", (0.5, -0.2), 0)
    x = pl.states[0]
    u = (0.5, -0.2)
    z = [sum(M[i][j] * x[j] for j in range(4)) + N[i][0] * u[0] + N[i][1] * u[1] for i in range(4)]
    frames = {f[0]: f[1] for f in decoded(pl.sensor_frames(150, 150 * TICK))}
    assert frames["AIR_RATES"]["p"] == pytest.approx(z[0], abs=5e-5)
    assert frames["AIR_RATES"]["r"] == pytest.approx(z[1], abs=5e-5)
    assert frames["AIR_DATA"]["a_y"] == pytest.approx(z[2], abs=5e-5)
    assert frames["AIR_DATA"]["beta_dot"] == pytest.approx(z[3], abs=5e-5)
    assert frames["PILOT_INPUT"]["a_roll"] == pytest.approx(0.5, abs=5e-5)  # roll doublet, first half at 1.5 s


def test_same_seed_same_noisy_sensors() -> None:
    a = [plant().sensor_frames(k, k * TICK) for k in range(5)]
    b = [plant().sensor_frames(k, k * TICK) for k in range(5)]
    c = [plant("scenario.seed=2").sensor_frames(k, k * TICK) for k in range(5)]
    assert a == b
    assert a != c


def accel(pl: Plant, t_ns: int, u: tuple[float, float]) -> tuple[int, int, tuple[float, ...]]:
    spec = CAT.message("ACCEL_CMD")
    vals = spec.decode(spec.encode_c((u[0], u[1], 1, 0), 0))
    return (t_ns, spec.frame_id, vals)


def test_advance_applies_changes_at_delivery_time() -> None:
    x0 = [0.01, 0.02, -0.03, 0.04]
    pl = plant("aircraft.noise=false", f"aircraft.x0={x0}")
    zoh = LinearZoh(A, B)
    change = accel(pl, 3_000_000, (0.5, -0.2))
    pl.advance(0, TICK, [change])
    expected = zoh.step(zoh.step(x0, (0.0, 0.0), 3_000_000), change[2][:2], 7_000_000)
    assert pl.states[0] == pytest.approx(expected, abs=1e-15)
    # Not the same as applying it at the start or at the end of the tick.
    early = zoh.step(x0, change[2][:2], TICK)
    late = zoh.step(x0, (0.0, 0.0), TICK)
    assert max(abs(a - b) for a, b in zip(pl.states[0], early, strict=True)) > 1e-6
    assert max(abs(a - b) for a, b in zip(pl.states[0], late, strict=True)) > 1e-6
    assert pl.models[0].u == pytest.approx((0.5, -0.2), abs=5e-5)  # type: ignore[attr-defined]


def test_advance_with_two_changes_and_none() -> None:
    x0 = [0.0, 0.05, 0.0, 0.0]
    pl = plant("aircraft.noise=false", f"aircraft.x0={x0}")
    zoh = LinearZoh(A, B)
    c1 = accel(pl, 2_000_000, (1.0, 0.0))
    c2 = accel(pl, 6_500_000, (0.0, 1.0))
    pl.advance(0, TICK, [c1, c2])
    x = zoh.step(x0, (0.0, 0.0), 2_000_000)
    x = zoh.step(x, c1[2][:2], 4_500_000)
    x = zoh.step(x, c2[2][:2], 3_500_000)
    assert pl.states[0] == pytest.approx(x, abs=1e-15)
    # The next tick holds the last command throughout.
    pl.advance(TICK, 2 * TICK, [])
    assert pl.states[0] == pytest.approx(zoh.step(x, c2[2][:2], TICK), abs=1e-15)


def test_advance_change_at_tick_start() -> None:
    x0 = [0.01, 0.0, 0.0, 0.0]
    pl = plant("aircraft.noise=false", f"aircraft.x0={x0}")
    c = accel(pl, 0, (0.3, 0.3))
    pl.advance(0, TICK, [c])
    assert pl.states[0] == pytest.approx(LinearZoh(A, B).step(x0, c[2][:2], TICK), abs=1e-15)


def test_rk4_plant_agrees_with_exact_plant() -> None:
    sets = ("aircraft.noise=false", "aircraft.x0=[0.01, 0.02, -0.03, 0.04]")
    exact = plant(*sets)
    rk4 = plant(*sets, "aircraft.integrator='rk4'")
    assert rk4.models[0].linear is None  # type: ignore[attr-defined]
    assert exact.models[0].linear is not None  # type: ignore[attr-defined]
    for k in range(50):
        chg = [accel(exact, k * TICK + 1_350_000, (0.5 * math.sin(k / 5), 0.2))]
        exact.advance(k * TICK, (k + 1) * TICK, chg)
        rk4.advance(k * TICK, (k + 1) * TICK, chg)
    # RK4 at 2.5 ms on eigenvalues below 2 rad/s: local error ~ (2 * 0.0025)^5 / 120, far below 1e-9.
    assert rk4.states[0] == pytest.approx(exact.states[0], abs=1e-9)


def test_decode_actuators() -> None:
    pl = plant()
    acc = CAT.message("ACCEL_CMD")
    done = CAT.message("FRAME_DONE")
    recs = [
        (1_500_000, acc.frame_id, acc.encode_c((0.5, -0.25, 1, 0), 3)),
        (1_635_000, 0x3AB, bytes(8)),  # not an actuator: ignored
        (1_770_000, done.frame_id, done.encode_c((7, 0, 2), 3)),
    ]
    parts = [PACKET_HEADER.pack(PKT_FRAMES, 2, len(recs))]
    for i, (t, cid, data) in enumerate(recs):
        parts.append(FRAME_HEADER.pack(t, 1_000_000, i + 1, cid, 0, len(data), 2, 0) + data)
    pkt = b"".join(parts)
    changes, is_done = pl.decode_actuators(pkt, 7)
    assert is_done
    assert len(changes) == 1
    t, key, vals = changes[0]
    assert t == 1_500_000 and key == acc.frame_id
    assert vals[:2] == pytest.approx((0.5, -0.25), abs=5e-5)
    assert pl.decode_actuators(pkt, 8)[1] is False
    assert pl.decode_actuators(pkt, None)[1] is False
    assert pl.bad_frames == 0


# -- the fixed step against the models' fastest modes ----------------------------------------------------


@pytest.mark.parametrize("lam", [-1.0, -100.0, complex(-0.7, 0.714), complex(-2.0, 30.0)])
def test_rk4_max_step_is_where_the_amplification_reaches_one(lam: complex) -> None:
    from sim_plant.integrator import rk4_gain, rk4_max_step

    h = rk4_max_step(lam)
    assert rk4_gain(lam * h) < 1.0 <= rk4_gain(lam * h * 1.002)
    if lam.imag == 0:
        assert abs(lam) * h == pytest.approx(2.785, abs=0.003)  # RK4's real-axis stability limit


def test_an_attitude_loop_too_stiff_for_the_rk4_step_is_refused_naming_the_key() -> None:
    from bus.schema import ConfigError

    launch = REPO / "scenarios" / "launch.toml"

    def build(*sets: str) -> Plant:
        r = load_scenario(launch, list(sets)).resolved
        return Plant(r, load_catalogue(r["bus"]["dbc"]))

    # the saturated rate loop, -2 zeta wn = -84 1/s: RK4 damps it up to 2.785/84 = 33 ms, the step is 40 ms
    with pytest.raises(ConfigError, match=r"acs_natural_frequency_rad_s = 60, acs_damping = 0.7: a mode at 84 rad/s"):
        build("launch_vehicle.acs_natural_frequency_rad_s=60")
    with pytest.raises(ConfigError, match=r"needs at most 33\.2 ms\): lower \[plant\] max_step_ms"):
        build("launch_vehicle.acs_natural_frequency_rad_s=60")
    build("launch_vehicle.acs_natural_frequency_rad_s=60", "plant.max_step_ms=20")  # a shorter step flies it
    build("launch_vehicle.acs_natural_frequency_rad_s=49")  # 2 x 0.7 x 49 x 0.04 = 2.74: still damped


# -- run-time fault requests the plant cannot act on --------------------------------------------------------


def _telemetry_events(pl: Plant) -> list[tuple]:
    """The events the plant put in its telemetry since the last call (level, name, text, t_ns)."""
    from bus.telemetry import JSON_BODY, REC_EVENT, RecordReader

    reader = RecordReader()
    reader.feed(bytes(pl._tel.buffer))
    pl._tel.buffer.clear()
    out = []
    for rec in reader:
        if rec[0] == REC_EVENT:
            _kind, t_ns = JSON_BODY.unpack_from(rec)
            body = json.loads(rec[JSON_BODY.size :])
            out.append((body["level"], body["name"], body["text"], t_ns))
    return out


def _request(pl: Plant, fault: dict[str, object], t_ns: int = TICK) -> tuple[dict[str, object] | None, list[tuple]]:
    # the faults' own events, and the plant's on the request (refused, armed), which go to its telemetry: read
    # there, not by replacing the plant's method (the compiled Plant's methods cannot be replaced)
    events: list[tuple] = []
    pl.faults.on_event = lambda *e: events.append(e)
    _telemetry_events(pl)
    answer = pl.control({"op": "inject", "fault": fault}, t_ns)
    return answer, events + _telemetry_events(pl)


@pytest.mark.parametrize(
    ("fault", "says"),
    [
        # a catalogue message this run's plant never sends: armed, it logged injected_stale and nothing changed
        ({"kind": "stale", "message": "ROBOT_JOINTS"}, "this run's plant does not send ROBOT_JOINTS (it sends "),
        ({"kind": "stuck", "message": "SYNC"}, "message = 'SYNC' is the lockstep's time, not a sensor"),
        # a window between two ticks: no instant to act at
        (
            {"kind": "bias", "message": "AIR_RATES", "at_s": 1.0005, "duration_s": 0.0005, "bias": 1.0},
            "holds no instant the fault can act at (the plant ticks every 10 ms; the next is 1.01 s)",
        ),
        ({"kind": "sync_lost", "at_s": 30.0}, "at_s = 30 is at or after the run's end (20 s)"),
    ],
)
def test_a_fault_request_the_plant_cannot_act_on_is_refused_with_a_warning(fault: dict[str, object], says: str) -> None:
    pl = plant()
    answer, events = _request(pl, fault)
    assert answer is not None and answer["ok"] is False and says in str(answer["error"])
    assert [(e[0], e[1]) for e in events] == [(3, "fault_refused")] and says in events[0][2]
    assert not pl.faults.armed


def test_an_identical_fault_request_is_not_armed_twice() -> None:
    pl = plant()
    bias = {"kind": "bias", "message": "AIR_RATES", "at_s": 5.0, "duration_s": 0.1, "bias": 0.5}
    answer, _ = _request(pl, bias)
    assert answer == {"op": "inject", "ok": True, "owner": "plant", "at_s": 5.0}
    answer, events = _request(pl, bias)  # a retried request: the bias would be doubled
    assert answer is not None and answer["ok"] is False and "is already armed" in str(answer["error"])
    assert [e[1] for e in events] == ["fault_refused"] and len(pl.faults.armed) == 1
    assert _request(pl, {**bias, "at_s": 6.0})[0] == {"op": "inject", "ok": True, "owner": "plant", "at_s": 6.0}
    _request(pl, {"kind": "plant_crash", "at_s": 7.0})
    answer, _ = _request(pl, {"kind": "plant_crash", "at_s": 8.0})
    assert answer is not None and "the plant is to crash already, plant_crash at 7 s" in str(answer["error"])


def test_a_plant_crash_is_stamped_in_the_tick_it_happens_in_before_what_it_causes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # lockstep: the crash at tick k comes before tick k's SYNC, so the flight software is still in frame k - 1
    # and stamps its plant_lost there; the cause must not come after it on the timeline
    import sim_plant.process as process

    class Exited(Exception):
        pass

    def exit_(status: int) -> None:
        raise Exited(status)

    monkeypatch.setattr(process.os, "_exit", exit_)
    pl = plant()
    _request(pl, {"kind": "plant_crash", "at_s": 1.5})
    events: list[tuple] = []
    pl.faults.on_event = lambda *e: events.append(e)
    for k in range(150):
        pl.begin_tick(k)
    with pytest.raises(Exited, match="70"):
        pl.begin_tick(150)
    ((_level, name, text, t_ns),) = events
    assert name == "injected_plant_crash" and t_ns == 149 * TICK
    assert "the plant dies after its tick at 1.49 s, before the next" in text


def test_the_plant_leaves_another_node_s_faulty_request_to_its_owner() -> None:
    # the hub passes the first answer to the requester: a refusal of the flight software's fault by the plant,
    # in the plant's words and its log, would stand in for the executive's
    pl = plant()
    answer, events = _request(pl, {"kind": "overrun", "task": "lateral_law", "extra_us": -5})
    assert answer is None and events == []
