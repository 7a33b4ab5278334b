"""The ``lateral_law`` task: stability augmentation u_c = G z, total command u = u_p + u_c.

Stale measurements (older than ``max_age_ms``): the augmentation disengages (u_c = 0, the pilot
flies the bare airframe) until fresh data returns; each transition is an event, and ACCEL_CMD's
``aug_active`` says which case flew. A stale pilot input is taken as stick centred (u_p = 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.schema import ConfigError, Field, validate_section
from flight_sw.apps.lateral.gains import GainSet, load_gains
from flight_sw.apps.lateral.law import control, saturate
from flight_sw.executive.task import EVENT_INFO, EVENT_WARNING, Input, Output, Task, TaskContext, Tunable

DESIGNS = (0.0, 0.05, 1e5)
LIMIT_MAX = 3.2767  # ACCEL_CMD's range (bus/catalogue.dbc): a larger limit could not be sent

SECTION = {
    "design": Field(
        "float",
        0.0,
        choices=DESIGNS,
        doc="which gain-weighted design flies: rho_g/rho_e = 0, 0.05 or 1e5 (gains_dir/lateral_rho_<r>.json)",
    ),
    "gains_dir": Field("str", "../gains", doc="where the design's gains files are (relative to the scenario file)"),
    "gains": Field("str", "", doc="an explicit gains file instead of a design (relative to the scenario file)"),
    "limits": Field(
        "list", [3.0, 3.0], doc="|a_roll|, |a_yaw| limits, rad/s^2: finite, > 0 and <= 3.2767 (ACCEL_CMD's range)"
    ),
    "max_age_ms": Field("float", 25.0, doc="freshness limit of measurements and pilot input", minimum=0.0),
    "feedthrough": Field(
        "str",
        "solve",
        choices=("delay", "solve"),
        doc="N u feed-through: solve the algebraic loop (default; docs/lateral.md) or use z as measured",
    ),
}


def design_file(rho_ratio: float) -> str:
    """The gains file name of a design: lateral_rho_0.json, lateral_rho_0.05.json, lateral_rho_100000.json."""
    return f"lateral_rho_{rho_ratio:g}.json"


class LateralLawTask(Task):
    name = "lateral_law"
    outputs = (Output("ACCEL_CMD"),)

    def __init__(
        self,
        gains: GainSet,
        limits: Sequence[float],
        max_age_ms: float,
        feedthrough: str,
        gain_sets: Sequence[GainSet] = (),
        gains_dir: Path | None = None,
    ) -> None:
        self.gains = gains
        self.gains_dir = gains_dir  # where gain_sets came from (the log attaches them, replay restores them)
        # What the ground may switch to (LAT_GAINSET): the gains files of gains_dir, by name, and the one flown.
        self.gain_sets = list(gain_sets) or [gains]
        same = [i for i, g in enumerate(self.gain_sets) if g.path.resolve() == gains.path.resolve()]
        if same:
            self.gain_sets[same[0]] = gains  # the flown one, as it was named (its path is in the run metadata)
        else:
            self.gain_sets.append(gains)
        self.limits = (float(limits[0]), float(limits[1]))
        self.feedthrough = feedthrough
        self.inputs = tuple(
            Input(s, max_age_ms)
            for s in (
                "AIR_RATES.p",
                "AIR_RATES.r",
                "AIR_DATA.a_y",
                "AIR_DATA.beta_dot",
                "PILOT_INPUT.a_roll",
                "PILOT_INPUT.a_yaw",
            )
        )
        self.engaged = True
        self.u_prev = (0.0, 0.0)
        self.K = self._loop_gain_of(gains)

    def _loop_gain_of(self, gains: GainSet) -> tuple[tuple[float, ...], ...]:
        if self.feedthrough != "solve":
            return gains.G
        if gains.N is None:
            raise ValueError(f"{gains.path}: feedthrough = 'solve' needs the feed-through matrix N in the gains file")
        return _loop_gain(gains.G, gains.N)

    @classmethod
    def from_config(cls, section: dict[str, Any], base: Path) -> LateralLawTask:
        cfg = validate_section(section, SECTION, "[lateral_law]")
        lim = cfg["limits"]
        # The range LAT_LIM_ROLL/LAT_LIM_YAW take from the ground: above ACCEL_CMD's full scale the encoder would
        # clamp the command without the 'saturated' flag, and a nan limit would make the saturation vanish.
        if len(lim) != 2 or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not (0.0 < v <= LIMIT_MAX) for v in lim
        ):
            raise ValueError(
                f"[lateral_law] limits = {lim!r} must be two finite numbers in (0, {LIMIT_MAX:g}] rad/s^2 "
                "(ACCEL_CMD's full scale)"
            )
        path = base / cfg["gains"] if cfg["gains"] else base / cfg["gains_dir"] / design_file(cfg["design"])
        return cls(
            load_gains(path),
            lim,
            cfg["max_age_ms"],
            cfg["feedthrough"],
            _gain_choices(base / cfg["gains_dir"], cfg["feedthrough"]),
            base / cfg["gains_dir"],
        )

    def describe(self) -> dict[str, object]:
        return {
            **self.gains.describe(),
            "limits": list(self.limits),
            "feedthrough": self.feedthrough,
            "gain_sets": [str(g.path) for g in self.gain_sets],
        }

    def tunables(self) -> dict[str, Tunable]:
        return {
            "LAT_GAINSET": Tunable(
                self._gain_index,
                self._set_gain_index,
                0,
                len(self.gain_sets) - 1,
                "lateral_law: gain set flown, index in gain_sets (the gains files of gains_dir by name)",
                integer=True,
            ),
            "LAT_LIM_ROLL": Tunable(
                lambda: self.limits[0], lambda v: self._set_limit(0, v), 0.01, LIMIT_MAX, "|a_roll| limit, rad/s^2"
            ),
            "LAT_LIM_YAW": Tunable(
                lambda: self.limits[1], lambda v: self._set_limit(1, v), 0.01, LIMIT_MAX, "|a_yaw| limit, rad/s^2"
            ),
        }

    def _gain_index(self) -> float:
        return float(next(i for i, g in enumerate(self.gain_sets) if g.path == self.gains.path))

    def _set_gain_index(self, v: float) -> None:
        g = self.gain_sets[int(v)]
        self.K = self._loop_gain_of(g)  # raises before anything changes if the set cannot fly
        self.gains = g

    def _set_limit(self, axis: int, v: float) -> None:
        lim = list(self.limits)
        lim[axis] = float(v)
        self.limits = (lim[0], lim[1])

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        v = ctx.values
        f = ctx.fresh
        up = (v[4], v[5]) if (f[4] and f[5]) else (0.0, 0.0)
        if f[0] and f[1] and f[2] and f[3]:
            if not self.engaged:
                self.engaged = True
                ctx.event("augmentation_engaged", "lateral augmentation re-engaged: measurements fresh", EVENT_INFO)
            z = (v[0], v[1], v[2], v[3])
            if self.feedthrough == "solve":
                N = self.gains.N
                assert N is not None
                d0, d1 = up[0] - self.u_prev[0], up[1] - self.u_prev[1]
                z = tuple(z[i] + N[i][0] * d0 + N[i][1] * d1 for i in range(4))  # type: ignore[assignment]
            uc = control(self.K, z)
        else:
            if self.engaged:
                self.engaged = False
                ctx.event("augmentation_disengaged", "lateral augmentation off: stale measurements", EVENT_WARNING)
            uc = (0.0, 0.0)
        u, sat = saturate((up[0] + uc[0], up[1] + uc[1]), self.limits)
        self.u_prev = u
        return ((u[0], u[1], 1 if self.engaged else 0, sat),)


def _loop_gain(G: tuple[tuple[float, ...], ...], N: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    """(I - G N)^-1 G, so that u_c = K (z_meas + N (u_p - u_prev)) solves u_c = G (M x + N u)."""
    gn = [[sum(G[i][k] * N[k][j] for k in range(4)) for j in range(2)] for i in range(2)]
    a, b, c, d = 1 - gn[0][0], -gn[0][1], -gn[1][0], 1 - gn[1][1]
    det = a * d - b * c
    if abs(det) < 1e-12:
        raise ValueError("I - G N is singular: the algebraic loop has no solution")
    inv = ((d / det, -b / det), (-c / det, a / det))
    return tuple(tuple(inv[i][0] * G[0][j] + inv[i][1] * G[1][j] for j in range(4)) for i in range(2))


def _gain_choices(gains_dir: Path, feedthrough: str) -> list[GainSet]:
    """Every gains file in ``gains_dir`` that this law can fly, sorted by name (files that cannot are left out)."""
    out = []
    for p in sorted(gains_dir.glob("*.json")):
        try:
            g = load_gains(p)
        except ConfigError:
            continue
        if feedthrough == "solve" and g.N is None:
            continue
        out.append(g)
    return out
