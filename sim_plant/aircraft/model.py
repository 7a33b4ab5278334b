"""Aircraft lateral-directional rigid-body model, x' = A x + B u, z = M x + N u.

Matrices from the gain-weighted eigenspace note's example (sim_plant/aircraft/lateral_note.json,
or any MODEL.json of the same form). The pilot's stick is a profile from the scenario; it is
*sensed* (PILOT_INPUT) and the flight software commands the total u = u_p + u_c (ACCEL_CMD),
which the model holds from the instant the frame is delivered.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bus.schema import ConfigError, Field, config_number, validate_section
from sim_plant.aircraft.pilot import AXES, SHAPES, PilotInput, pilot_command
from sim_plant.linear import LinearZoh
from sim_plant.model import PlantModel
from sim_plant.sensors import GaussianNoise, SensorChannel

NOTE_MODEL = Path(__file__).with_name("lateral_note.json")
SENSED = ("p", "r", "a_y", "beta_dot")

SECTION = {
    "model": Field("str", "", doc="MODEL.json with A, B, M, N (default: the note's example)"),
    "x0": Field("list", [0.0, 0.0, 0.0, 0.0], doc="initial [beta, p, r, phi]"),
    "integrator": Field(
        "str",
        "exact",
        choices=("exact", "rk4"),
        doc="exact: zero-order-hold matrix exponential; rk4: the plant's sub-stepped RK4",
    ),
    "noise": Field("bool", True, doc="sensor noise and bias on"),
    "noise_std": Field(
        "table",
        {"p": 0.0005, "r": 0.0005, "a_y": 0.001, "beta_dot": 0.0005},
        doc="1-sigma white noise per sensed quantity",
    ),
    "bias": Field("table", {"p": 0.0, "r": 0.0, "a_y": 0.0, "beta_dot": 0.0}),
    "pilot": Field("list", [], doc="[[aircraft.pilot]] entries: axis, shape, start_s, width_s, amplitude"),
}
PILOT = {
    "axis": Field("str", choices=AXES),
    "shape": Field("str", "doublet", choices=SHAPES),
    "start_s": Field("float", minimum=0.0),
    "width_s": Field("float", 1.0, minimum=0.0),
    "amplitude": Field("float", doc="rad/s^2"),
}


def load_lateral_model(path: Path) -> dict[str, Any]:
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: aircraft model file not found") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    for key in ("A", "B", "M", "N"):
        if key not in raw:
            raise ConfigError(f"{path}: missing matrix {key!r}")
    A, B, M, N = (np.array(raw[k], dtype=float) for k in ("A", "B", "M", "N"))
    if A.shape != (4, 4) or B.shape != (4, 2) or M.shape != (4, 4) or N.shape != (4, 2):
        raise ConfigError(
            f"{path}: the aircraft plant needs A 4x4, B 4x2, M 4x4, N 4x2 "
            f"(got {A.shape}, {B.shape}, {M.shape}, {N.shape})"
        )
    return raw


class LateralAircraft(PlantModel):
    name = "aircraft"
    truth_fields = (("beta", 1), ("p", 1), ("r", 1), ("phi", 1), ("u_pilot", 2), ("u", 2))
    actuator_messages = ("ACCEL_CMD",)
    sensor_messages = ("PILOT_INPUT", "AIR_RATES", "AIR_DATA")

    def __init__(self, cfg: dict[str, Any], base: Path, seed_seq: np.random.SeedSequence) -> None:
        path = (base / cfg["model"]) if cfg["model"] else NOTE_MODEL
        raw = load_lateral_model(path)
        self.model_path = path
        self.A = tuple(tuple(float(v) for v in r) for r in raw["A"])
        self.B = tuple(tuple(float(v) for v in r) for r in raw["B"])
        self.M = tuple(tuple(float(v) for v in r) for r in raw["M"])
        self.N = tuple(tuple(float(v) for v in r) for r in raw["N"])
        self.zoh = LinearZoh(self.A, self.B) if cfg["integrator"] == "exact" else None
        x0 = cfg["x0"]
        if len(x0) != 4:
            raise ConfigError(f"[aircraft] x0 = {x0!r} must have 4 entries [beta, p, r, phi]")
        self.x0 = [config_number(v, f"[aircraft] x0[{i}]") for i, v in enumerate(x0)]
        self.u = (0.0, 0.0)
        self.pilot = tuple(
            PilotInput(**validate_section(p, PILOT, f"[[aircraft.pilot]] #{i}")) for i, p in enumerate(cfg["pilot"])
        )
        noise_on = cfg["noise"]
        for key in ("noise_std", "bias"):
            for k, v in cfg[key].items():
                if k not in SENSED:
                    raise ConfigError(f"[aircraft] {key}.{k}: unknown sensed quantity (known: {', '.join(SENSED)})")
                config_number(v, f"[aircraft] {key}.{k}", 0.0 if key == "noise_std" else None)
        streams = seed_seq.spawn(len(SENSED))
        self.channels = [
            SensorChannel(
                float(cfg["noise_std"].get(q, 0.0)) if noise_on else 0.0,
                float(cfg["bias"].get(q, 0.0)) if noise_on else 0.0,
                GaussianNoise(streams[i]) if noise_on else None,
            )
            for i, q in enumerate(SENSED)
        ]
        self._z_cache: tuple[int, tuple[float, ...]] = (-1, ())
        self._pilot_cache: tuple[int, tuple[float, float]] = (-1, (0.0, 0.0))

    @property
    def linear(self) -> LinearZoh | None:
        return self.zoh

    def initial_state(self) -> list[float]:
        return list(self.x0)

    def derivatives(self, t: float, x: Sequence[float]) -> list[float]:
        u0, u1 = self.u
        return [
            row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3] * x[3] + b[0] * u0 + b[1] * u1
            for row, b in zip(self.A, self.B, strict=True)
        ]

    def actuate(self, message: str, values: Sequence[float], t_ns: int) -> None:
        self.u = (values[0], values[1])

    def _z(self, t_ns: int, x: Sequence[float]) -> tuple[float, ...]:
        # Both sensor messages of one tick sample the same instant: compute z once per tick.
        if self._z_cache[0] == t_ns:
            return self._z_cache[1]
        u0, u1 = self.u
        z = tuple(
            ch.measure(row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3] * x[3] + n[0] * u0 + n[1] * u1)
            for ch, row, n in zip(self.channels, self.M, self.N, strict=True)
        )
        self._z_cache = (t_ns, z)
        return z

    def sensors(self, message: str, t_ns: int, x: Sequence[float]) -> tuple[float, ...]:
        if message == "PILOT_INPUT":
            return self._pilot_at(t_ns)
        z = self._z(t_ns, x)
        if message == "AIR_RATES":
            return (z[0], z[1])
        return (z[2], z[3])

    def _pilot_at(self, t_ns: int) -> tuple[float, float]:
        # Truth and the PILOT_INPUT sensor ask for the same instant every tick: evaluate the profile once.
        if self._pilot_cache[0] != t_ns:
            self._pilot_cache = (t_ns, pilot_command(self.pilot, t_ns * 1e-9))
        return self._pilot_cache[1]

    def truth(self, t_ns: int, x: Sequence[float]) -> list[float]:
        up = self._pilot_at(t_ns)
        return [x[0], x[1], x[2], x[3], up[0], up[1], self.u[0], self.u[1]]
