"""Rigid two-link kinematics and dynamics, time-optimal segments (TOPP-RA) and the periodic endpoint path."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from flight_sw.apps.robot.kinematics import (
    forward,
    inverse,
    jacobian,
    joint_command,
    rigid_bias,
    rigid_mass_matrix,
    rigid_torque,
)
from flight_sw.apps.robot.path import (
    PeriodicPath,
    SegmentProfile,
    _max_controllable,
    _path_coefficients,
    peak_torque,
    rectangle,
    time_optimal_segment,
)

L, M = 1.0, 1.0
TAU = (10.0, 3.0)
RECT = rectangle((0.6, 0.75), 0.3, 0.2)  # the elbow stays within 111-133 deg
# one segment of the rectangle, and one where both joints' a_j(s) change sign (zero-inertia points)
SEGMENTS = [(RECT[0], RECT[1]), ((1.0, -0.5), (1.0, 1.2))]


def grid_torque_ratios(
    prof: SegmentProfile, p0: tuple[float, float], p1: tuple[float, float], tau: tuple[float, float]
) -> list[float]:
    """max_j |T_j| / tau_j at each interval's start, through the IK and the rigid inverse dynamics."""
    d = (p1[0] - p0[0], p1[1] - p0[1])
    out = []
    for i, u in enumerate(prof.sdd):
        s, sd = prof.s[i], prof.sd[i]
        (_q1, q2), qd, qdd = joint_command(
            (p0[0] + s * d[0], p0[1] + s * d[1]), (sd * d[0], sd * d[1]), (u * d[0], u * d[1]), L
        )
        t1, t2 = rigid_torque(q2, qd, qdd, M, L)
        out.append(max(abs(t1) / tau[0], abs(t2) / tau[1]))
    return out


# --- kinematics ---------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    r=st.floats(0.01, 2.0), phi=st.floats(-math.pi, math.pi), length=st.floats(0.1, 3.0), elbow=st.sampled_from([1, -1])
)
@example(r=2.0, phi=2.75, length=1.78125, elbow=1)  # |p| = 2L by hypot, an ulp more by sqrt(x^2 + y^2): CI found it
def test_forward_inverse_round_trip(r: float, phi: float, length: float, elbow: int) -> None:
    x, y = r * length * math.cos(phi), r * length * math.sin(phi)
    if math.hypot(x, y) > 2 * length:  # r = 2 can round just outside the reach
        return
    q1, q2 = inverse(x, y, length, elbow)
    assert -math.pi <= q1 <= math.pi and 0 <= elbow * q2 <= math.pi
    xf, yf = forward(q1, q2, length)
    assert abs(xf - x) < 1e-12 and abs(yf - y) < 1e-12


def test_inverse_out_of_reach_names_the_point_and_the_reach() -> None:
    with pytest.raises(ValueError, match=r"\(2\.1, 0\.3\).*2L = 2"):
        inverse(2.1, 0.3, L)
    with pytest.raises(ValueError, match="out of reach"):
        inverse(0.0, 0.0, L)
    with pytest.raises(ValueError, match="elbow"):
        inverse(1.0, 0.0, L, elbow=0)
    assert inverse(2.0, 0.0, L) == (0.0, 0.0)  # the edge itself is reachable, only singular


def test_joint_command_refuses_the_singular_poses() -> None:
    with pytest.raises(ValueError, match="singular"):
        joint_command((0.0, 2.0), (0.1, 0.0), (0.0, 0.0), L)
    with pytest.raises(ValueError, match="singular"):
        joint_command((1e-7, 0.0), (0.1, 0.0), (0.0, 0.0), L)


def test_jacobian_is_the_derivative_of_forward() -> None:
    h = 1e-6
    for q1, q2 in [(0.3, 1.2), (-2.0, -0.7), (2.5, 2.9)]:
        j = jacobian(q1, q2, L)
        for k, (e1, e2) in enumerate([(h, 0.0), (0.0, h)]):
            fp, fm = forward(q1 + e1, q2 + e2, L), forward(q1 - e1, q2 - e2, L)
            assert (fp[0] - fm[0]) / (2 * h) == pytest.approx(j[0][k], abs=1e-9)
            assert (fp[1] - fm[1]) / (2 * h) == pytest.approx(j[1][k], abs=1e-9)


@pytest.mark.parametrize("elbow", [1, -1])
def test_joint_command_against_finite_differences_of_inverse(elbow: int) -> None:
    def p(t: float) -> tuple[float, float]:
        return 0.6 + 0.3 * math.cos(t), 0.75 + 0.2 * math.sin(2 * t)

    def q(t: float) -> np.ndarray:
        return np.array(inverse(*p(t), L, elbow))

    for t in np.linspace(0.0, 2 * math.pi, 13):
        pd = (-0.3 * math.sin(t), 0.4 * math.cos(2 * t))
        pdd = (-0.3 * math.cos(t), -0.8 * math.sin(2 * t))
        qc, qd, qdd = joint_command(p(t), pd, pdd, L, elbow)
        assert np.allclose(qc, q(t), atol=1e-15)
        h1, h2 = 1e-5, 1e-4
        assert np.allclose(qd, (q(t + h1) - q(t - h1)) / (2 * h1), atol=1e-8)
        assert np.allclose(qdd, (q(t + h2) - 2 * q(t) + q(t - h2)) / h2**2, atol=1e-6)


def test_mass_matrix_is_the_kinetic_energy_of_two_uniform_rods() -> None:
    # M = sum over mass elements of J_point^T J_point dm, by Gauss-Legendre along each rod (independent of
    # the closed form: no parallel-axis theorem, no rod inertia formula)
    m, length = 1.7, 0.8
    xg, wg = np.polynomial.legendre.leggauss(6)
    r = 0.5 * length * (xg + 1.0)
    dm = 0.5 * length * wg * m / length
    for q1, q2 in [(0.0, 0.0), (0.4, 2.1), (-1.3, -2.8), (2.0, math.pi)]:
        mm = np.zeros((2, 2))
        for ri, dmi in zip(r, dm, strict=True):
            j1 = np.array([[-ri * math.sin(q1), 0.0], [ri * math.cos(q1), 0.0]])
            s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
            j2 = np.array(
                [[-length * math.sin(q1) - ri * s12, -ri * s12], [length * math.cos(q1) + ri * c12, ri * c12]]
            )
            mm += dmi * (j1.T @ j1 + j2.T @ j2)
        m11, m12, m22 = rigid_mass_matrix(q2, m, length)
        assert np.allclose([[m11, m12], [m12, m22]], mm, rtol=1e-13, atol=1e-14)


def test_bias_is_the_christoffel_form_of_the_mass_matrix() -> None:
    m, length, h = 1.3, 0.9, 1e-6
    for q2, qd1, qd2 in [(0.7, 1.1, -0.4), (2.2, -0.3, 2.0), (-1.0, 0.5, 0.5)]:
        # dM/dq2 by central differences; M does not depend on q1
        dm = [
            (a - b) / (2 * h)
            for a, b in zip(rigid_mass_matrix(q2 + h, m, length), rigid_mass_matrix(q2 - h, m, length), strict=True)
        ]
        d11, d12, d22 = dm
        # c_i = sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k
        c1 = d11 * qd1 * qd2 + d12 * qd2 * qd2
        c2 = -0.5 * (d11 * qd1 * qd1 + 2 * d12 * qd1 * qd2 + d22 * qd2 * qd2) + d12 * qd1 * qd2 + d22 * qd2 * qd2
        assert rigid_bias(q2, qd1, qd2, m, length) == pytest.approx((c1, c2), abs=1e-8)


# --- time-optimal segments ----------------------------------------------------------------------------


@pytest.mark.parametrize(("p0", "p1"), SEGMENTS)
def test_segment_meets_the_torque_bound_and_rests_at_both_ends(
    p0: tuple[float, float], p1: tuple[float, float]
) -> None:
    tau = (7.0, 2.1)
    prof = time_optimal_segment(p0, p1, L, M, tau)
    assert prof.s[0] == 0.0 and prof.s[-1] == 1.0 and prof.t[0] == 0.0
    assert prof.sd[0] == 0.0 and prof.sd[-1] == 0.0 and min(prof.sd[1:-1]) > 0
    ratios = grid_torque_ratios(prof, p0, p1, tau)
    assert max(ratios) <= 1.01
    # bang-bang: a joint is at its bound everywhere except at the switch from the accelerating to the
    # braking arc, where the interval's sdd is set by landing on the braking curve
    assert sum(r >= 0.98 for r in ratios) >= len(ratios) - 3
    assert prof.sample(-1.0) == (0.0, 0.0, 0.0) and prof.sample(prof.duration + 1.0) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize(("p0", "p1"), SEGMENTS)
def test_segment_equals_the_global_lp(p0: tuple[float, float], p1: tuple[float, float]) -> None:
    # The discretised problem as one LP over every (x_i, u_i): maximising sum x_i gives the pointwise
    # largest feasible profile, which is what the reachability passes claim to find.
    n, tau = 100, (7.0, 2.1)
    prof = time_optimal_segment(p0, p1, L, M, tau, n_grid=n)
    d, ds = (p1[0] - p0[0], p1[1] - p0[1]), 1.0 / n
    nv = 2 * n + 1  # x_0..x_n, u_0..u_{n-1}
    a_ub, b_ub, a_eq = [], [], []
    for i in range(n):
        a, b = _path_coefficients(p0, d, i / n, L, M, 1, ds)
        for j in range(2):
            row = np.zeros(nv)
            row[i], row[n + 1 + i] = b[j], a[j]
            a_ub += [row, -row]
            b_ub += [tau[j], tau[j]]
        row = np.zeros(nv)
        row[i + 1], row[i], row[n + 1 + i] = 1.0, -1.0, -2 * ds
        a_eq.append(row)
    bounds = [(0.0, 0.0)] + [(0.0, None)] * (n - 1) + [(0.0, 0.0)] + [(None, None)] * n
    cost = np.concatenate([-np.ones(n + 1), np.zeros(n)])
    res = linprog(
        cost, A_ub=np.array(a_ub), b_ub=b_ub, A_eq=np.array(a_eq), b_eq=np.zeros(n), bounds=bounds, method="highs"
    )
    assert res.status == 0
    x = np.array(prof.sd) ** 2
    assert np.max(np.abs(res.x[: n + 1] - x)) < 1e-9 * x.max()


def test_per_point_lp_against_linprog_including_zero_inertia() -> None:
    rng = random.Random(5)
    for k in range(300):
        a = [rng.uniform(-2, 2), rng.uniform(-2, 2)]
        if k % 3 == 0:
            a[k % 2] = 0.0  # exactly at a zero-inertia point
        b = (rng.uniform(-3, 3), rng.uniform(-3, 3))
        tau = (rng.uniform(0.5, 5), rng.uniform(0.5, 5))
        ds, x_next = 1.0 / rng.choice([10, 100, 400]), rng.choice([0.0, rng.uniform(0, 50)])
        got = _max_controllable((a[0], a[1]), b, tau, ds, x_next)
        # maximise x over (u, x)
        a_ub = [[a[0], b[0]], [-a[0], -b[0]], [a[1], b[1]], [-a[1], -b[1]], [2 * ds, 1.0], [-2 * ds, -1.0]]
        b_ub = [tau[0], tau[0], tau[1], tau[1], x_next, 0.0]
        res = linprog([0.0, -1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None), (0.0, None)], method="highs")
        assert res.status == 0
        assert got == pytest.approx(res.x[1], rel=1e-9, abs=1e-12)


def test_duration_scales_as_one_over_sqrt_of_the_torque_scale() -> None:
    p0, p1 = RECT[1], RECT[2]
    base = time_optimal_segment(p0, p1, L, M, TAU)
    prev = base.duration
    for k in (1.5, 2.0, 4.0, 9.0):
        prof = time_optimal_segment(p0, p1, L, M, (k * TAU[0], k * TAU[1]))
        assert prof.duration < prev
        prev = prof.duration
        assert prof.duration * math.sqrt(k) == pytest.approx(base.duration, rel=1e-6)
        assert np.allclose(np.array(prof.t) * math.sqrt(k), base.t, rtol=1e-6, atol=0)
    # raising one limit alone never makes the segment slower (and on this segment only the shoulder's binds)
    shoulder = time_optimal_segment(p0, p1, L, M, (2 * TAU[0], TAU[1])).duration
    elbow = time_optimal_segment(p0, p1, L, M, (TAU[0], 2 * TAU[1])).duration
    assert shoulder < base.duration and elbow <= base.duration * (1 + 1e-12)


def test_profile_sample_is_exact_on_the_grid() -> None:
    prof = time_optimal_segment(RECT[0], RECT[1], L, M, TAU, n_grid=50)
    for i in range(50):
        s, sd, sdd = prof.sample(prof.t[i])
        assert s == pytest.approx(prof.s[i], abs=1e-15) and sd == pytest.approx(prof.sd[i], abs=1e-12)
        assert sdd == prof.sdd[i]
        # the end of each constant-sdd interval lands on the next grid point
        s_end, sd_end, _ = prof.sample(prof.t[i + 1] - 1e-13)
        assert s_end == pytest.approx(prof.s[i + 1], abs=1e-10) and sd_end == pytest.approx(prof.sd[i + 1], abs=1e-9)


# --- the periodic path --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rect_path() -> PeriodicPath:
    return PeriodicPath(RECT, L, M, TAU, torque_fraction=0.7, dwell_s=0.4, start_s=0.5)


def test_peak_torque_is_the_torque_fraction(rect_path: PeriodicPath) -> None:
    assert peak_torque(rect_path) == pytest.approx(0.7, rel=0.02)


def test_period_and_segment_windows(rect_path: PeriodicPath) -> None:
    n = len(RECT)
    assert rect_path.period_s == pytest.approx(sum(rect_path.durations) + n * 0.4, rel=1e-15)
    w = rect_path.segments(3)
    assert [x.segment for x in w] == list(range(n)) * 3
    assert w[0].t_start == 0.5
    for a, b in itertools.pairwise(w):
        assert b.t_start == pytest.approx(a.t_dwell_end, abs=1e-12)
    for x in w:
        assert x.t_motion_end - x.t_start == pytest.approx(rect_path.durations[x.segment], abs=1e-12)
        assert x.t_dwell_end - x.t_motion_end == pytest.approx(0.4, abs=1e-12)
    assert w[n].t_start == pytest.approx(0.5 + rect_path.period_s, abs=1e-12)


def test_sample_is_continuous_and_rests_at_the_corners(rect_path: PeriodicPath) -> None:
    assert rect_path.sample(0.0) == (RECT[0], (0.0, 0.0), (0.0, 0.0))
    n = len(RECT)
    eps = 1e-9
    for x in rect_path.segments(2):
        corner_from, corner_to = RECT[x.segment], RECT[(x.segment + 1) % n]
        for t, corner in [(x.t_start, corner_from), (x.t_motion_end, corner_to), (x.t_dwell_end, corner_to)]:
            for tt in (t - eps, t + eps):
                p, pd, _ = rect_path.sample(tt)
                assert math.dist(p, corner) < 1e-8 and math.hypot(*pd) < 1e-5
        mid = 0.5 * (x.t_motion_end + x.t_dwell_end)
        assert rect_path.sample(mid) == (corner_to, (0.0, 0.0), (0.0, 0.0))
    # a dense sweep: position moves no faster than the sampled speed allows, across every boundary
    ts = np.arange(0.0, 0.5 + 1.3 * rect_path.period_s, 1e-3)
    ps = np.array([rect_path.sample(t)[0] for t in ts])
    vmax = max(math.hypot(*rect_path.sample(t)[1]) for t in ts)
    assert np.max(np.hypot(*np.diff(ps, axis=0).T)) <= 1.01 * vmax * 1e-3
    # and it repeats
    for t in (0.7, 1.9, 3.3):
        assert rect_path.sample(t + rect_path.period_s)[0] == pytest.approx(rect_path.sample(t)[0], abs=1e-9)


def test_invalid_paths_name_the_culprit() -> None:
    bad = [*RECT[:2], (1.5, 1.5), RECT[3]]  # |p| = 2.12 > 2L
    with pytest.raises(ValueError, match=r"corner 2 \(1\.5, 1\.5\).*out of reach"):
        PeriodicPath(bad, L, M, TAU)
    with pytest.raises(ValueError, match=r"segment 0 .*out of reach"):  # through the base
        PeriodicPath([(-0.3, -0.3), (0.4, 0.4), (0.5, 0.0)], L, M, TAU)
    with pytest.raises(ValueError, match=r"segment 0 .*singular"):  # 3.5e-8 from it, between grid points
        PeriodicPath([(-0.3, -0.3), (0.4, 0.4 + 1e-7), (0.5, 0.0)], L, M, TAU)
    with pytest.raises(ValueError, match=r"segment 1 .*coincide"):
        PeriodicPath([RECT[0], RECT[1], RECT[1]], L, M, TAU)
    with pytest.raises(ValueError, match="tau_max"):
        PeriodicPath(RECT, L, M, (10.0, 0.0))
    with pytest.raises(ValueError, match="torque_fraction"):
        PeriodicPath(RECT, L, M, TAU, torque_fraction=1.5)
