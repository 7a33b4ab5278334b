"""The lateral_law task's configuration: saturation limits and gains files are checked at load, naming the key."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import LATERAL, REPO, fswemu

from bus.schema import ConfigError
from flight_sw.apps.lateral.gains import load_gains
from flight_sw.apps.lateral.task import LIMIT_MAX, LateralLawTask
from tools.scenario import load_scenario

GAINS = REPO / "gains" / "lateral_rho_0.05.json"


def _task(*sets: str) -> LateralLawTask:
    sc = load_scenario(LATERAL, list(sets))
    return LateralLawTask.from_config(sc.resolved["lateral_law"], LATERAL.parent)


@pytest.mark.parametrize("limits", ["[nan, 3.0]", "[3.0, inf]", "[3.2768, 3.0]", "[5.0, 3.0]", "[0.0, 3.0]",
                                    "[-1.0, 3.0]", "[3.0]", "[true, 3.0]"])
def test_limits_must_be_finite_and_within_accel_cmds_full_scale(limits: str) -> None:
    with pytest.raises(ValueError, match=r"\[lateral_law\] limits .*3\.2767"):
        _task(f"lateral_law.limits={limits}")


def test_limits_up_to_full_scale_are_accepted_and_match_the_tunables() -> None:
    t = _task(f"lateral_law.limits=[{LIMIT_MAX}, 0.5]")
    assert t.limits == (LIMIT_MAX, 0.5)
    assert t.tunables()["LAT_LIM_ROLL"].maximum == LIMIT_MAX  # the ground's range is the scenario's


def test_nan_limit_is_refused_by_fswemu_run_in_one_line(tmp_path: Path) -> None:
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "x"), "-q", "--set", "lateral_law.limits=[nan, 3.0]")
    assert r.returncode == 2 and "limits" in r.stderr and "Traceback" not in r.stderr


def _gains(tmp_path: Path, **change: object) -> Path:
    raw = json.loads(GAINS.read_text())
    raw.update(change)
    p = tmp_path / "g.json"
    p.write_text(json.dumps(raw))  # json writes NaN for float('nan'), as a hand-edited file may hold
    return p


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"measurements": 5}, "measurements"),
        ({"measurements": "p r a_y beta_dot"}, "measurements"),
        ({"measurements": ["r", "p", "a_y", "beta_dot"]}, "measurements"),
        ({"controls": None}, "controls"),
        ({"controls": [1, 2]}, "controls"),
        ({"rho_e": math.nan}, "rho_e"),
        ({"rho_g": "0.05"}, "rho_g"),
        ({"rho_r": math.inf}, "rho_r"),
        ({"J_g": -1.0}, "J_g"),
        ({"label": 3}, "label"),
        ({"source": ["x"]}, "source"),
        ({"design_eigenvalues": [[-2.5]]}, "design_eigenvalues"),
        ({"G": [[1, 2, 3, 4], [1, 2, 3, math.nan]]}, "G"),
        ({"G": [[1, 2, 3, 4]]}, "G"),
        ({"N": [[0, 0], [0, 0], [0, 0]]}, "N"),
    ],
)
def test_malformed_gains_files_name_the_file_and_the_key(tmp_path: Path, change: dict[str, object], key: str) -> None:
    p = _gains(tmp_path, **change)
    with pytest.raises(ConfigError, match=rf"g\.json: {key}") as exc:
        load_gains(p)
    assert "\n" not in str(exc.value)


def test_a_well_formed_gains_file_still_loads(tmp_path: Path) -> None:
    g = load_gains(_gains(tmp_path, rho_r=None, label="mine"))
    assert g.label == "mine" and g.rho_g == 0.05 and g.N is not None
    for f in sorted((REPO / "gains").glob("*.json")):
        load_gains(f)  # every committed gains file passes


def test_a_malformed_gains_file_is_refused_by_fswemu_run_in_one_line(tmp_path: Path) -> None:
    p = _gains(tmp_path, measurements=5)
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "x"), "-q", "--set", f"lateral_law.gains={str(p)!r}")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "g.json" in r.stderr and "measurements" in r.stderr
