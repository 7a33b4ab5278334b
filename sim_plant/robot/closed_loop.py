"""The note's independent-joint PD law, linearisation of the flexible robot, and its closed-loop poles.

The law (the note's Eqs. 7-8 with the damping sign corrected, NOTES.md §3; Eq. 6 has the right sign):

    T_i = J_i [q''_ci - omega^2 (q_i - q_ci) - 2 zeta omega (q'_i - q'_ci)],   J_1 = 8/3 m L^2,  J_2 = m L^2 / 3

J_i are the rigid inertias at q2 = 0 of the note's rigid model (two identical uniform rods), omega = 8.21 Hz
(51.6 rad/s: the note's "first open-loop system mode"), zeta = 0.707. It is here for the plant's own analysis
(choosing parameters that reproduce the note's poles, integrator tests); the flight software has its own copy.

Linearisation about an equilibrium: with no gravity any q with the springs at zero is one, with T = 0 when the
command is that q. There M(q) q'' + D q' + K q = B T to first order (the Coriolis terms are quadratic in q'),
so ``linear_model`` is exact analytically; ``linearise`` takes central differences of the recursive dynamics
around any state and the tests check the two agree.

Sampled, the law is another matter (``sampled_radius``): its rate gain acting on the small rods next to the
joints makes the closed loop's fastest poles -1.6e4 and -1.9e4 s^-1, so a digital PD with a zero-order hold is
unstable at 1 kHz (spectral radius ~18) and at 5 kHz, and stable only from ~10 kHz (~20 kHz with a one-sample
delay). Run at a flight-software rate, the joint loop needs lower rate gains or a filtered rate; or the PD is an
analogue servo in the plant, integrated with it (``integrator.GaussIntegrator`` is built for that).

``python -m sim_plant.robot.closed_loop`` prints the comparison with the note's poles.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from sim_plant.linear import LinearZoh
from sim_plant.robot.dynamics import ACTUATED, N_JOINTS, FlexibleRobot, lagrange_mass_matrix
from sim_plant.robot.params import RobotParams, build_robot, load_params

# -0.014 +/- 7.38j, -0.85 +/- 16j, -37.5, -65.7, -0.46 +/- 89.8j, -13.3 +/- 120.9j, -259.6, -11178 (the note)
NOTE_POLES: tuple[complex, ...] = (
    complex(-0.014, 7.38),
    complex(-0.014, -7.38),
    complex(-0.85, 16.0),
    complex(-0.85, -16.0),
    complex(-37.5, 0.0),
    complex(-65.7, 0.0),
    complex(-0.46, 89.8),
    complex(-0.46, -89.8),
    complex(-13.3, 120.9),
    complex(-13.3, -120.9),
    complex(-259.6, 0.0),
    complex(-11178.0, 0.0),
)
NOTE_OMEGA = 2.0 * math.pi * 8.21  # rad/s
NOTE_ZETA = 0.707

# t -> ((q1c, q2c), (q1c', q2c'), (q1c'', q2c'')): the commanded joint angles and their derivatives.
JointCommand = Callable[[float], tuple[tuple[float, float], tuple[float, float], tuple[float, float]]]


def hold(q1: float, q2: float) -> JointCommand:
    """A constant set point."""
    ref = ((q1, q2), (0.0, 0.0), (0.0, 0.0))
    return lambda t: ref


@dataclass(frozen=True)
class JointPD:
    """Independent-joint PD plus acceleration feedforward; a ``TorqueLaw`` (t, q, q') -> (T1, T2)."""

    inertia: tuple[float, float]  # J_1, J_2 (kg m^2)
    omega: float  # rad/s
    zeta: float
    command: JointCommand

    def __call__(self, t: float, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float]:
        (c1, c2), (cd1, cd2), (cdd1, cdd2) = self.command(t)
        w, z2w = self.omega, 2.0 * self.zeta * self.omega
        j1, j2 = self.inertia
        i1, i2 = ACTUATED
        return (
            j1 * (cdd1 - w * w * (q[i1] - c1) - z2w * (qd[i1] - cd1)),
            j2 * (cdd2 - w * w * (q[i2] - c2) - z2w * (qd[i2] - cd2)),
        )

    def feedback(self) -> np.ndarray:
        """F (2 x 12): T = -F x about the set point (the law's linear part)."""
        out = np.zeros((2, 2 * N_JOINTS))
        for row, (j, col) in enumerate(zip(self.inertia, ACTUATED, strict=True)):
            out[row, col] = j * self.omega**2
            out[row, N_JOINTS + col] = j * 2.0 * self.zeta * self.omega
        return out


def note_pd(robot: FlexibleRobot, command: JointCommand, omega: float = NOTE_OMEGA, zeta: float = NOTE_ZETA) -> JointPD:
    """The note's gains: the rigid inertias at q2 = 0, J_1 = 8/3 m L^2 and J_2 = m L^2 / 3."""
    ml2 = robot.link_mass * robot.link_length**2
    return JointPD((8.0 / 3.0 * ml2, ml2 / 3.0), omega, zeta, command)


def equilibrium(q1: float, q2: float) -> list[float]:
    """The state with the joints at (q1, q2), the springs undeflected and everything at rest."""
    x = [0.0] * (2 * N_JOINTS)
    x[ACTUATED[0]], x[ACTUATED[1]] = q1, q2
    return x


def linear_model(robot: FlexibleRobot, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop (A, B) at rest at q with the springs at zero: x' = A x + B (T1, T2), exact to first order."""
    chain = robot.chain
    m_inv = np.linalg.inv(lagrange_mass_matrix(chain, q))
    a = np.zeros((2 * N_JOINTS, 2 * N_JOINTS))
    a[:N_JOINTS, N_JOINTS:] = np.eye(N_JOINTS)
    a[N_JOINTS:, :N_JOINTS] = -m_inv @ np.diag(chain.stiffness)
    a[N_JOINTS:, N_JOINTS:] = -m_inv @ np.diag(chain.damping)
    b = np.zeros((2 * N_JOINTS, 2))
    b[N_JOINTS:, :] = m_inv[:, list(ACTUATED)]
    return a, b


def linearise(
    robot: FlexibleRobot,
    x: Sequence[float],
    law: Callable[[float, Sequence[float], Sequence[float]], Sequence[float]],
    t: float = 0.0,
    delta: float = 1e-6,
) -> np.ndarray:
    """d/dx of the closed-loop x' = f(x, law(t, x)) by central differences of the recursive dynamics."""
    n = 2 * N_JOINTS
    out = np.zeros((n, n))

    def f(y: list[float]) -> np.ndarray:
        return np.asarray(robot.derivatives(y, law(t, y[:N_JOINTS], y[N_JOINTS:])))

    for k in range(n):
        hi, lo = list(x), list(x)
        hi[k] += delta
        lo[k] -= delta
        out[:, k] = (f(hi) - f(lo)) / (2.0 * delta)
    return out


def closed_loop_poles(robot: FlexibleRobot, q1: float, q2: float, pd: JointPD | None = None) -> list[complex]:
    """The 12 poles of the robot under the PD law (default: the note's) about the joint angles (q1, q2)."""
    law = pd or note_pd(robot, hold(q1, q2))
    a, b = linear_model(robot, equilibrium(q1, q2)[:N_JOINTS])
    return _sorted(np.linalg.eigvals(a - b @ law.feedback()))


def sampled_radius(robot: FlexibleRobot, q1: float, q2: float, period_s: float, delay: bool = False) -> float:
    """Spectral radius of the PD loop sampled at ``period_s`` with a zero-order hold (> 1: unstable).

    ``delay``: the torque computed from sample k is applied from sample k + 1 (a one-sample computation delay).
    """
    pd = note_pd(robot, hold(q1, q2))
    a, b = linear_model(robot, equilibrium(q1, q2)[:N_JOINTS])
    zoh = LinearZoh(tuple(map(tuple, a.tolist())), tuple(map(tuple, b.tolist())))
    phi_t, gam_t = zoh.matrices(round(period_s * 1e9))
    phi, gam, gain = np.array(phi_t), np.array(gam_t), pd.feedback()
    if delay:  # state (x, u_held): x+ = phi x + gam u, u+ = -F x
        n, m = phi.shape[0], gam.shape[1]
        big = np.zeros((n + m, n + m))
        big[:n, :n], big[:n, n:], big[n:, :n] = phi, gam, -gain
        return float(np.abs(np.linalg.eigvals(big)).max())
    return float(np.abs(np.linalg.eigvals(phi - gam @ gain)).max())


# ---------------------------------------------------------------------------------------------------------
# Modes and the comparison with the note


@dataclass(frozen=True)
class Mode:
    """A complex pair or a real pole: natural frequency |pole| and damping -Re/|pole| for both (a real pole's
    damping is 1 when stable, -1 when unstable)."""

    pole: complex  # the upper one of a pair
    frequency_rad_s: float  # undamped natural frequency |pole|
    damping: float  # -Re / |pole|
    oscillatory: bool = True  # a complex pair (False: a real pole)

    @property
    def frequency_hz(self) -> float:
        return self.frequency_rad_s / (2.0 * math.pi)


def _sorted(poles: Sequence[complex] | np.ndarray) -> list[complex]:
    return sorted((complex(p) for p in poles), key=lambda p: (abs(p), -p.imag))


def modes(poles: Sequence[complex]) -> list[Mode]:
    """One Mode per complex pair and per real pole, by increasing |pole|."""
    out = []
    for p in _sorted(poles):
        if p.imag < -1e-9 * max(1.0, abs(p)):
            continue  # the lower of a pair
        if abs(p.imag) <= 1e-9 * max(1.0, abs(p)):
            out.append(Mode(complex(p.real, 0.0), abs(p.real), 1.0 if p.real < 0 else -1.0, oscillatory=False))
        else:
            out.append(Mode(p, abs(p), -p.real / abs(p)))
    return out


def match_modes(ours: Sequence[Mode], note: Sequence[Mode]) -> list[tuple[Mode, Mode]]:
    """Pairs (note, ours): complex pairs with complex pairs and real poles with real poles, by rank of |pole|."""
    out = []
    for oscillatory in (True, False):
        a = [m for m in note if m.oscillatory == oscillatory]
        b = [m for m in ours if m.oscillatory == oscillatory]
        out += list(zip(a, b, strict=False))
    return sorted(out, key=lambda pair: abs(pair[0].pole))


@dataclass(frozen=True)
class PoleComparison:
    ours: list[complex]  # the 12 poles, by increasing |pole|
    note: list[complex]
    pairs: list[tuple[Mode, Mode]]  # (note, ours)

    def table(self) -> str:
        """Markdown: each of the note's modes next to ours, with frequency and damping."""
        lines = [
            "| note pole | ours | note f (Hz) / zeta | ours f (Hz) / zeta | |pole| error |",
            "|---|---|---|---|---|",
        ]
        for n, o in self.pairs:
            lines.append(
                f"| {_fmt(n.pole)} | {_fmt(o.pole)} | {_fz(n)} | {_fz(o)} | {abs(o.pole) / abs(n.pole) - 1.0:+.1%} |"
            )
        return "\n".join(lines)


def _fmt(p: complex) -> str:
    if p.imag == 0.0:
        return f"{p.real:.4g}"
    return f"{p.real:.4g} ± {abs(p.imag):.4g}j"


def _fz(m: Mode) -> str:
    return f"{m.frequency_hz:.3f} / {m.damping:.4f}" if m.oscillatory else f"τ = {-1.0 / m.pole.real:.3g} s"


def compare_poles(robot: FlexibleRobot | None = None, q2: float | None = None) -> PoleComparison:
    """Our closed-loop poles under the note's law next to the note's twelve (default: robot.toml's robot and angle)."""
    if robot is None or q2 is None:
        params = load_params()
        robot = robot or build_robot(params)
        q2 = params.elbow_rad if q2 is None else q2
    ours = closed_loop_poles(robot, 0.0, q2)
    note = _sorted(NOTE_POLES)
    return PoleComparison(ours, note, match_modes(modes(ours), modes(note)))


def first_free_mode(robot: FlexibleRobot, q2: float) -> float:
    """The lowest flexible frequency (rad/s) with the joints free (T = 0): the note's "first open-loop mode"."""
    a, _ = linear_model(robot, equilibrium(0.0, q2)[:N_JOINTS])
    w = sorted(abs(cmath.sqrt(complex(p))) for p in np.linalg.eigvals(a[N_JOINTS:, :N_JOINTS]))
    return next(x for x in w if x > 1e-3)


def lowest_pairs(robot: FlexibleRobot, q2: float, count: int = 2) -> list[Mode]:
    """The ``count`` lowest lightly damped closed-loop pairs under the note's law."""
    return [m for m in modes(closed_loop_poles(robot, 0.0, q2)) if m.oscillatory][:count]


def fit_stiffness_and_elbow(
    p: RobotParams, targets: tuple[float, float] = (7.38, 16.0), iterations: int = 30
) -> tuple[float, float]:
    """(EI, elbow angle) putting the two lowest closed-loop pairs on ``targets`` (rad/s), from p's values.

    Newton on (log EI, q2) with a finite-difference Jacobian: the pairs scale roughly with sqrt(EI) and their
    ratio moves with the elbow angle, so two equations fix the two unknowns. Raises if it does not converge.
    """

    def resid(x: np.ndarray) -> np.ndarray:
        robot = build_robot(replace(p, ei_n_m2=math.exp(x[0])))
        pairs = lowest_pairs(robot, float(x[1]))
        return np.log([pairs[0].frequency_rad_s / targets[0], pairs[1].frequency_rad_s / targets[1]])

    x = np.array([math.log(p.ei_n_m2), p.elbow_rad])
    for _ in range(iterations):
        r = resid(x)
        if float(np.abs(r).max()) < 1e-12:
            return math.exp(x[0]), float(x[1])
        jac = np.column_stack([(resid(x + d) - r) / 1e-7 for d in np.eye(2) * 1e-7])
        x = x - np.linalg.solve(jac, r)
    raise RuntimeError(f"fit_stiffness_and_elbow: no convergence from EI = {p.ei_n_m2}, elbow = {p.elbow_rad} rad")


if __name__ == "__main__":
    cmp = compare_poles()
    print(cmp.table())
