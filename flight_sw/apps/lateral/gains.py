"""The gains file the lateral_law task reads (written by ``fswemu design lateral --out``).

JSON: {"G": [[4 numbers], [4 numbers]], "rho_e": ..., "rho_g": ..., "label": "...",
"measurements": ["p", "r", "a_y", "beta_dot"], "controls": ["a_roll", "a_yaw"], "source": "..."}.
Optional "N" (4 x 2) is the measurement feed-through, needed by ``feedthrough = "solve"``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.schema import ConfigError

MEASUREMENTS = ("p", "r", "a_y", "beta_dot")
CONTROLS = ("a_roll", "a_yaw")


@dataclass(frozen=True)
class GainSet:
    path: Path
    G: tuple[tuple[float, ...], ...]
    N: tuple[tuple[float, ...], ...] | None
    rho_e: float | None
    rho_g: float | None
    label: str
    source: str
    sha256: str

    def describe(self) -> dict[str, Any]:
        return {
            "gains_file": str(self.path),
            "label": self.label,
            "rho_e": self.rho_e,
            "rho_g": self.rho_g,
            "G": [list(r) for r in self.G],
            "sha256": self.sha256,
            "source": self.source,
        }


def _matrix(obj: Any, rows: int, cols: int, where: str) -> tuple[tuple[float, ...], ...]:
    if not isinstance(obj, list) or len(obj) != rows or any(not isinstance(r, list) or len(r) != cols for r in obj):
        raise ConfigError(f"{where}: must be a {rows} x {cols} list of rows")
    out = []
    for i, r in enumerate(obj):
        row = []
        for j, v in enumerate(r):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{where}[{i}][{j}] = {v!r} is not a finite number")
            row.append(float(v))
        out.append(tuple(row))
    return tuple(out)


def _finite(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def _names(raw: dict[str, Any], key: str, want: tuple[str, ...], where: Path) -> None:
    v = raw.get(key, list(want))
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{where}: {key} = {v!r} must be a list of signal names, {list(want)}")
    if tuple(v) != want:
        raise ConfigError(
            f"{where}: {key} = {v}: the lateral_law task feeds back {list(MEASUREMENTS)} to {list(CONTROLS)}"
        )


def load_gains(path: Path | str) -> GainSet:
    """Read and check a gains file: every field's type, shape and finiteness; errors name the file and the key."""
    p = Path(path)
    try:
        raw_bytes = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: gains file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the gains file: {exc.strerror or exc}") from None
    try:
        raw = json.loads(raw_bytes)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid JSON: {exc}") from None
    if not isinstance(raw, dict) or "G" not in raw:
        raise ConfigError(f"{p}: a gains file is a JSON object with a key 'G'")
    _names(raw, "measurements", MEASUREMENTS, p)
    _names(raw, "controls", CONTROLS, p)
    G = _matrix(raw["G"], 2, 4, f"{p}: G")
    N = _matrix(raw["N"], 4, 2, f"{p}: N") if raw.get("N") is not None else None
    for key in ("rho_e", "rho_g", "rho_r", "J_e", "J_g"):  # optional; when given, what the design tool writes
        v = raw.get(key)
        if v is not None and (not _finite(v) or v < 0):
            raise ConfigError(f"{p}: {key} = {v!r} must be a finite number >= 0")
    for key in ("label", "source"):
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"{p}: {key} = {raw[key]!r} must be a string")
    ev = raw.get("design_eigenvalues")
    if ev is not None and (
        not isinstance(ev, list) or not all(isinstance(e, list) and len(e) == 2 and all(map(_finite, e)) for e in ev)
    ):
        raise ConfigError(f"{p}: design_eigenvalues must be a list of [re, im] pairs of finite numbers")

    def num(key: str) -> float | None:
        v = raw.get(key)
        return float(v) if v is not None else None

    return GainSet(
        p,
        G,
        N,
        num("rho_e"),
        num("rho_g"),
        raw.get("label", p.stem),
        raw.get("source", ""),
        hashlib.sha256(raw_bytes).hexdigest(),
    )
