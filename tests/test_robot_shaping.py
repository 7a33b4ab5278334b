"""Input shapers against their defining conditions, the multi-mode convolution, the real-time filter."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flight_sw.apps.robot.shaping import (
    Shaper,
    ShapingFilter,
    convolve,
    design,
    ei,
    residual_vibration,
    zv,
    zvd,
)

MODES = [(7.38, 0.0019), (16.0, 0.016)]  # the note's two lowest closed-loop pairs


@pytest.mark.parametrize(("w", "z"), MODES)
def test_zv_and_zvd_cancel_their_mode(w: float, z: float) -> None:
    for s in (zv(w, z), zvd(w, z)):
        assert sum(s.amplitudes) == pytest.approx(1.0, abs=1e-15)
        assert residual_vibration(s, w, z) < 1e-12
    # ZVD is also flat at the design frequency (V ~ error^2, robust), ZV is not (V ~ |error|)
    v_zv, v_zvd = (residual_vibration(s, 1.01 * w, z) for s in (zv(w, z), zvd(w, z)))
    assert v_zv > 0.01 and v_zvd < v_zv / 20
    assert zvd(w, z).duration == pytest.approx(2 * math.pi / (w * math.sqrt(1 - z * z)), rel=1e-12)


def test_ei_conditions_and_undamped_closed_form() -> None:
    s = ei(10.0, 0.0, 0.05)
    assert s.amplitudes == pytest.approx(((1 + 0.05) / 4, (1 - 0.05) / 2, (1 + 0.05) / 4), abs=1e-10)
    for w, z in MODES:
        s = ei(w, z, 0.05)
        assert sum(s.amplitudes) == pytest.approx(1.0, abs=1e-15) and min(s.amplitudes) > 0
        assert residual_vibration(s, w, z) == pytest.approx(0.05, abs=1e-9)


@pytest.mark.parametrize(("w", "z"), MODES)
def test_robustness_to_a_frequency_error(w: float, z: float) -> None:
    """+/-20 % of frequency error: ZV leaves ~30 %, ZVD under 10 %, EI under 7 % (why shaping is robust)."""
    worst = {k: max(residual_vibration(design(k, [(w, z)]), f * w, z) for f in (0.8, 1.2)) for k in ("zv", "zvd", "ei")}
    assert worst["zv"] > 0.25
    assert worst["zvd"] < 0.10
    assert worst["ei"] < 0.07


def test_multi_mode_cancels_both_modes() -> None:
    s = design("zvd", MODES)
    assert len(s.amplitudes) == 9 and sum(s.amplitudes) == pytest.approx(1.0, abs=1e-14)
    assert s.duration == pytest.approx(zvd(*MODES[0]).duration + zvd(*MODES[1]).duration, rel=1e-12)
    for w, z in MODES:
        assert residual_vibration(s, w, z) < 1e-10
    one = design("zvd", MODES[:1])
    assert residual_vibration(one, *MODES[1]) > 0.05  # a single-mode shaper leaves the other mode


def test_convolution_merges_coincident_impulses() -> None:
    a = Shaper((0.5, 0.5), (0.0, 1.0))
    s = convolve(a, a)
    assert s.times == (0.0, 1.0, 2.0) and s.amplitudes == pytest.approx((0.25, 0.5, 0.25))


def test_filter_is_the_convolution_of_a_sampled_command() -> None:
    s = Shaper((0.2, 0.5, 0.3), (0.0, 0.013, 0.05))  # impulse times between samples
    dt = 0.002
    f = ShapingFilter(s, dt)
    ys = []
    for k in range(100):
        t = k * dt
        ys.append(f.step((math.sin(3 * t), 2.0))[0:2])
    for k in (40, 60, 99):  # well after the shaper's duration
        t = k * dt
        want = sum(a * math.sin(3 * (t - ti)) for a, ti in zip(s.amplitudes, s.times, strict=True))
        assert ys[k][0] == pytest.approx(want, abs=2e-5)  # linear interpolation of a smooth command
        assert ys[k][1] == pytest.approx(2.0, abs=1e-12)  # a constant passes unchanged (sum A = 1)
    assert ys[0] == pytest.approx((0.0, 2.0))  # before the history fills: held at the first sample


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="zeta"):
        zv(5.0, 1.2)
    with pytest.raises(ValueError, match="not one of"):
        design("zvdd", MODES)
    with pytest.raises(ValueError, match="v_tol"):
        ei(5.0, 0.0, 1.5)


def test_design_robot_json() -> None:
    import json
    import subprocess
    import sys
    from pathlib import Path

    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "design", "robot", "--json"],
        cwd=Path(__file__).resolve().parent.parent,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert {"poles", "paper_poles", "modes", "shapers"} <= set(d)
    assert len(d["poles"]) == len(d["paper_poles"]) == 12
    pairs = [m["frequency_rad_s"] for m in d["modes"] if m["oscillatory"]][:2]
    assert pairs[0] == pytest.approx(7.38, rel=0.10) and pairs[1] == pytest.approx(16.0, rel=0.10)
    for kind in ("zv", "zvd", "ei"):
        s = d["shapers"][kind]
        assert sum(s["amplitudes"]) == pytest.approx(1.0, abs=1e-12) and s["modes_rad_s"] == pytest.approx(pairs)
    real = [m for m in d["modes"] if not m["oscillatory"]]
    assert real  # the drives' fast real poles
    for m in real:  # a real pole's natural frequency is |p|, its damping 1 (stable)
        assert m["pole"][1] == 0.0 and m["frequency_rad_s"] == pytest.approx(abs(m["pole"][0]), rel=1e-12)
        assert m["damping"] == 1.0 and m["frequency_hz"] == pytest.approx(m["frequency_rad_s"] / (2 * math.pi))


def test_real_poles_have_frequency_abs_p_and_damping_plus_or_minus_one() -> None:
    from sim_plant.robot.closed_loop import modes

    pair, unstable, stable = modes([complex(-3.0, 0.0), complex(2.0, 0.0), complex(-0.6, 0.8), complex(-0.6, -0.8)])
    assert (pair.frequency_rad_s, pair.damping, pair.oscillatory) == pytest.approx((1.0, 0.6, True))
    assert (unstable.frequency_rad_s, unstable.damping, unstable.oscillatory) == (2.0, -1.0, False)
    assert (stable.frequency_rad_s, stable.damping, stable.oscillatory) == (3.0, 1.0, False)


def test_docs_shaper_table_and_the_30_percent_sentence_are_the_codes() -> None:
    # docs/robot.md's shaper table, and what it says of the <= 30 % at +/-20 % criterion (met by all three
    # on paper, by ZV only just), against the shapers of the default modes
    import re
    from pathlib import Path

    from flight_sw.apps.robot.task import SECTION

    modes = [tuple(m) for m in SECTION["modes"].default]
    doc = (Path(__file__).resolve().parent.parent / "docs" / "robot.md").read_text()
    for kind in ("zv", "zvd", "ei"):
        s = design(kind, modes, 0.05)
        pair = r"([\d.]+) / ([\d.]+)"
        row = re.search(rf"^\| {kind.upper()} \| \d+ \| [\d.]+ s \| [^|]+ \| {pair} \| {pair} \|", doc, re.M)
        assert row, kind
        low = [residual_vibration(s, 0.8 * w, z) for w, z in modes]
        high = [residual_vibration(s, 1.2 * w, z) for w, z in modes]
        assert [float(v) for v in row.groups()] == pytest.approx([*low, *high], abs=6e-4)
        assert max(low + high) < 0.30
    zv_ = design("zv", modes, 0.05)
    assert max(residual_vibration(zv_, 0.75 * w, z) for w, z in modes) > 0.30  # "only just"
    assert "not by ZV" not in doc and "met on paper by all three" in doc


ROBOT = Path(__file__).resolve().parent.parent / "scenarios" / "robot.toml"


def _fake_rows(stop_after: int | None = None) -> Callable[[tuple[Any, ...]], dict[str, Any]]:
    """A stand-in for one row's in-process run (the table's bookkeeping is under test, not the physics)."""
    calls: list[tuple[Any, ...]] = []

    def run_case(args: tuple[Any, ...]) -> dict[str, Any]:
        law, shaper, err = args[:3]
        calls.append(args)
        if stop_after is not None and len(calls) > stop_after:
            raise RuntimeError("a row that raised")
        v = 1e-3 if shaper != "none" else 1e-2
        return {
            "law": law, "shaper": shaper, "mode_error": err, "tracking_rms_m": 0.01, "tracking_max_m": 0.02,
            "tracking_shaped_rms_m": 0.01, "peak_deflection_m": 0.03, "residual_vibration_m": v,
            "residual_per_segment_m": [v], "segments_measured": 1, "settle_s": args[5],
            "feedforward_saturations": 0, "sim_s": 1.0, "wall_s": 0.0, "_tip": [[0.0, 1.0], [0.1, 1.0]],
        }

    return run_case


def test_robot_table_keeps_the_rows_of_a_table_stopped_early(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    import tools.robot_report as rr

    monkeypatch.setattr(rr, "_run_case", _fake_rows(stop_after=3))
    out = tmp_path / "table"
    with pytest.raises(RuntimeError, match="a row that raised"):
        rr.main_robot_table(str(ROBOT), str(out), [], 1, 1.8, False)
    rows = [json.loads(line) for line in (out / rr.PARTIAL_JSONL).read_text().splitlines()]
    assert [(r["law"], r["shaper"]) for r in rows] == [("pd", "none"), ("pd", "zv"), ("pd", "zvd")]
    assert not (out / "summary.json").exists()


def test_robot_table_notes_a_window_that_starts_before_the_shaped_commands_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import tools.robot_report as rr

    monkeypatch.setattr(rr, "_run_case", _fake_rows())
    out = tmp_path / "table"
    assert rr.main_robot_table(str(ROBOT), str(out), [], 1, 0.5, False) == 0
    err = capsys.readouterr().err
    # ZVD and EI on two modes designed 20 % low end 1.56 s after the path (docs/robot.md)
    assert "--settle 0.5 s is shorter than the longest shaped command (1.56 s" in err
    assert sorted(p.name for p in out.iterdir()) == ["robot_table.txt", "summary.json", "tip_path.png"]
    capsys.readouterr()
    assert rr.main_robot_table(str(ROBOT), str(out), [], 1, 1.8, False) == 0  # its own table: replaced
    assert "shorter than the longest shaped command" not in capsys.readouterr().err


def test_robot_table_refuses_a_directory_holding_another_commands_summary(tmp_path: Path) -> None:
    import subprocess
    import sys

    (tmp_path / "summary.json").write_text('{"campaign": "mc", "cases": 200}\n')
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "robot-table", str(ROBOT), "--out", str(tmp_path),
         "--set", "scenario.duration_s=0.1", "--workers", "1"],
        cwd=Path(__file__).resolve().parent.parent, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 2 and "holds another command's output (summary.json)" in r.stderr, r.stderr
    assert (tmp_path / "summary.json").read_text() == '{"campaign": "mc", "cases": 200}\n'
