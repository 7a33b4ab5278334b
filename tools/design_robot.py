"""``fswemu design robot``: the flexible robot's closed-loop poles next to the note's, its modes, the shapers.

The robot of sim_plant/robot/robot.toml under the note's independent-joint PD law (omega = 8.21 Hz,
zeta = 0.707, damping sign corrected), linearised at the data file's elbow angle; the shapers are
designed from the two lowest lightly damped closed-loop pairs (multi-mode: one per pair, convolved).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from flight_sw.apps.robot.shaping import design, residual_vibration
from sim_plant.robot.closed_loop import Mode, compare_poles, first_free_mode, modes
from sim_plant.robot.params import build_robot, load_params


def _mode(m: Mode) -> dict[str, Any]:
    return {
        "pole": [m.pole.real, m.pole.imag],
        "frequency_rad_s": m.frequency_rad_s,
        "frequency_hz": m.frequency_hz,
        "damping": m.damping,
        "oscillatory": m.oscillatory,  # a real pole: frequency |p|, damping 1 (stable) or -1
    }


def robot_design(v_tol: float = 0.05) -> dict[str, Any]:
    params = load_params()
    robot = build_robot(params)
    cmp = compare_poles(robot, params.elbow_rad)
    ours = modes(cmp.ours)
    shaped = [(m.frequency_rad_s, m.damping) for m in ours if m.oscillatory][:2]
    shapers: dict[str, Any] = {}
    for kind in ("zv", "zvd", "ei"):
        s = design(kind, shaped, v_tol)
        shapers[kind] = {
            **s.as_dict(),
            "duration_s": s.duration,
            "modes_rad_s": [w for w, _ in shaped],
            # what is left of each mode, at its frequency and 20 % off (the robustness the SIL checks)
            "residual_vibration": [
                {f"{f:g}": residual_vibration(s, f * w, z) for f in (0.8, 1.0, 1.2)} for w, z in shaped
            ],
        }
    return {
        "poles": [[p.real, p.imag] for p in cmp.ours],
        "paper_poles": [[p.real, p.imag] for p in cmp.note],
        "modes": [_mode(m) for m in ours],
        "paper_modes": [_mode(n) for n, _o in cmp.pairs],
        "shapers": shapers,
        "elbow_deg": params.elbow_rad * 180.0 / 3.141592653589793,
        "first_free_mode_rad_s": first_free_mode(robot, params.elbow_rad),
        "ei_v_tol": v_tol,
        "table": cmp.table(),
    }


def main_design_robot(as_json: bool) -> int:
    d = robot_design()
    if as_json:
        out = {k: v for k, v in d.items() if k != "table"}
        print(json.dumps(out, indent=2))
        return 0
    print(f"two-link flexible robot (sim_plant/robot/robot.toml), note's PD law, elbow {d['elbow_deg']:.1f} deg")
    print(d["table"])
    print(f"first flexible mode with the joints free: {d['first_free_mode_rad_s']:.1f} rad/s (note: 51.6)")
    for kind, s in d["shapers"].items():
        print(
            f"{kind:4s}: {len(s['amplitudes'])} impulses over {s['duration_s']:.3f} s; residual vibration "
            + ", ".join(
                f"{w:.2f} rad/s: {r['1']:.1e} (x0.8 {r['0.8']:.3f}, x1.2 {r['1.2']:.3f})"
                for w, r in zip(s["modes_rad_s"], s["residual_vibration"], strict=True)
            )
        )
    sys.stdout.flush()
    return 0
