"""Rigid two-link arm (pure): mass matrix, bias forces, forward/inverse kinematics, joint commands.

The note's rigid model (NOTES.md §3, Eqs. 2-4): two identical uniform links of length L and mass m, no hub
inertia, no payload, in a horizontal plane (no gravity):

    M(q)     = m L^2 [[5/3 + cos q2, 1/3 + cos(q2)/2], [1/3 + cos(q2)/2, 1/3]]
    C(q, qd) = -(m L^2 sin(q2) / 2) [qd2 (2 qd1 + qd2), -qd1^2]
    M qdd + C = T

Endpoint kinematics: x = L cos q1 + L cos(q1 + q2), y = L sin q1 + L sin(q1 + q2); J = dp/dq has
det J = L^2 sin q2, so the arm is singular when straight (|p| = 2L) or folded back (|p| = 0).

Everything here is plain floats and ``math``: it runs in the 2 ms joint task, where numpy's per-call
overhead on 2x2 arrays costs more than the arithmetic.
"""

from __future__ import annotations

import math

Vec2 = tuple[float, float]
Mat2 = tuple[tuple[float, float], tuple[float, float]]

# Below this |sin q2| the Jacobian's inverse amplifies rounding by > 1e6: rates and accelerations are junk.
SINGULAR_SIN_Q2 = 1e-6
# Relative to L: at the base the shoulder angle is undefined (every q1 reaches it with q2 = pi).
_MIN_RADIUS_REL = 1e-9


def rigid_mass_matrix(q2: float, m: float, L: float) -> tuple[float, float, float]:
    """(M11, M12, M22) of the rigid arm; M is symmetric and depends on the elbow angle only."""
    ml2 = m * L * L
    c2 = math.cos(q2)
    return ml2 * (5.0 / 3.0 + c2), ml2 * (1.0 / 3.0 + 0.5 * c2), ml2 / 3.0


def rigid_bias(q2: float, qd1: float, qd2: float, m: float, L: float) -> Vec2:
    """The Coriolis/centrifugal vector C(q, qd) (no gravity: the arm moves in a horizontal plane)."""
    h = -0.5 * m * L * L * math.sin(q2)
    return h * qd2 * (2.0 * qd1 + qd2), -h * qd1 * qd1


def rigid_torque(q2: float, qd: Vec2, qdd: Vec2, m: float, L: float) -> Vec2:
    """Inverse dynamics T = M(q) qdd + C(q, qd) of the rigid arm."""
    m11, m12, m22 = rigid_mass_matrix(q2, m, L)
    c1, c2 = rigid_bias(q2, qd[0], qd[1], m, L)
    return m11 * qdd[0] + m12 * qdd[1] + c1, m12 * qdd[0] + m22 * qdd[1] + c2


def forward(q1: float, q2: float, L: float) -> Vec2:
    """Endpoint position (x, y) for joint angles (q1, q2)."""
    q12 = q1 + q2
    return L * (math.cos(q1) + math.cos(q12)), L * (math.sin(q1) + math.sin(q12))


def jacobian(q1: float, q2: float, L: float) -> Mat2:
    """dp/dq as ((dx/dq1, dx/dq2), (dy/dq1, dy/dq2))."""
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    return (-L * (s1 + s12), -L * s12), (L * (c1 + c12), L * c12)


def inverse(x: float, y: float, L: float, elbow: int = 1) -> Vec2:
    """Joint angles (q1, q2) reaching (x, y); elbow = +1 gives q2 in [0, pi], -1 the mirror pose.

    q1 is wrapped to [-pi, pi]: a path that crosses the negative x axis behind the base sees q1 jump by
    2 pi, which the caller must unwrap if it differentiates q1 numerically.
    """
    if elbow not in (1, -1):
        raise ValueError(f"elbow = {elbow}: must be +1 or -1")
    if L <= 0:
        raise ValueError(f"link length L = {L}: must be positive")
    r2 = x * x + y * y
    # hypot, not sqrt(r2): a point at exactly 2L (the arm straight) must not fall an ulp outside the reach
    r = math.hypot(x, y)
    reach = 2.0 * L
    if not r <= reach or r < _MIN_RADIUS_REL * L:  # `not <=` also rejects NaN
        raise ValueError(
            f"point ({x:.6g}, {y:.6g}) is out of reach: |p| = {r:.6g}, the arm reaches 0 < |p| <= 2L = {reach:.6g}"
        )
    # 1 + cos q2 and 1 - cos q2 straight from r: acos(c2) would lose half the digits near the straight
    # and the folded poses, and the IK must stay accurate right up to the workspace edge.
    one_plus = r2 / (2.0 * L * L)
    one_minus = max(0.0, (reach * reach - r2) / (2.0 * L * L))
    s2 = elbow * math.sqrt(one_plus * one_minus)
    q2 = math.atan2(s2, one_plus - 1.0)
    q1 = math.remainder(math.atan2(y, x) - math.atan2(s2, one_plus), 2.0 * math.pi)
    return q1, q2


def joint_command(p: Vec2, pd: Vec2, pdd: Vec2, L: float, elbow: int = 1) -> tuple[Vec2, Vec2, Vec2]:
    """Joint angles, rates and accelerations for an endpoint position, velocity and acceleration.

    qd = J^-1 pd and qdd = J^-1 (pdd - Jdot qd); raises ValueError when |sin q2| < SINGULAR_SIN_Q2.
    """
    q1, q2 = inverse(p[0], p[1], L, elbow)
    s2 = math.sin(q2)
    if abs(s2) < SINGULAR_SIN_Q2:
        raise ValueError(
            f"point ({p[0]:.6g}, {p[1]:.6g}) is at the singular pose (q2 = {math.degrees(q2):.6g} deg, "
            f"|sin q2| = {abs(s2):.3g} < {SINGULAR_SIN_Q2:g}): joint rates are unbounded there"
        )
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    j11, j12 = -L * (s1 + s12), -L * s12
    j21, j22 = L * (c1 + c12), L * c12
    inv_det = 1.0 / (L * L * s2)  # det J = L^2 sin q2 exactly; cheaper and better rounded than from J
    qd1 = inv_det * (j22 * pd[0] - j12 * pd[1])
    qd2 = inv_det * (-j21 * pd[0] + j11 * pd[1])
    w1, w12 = qd1 * qd1, (qd1 + qd2) * (qd1 + qd2)
    # Jdot qd written out: the centripetal accelerations of the two links' ends
    rx = pdd[0] + L * (c1 * w1 + c12 * w12)
    ry = pdd[1] + L * (s1 * w1 + s12 * w12)
    qdd1 = inv_det * (j22 * rx - j12 * ry)
    qdd2 = inv_det * (-j21 * rx + j11 * ry)
    return (q1, q2), (qd1, qd2), (qdd1, qdd2)
