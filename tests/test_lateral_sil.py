"""The designed gains in the loop: SIL against the continuous closed loop, and the modes identified from the log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import LATERAL, REPO, fswemu, load_json

from flight_sw.apps.lateral.analysis import continuous_response
from flight_sw.apps.lateral.gains import load_gains
from flight_sw.apps.lateral.task import design_file
from sim_plant.aircraft.pilot import PilotInput, pilot_command
from tools.runlog.reader import iter_messages, read_metadata
from tools.scenario import load_scenario

NOTE = json.loads((REPO / "sim_plant" / "aircraft" / "lateral_note.json").read_text())
A, B, M, N = (np.array(NOTE[k], dtype=float) for k in "ABMN")


def _pilot() -> tuple[tuple[PilotInput, ...], list[float]]:
    raw = load_scenario(LATERAL).resolved["aircraft"]["pilot"]
    prof = tuple(PilotInput(p["axis"], p.get("shape", "doublet"), p["start_s"], p.get("width_s", 1.0), p["amplitude"])
                 for p in raw)
    brk = sorted({t for p in prof for t in (p.start_s, p.start_s + p.width_s, p.start_s + 2 * p.width_s)})
    return prof, brk


@pytest.fixture(scope="module", params=[0.0, 0.05, 1e5], ids=["rho0", "rho0.05", "rho1e5"])
def sil_run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[float, Path]:
    out = tmp_path_factory.mktemp("sil") / "run"
    r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "20", "-q", "--set", "aircraft.noise=false",
               "--set", f"lateral_law.design={request.param:g}")
    assert r.returncode == 0, r.stderr
    # noise-free sensors repeat their payloads when the aircraft is steady: not a stuck sensor, and said so
    assert "frozen_frames is off for AIR_RATES, AIR_DATA: [aircraft] noise = false" in r.stderr
    return request.param, out


def test_the_augmentation_stays_engaged_with_noise_free_sensors(sil_run: tuple[float, Path]) -> None:
    _design, out = sil_run
    c = load_json(out / "summary.json")["counters"]
    assert c["frozen_inputs"] == 0 and c["stale_inputs"] == 0
    names = {json.loads(d)["name"] for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/events"])}
    assert "augmentation_disengaged" not in names and "input_frozen" not in names


def test_sil_matches_the_continuous_closed_loop(sil_run: tuple[float, Path]) -> None:
    design, out = sil_run
    recs = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/plant/aircraft/truth"])]
    t = np.array([r["t_ns"] for r in recs]) * 1e-9
    x = np.array([[r["beta"], r["p"], r["r"], r["phi"]] for r in recs])
    G = np.array(load_gains(REPO / "gains" / design_file(design)).G)
    prof, brk = _pilot()
    xc = continuous_response(A, B, M, N, G, lambda tt: np.array(pilot_command(prof, tt)), t, breakpoints=brk)
    for i, name in enumerate(("beta", "p", "r", "phi")):
        rms = np.sqrt(np.mean((x[:, i] - xc[:, i]) ** 2))
        peak = np.max(np.abs(xc[:, i]))
        assert rms <= 0.02 * peak, f"{name}: RMS difference {rms:.3g} = {100 * rms / peak:.2f} % of the peak {peak:.3g}"
    # The comparison can fail: the continuous loop of another design differs by far more than 2 %.
    other = np.array(load_gains(REPO / "gains" / design_file(0.05 if design != 0.05 else 0.0)).G)
    xo = continuous_response(A, B, M, N, other, lambda tt: np.array(pilot_command(prof, tt)), t, breakpoints=brk)
    assert np.sqrt(np.mean((x[:, 1] - xo[:, 1]) ** 2)) > 0.02 * np.max(np.abs(xo[:, 1]))


def test_identified_modes_match_the_design(sil_run: tuple[float, Path]) -> None:
    _design, out = sil_run
    r = fswemu("design", "lateral", "--identify", str(out / "run.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    ident = res["identified"]
    assert ident["dutch_roll_zeta"] == pytest.approx(0.707, rel=0.05)
    assert ident["dutch_roll_wn"] == pytest.approx(2.12, rel=0.05)
    assert ident["roll_eigenvalue"] == pytest.approx(-2.5, rel=0.05)
    # the slowest mode shows any disturbance of the loop first (a monitor dropping inputs moved it by 52 %)
    assert ident["spiral_eigenvalue"] == pytest.approx(-0.005, rel=0.05)


def test_the_log_records_which_gains_flew(sil_run: tuple[float, Path]) -> None:
    design, out = sil_run
    flown = json.loads(read_metadata(out / "run.mcap")["fsw"]["task_config"])["lateral_law"]
    assert flown["gains_file"].endswith(design_file(design))
    assert flown["rho_g"] / flown["rho_e"] == pytest.approx(design)
    assert flown["feedthrough"] == "solve"
    assert json.loads((out / "scenario.resolved.json").read_text())["lateral_law"]["design"] == design
    assert load_json(out / "summary.json")["status"] == "ok"


def test_unknown_design_is_refused(tmp_path: Path) -> None:
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "x"), "-q", "--set", "lateral_law.design=0.3")
    assert r.returncode == 2 and "design" in r.stderr and "0.05" in r.stderr
