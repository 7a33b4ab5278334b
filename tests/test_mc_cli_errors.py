"""fswemu mc: bad input is one line and exit 2, said before DIR is touched; options that would be silently ignored
are refused; a new campaign leaves nothing of an old one beside its campaign.json; bad launch_vehicle numbers are
refused at load."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent.parent
MC = REPO / "scenarios" / "launch_mc.toml"


def fswemu(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [x for x in r.stderr.splitlines() if not x.startswith("fswemu: compiled modules not used")]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def old_campaign(d: Path) -> dict[str, str]:
    d.mkdir(parents=True, exist_ok=True)
    files = {
        "campaign.json": '{"seed": 99}\n',
        "cases.csv": "case,seed\n0,1\n",
        "summary.json": "{}\n",
        "dispersion.png": "png",
    }
    for name, text in files.items():
        (d / name).write_text(text)
    return files


@pytest.mark.parametrize("address", ["foo", "tls://127.0.0.1:8786", "dask://127.0.0.1", "dask://127.0.0.1:http"])
def test_a_bad_executor_is_refused_before_dir_is_touched(tmp_path: Path, address: str) -> None:
    out = tmp_path / "o"
    files = old_campaign(out)
    r = fswemu("mc", str(MC), "--runs", "1", "--guidance", "pa", "--executor", address, "--out", str(out))
    one_line_error(r, f"--executor {address}", "dask://HOST:PORT")
    assert {p.name: p.read_text() for p in out.iterdir()} == files  # the old campaign is as it was


def test_an_executor_with_nothing_listening_leaves_dir_alone(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "o"
    files = old_campaign(out)
    r = fswemu("mc", str(MC), "--runs", "1", "--executor", f"dask://127.0.0.1:{port}", "--out", str(out))
    one_line_error(r, "no dask scheduler there")
    assert {p.name: p.read_text() for p in out.iterdir()} == files


def test_a_new_campaign_removes_the_old_summary_and_plot_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped at its first case, the new campaign must not leave the old summary.json and dispersion.png beside
    its own campaign.json."""
    from tools import mc

    out = tmp_path / "o"
    old_campaign(out)

    def boom(job: Any) -> dict[str, Any]:
        raise RuntimeError("a case that raised")

    monkeypatch.setattr(mc, "fly_case", boom)
    with pytest.raises(RuntimeError, match="a case that raised"):
        mc.main_mc(
            MC, out=out, runs=1, modes=["pa"], workers=1, executor=None, seed=None, sets=[],
            error_budget_only=False, rerun_dir=None, case=None, quiet=True,
        )
    assert json.loads((out / "campaign.json").read_text())["runs"] == 1  # the new campaign's
    assert sorted(p.name for p in out.iterdir()) == ["campaign.json", "cases.partial.csv"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "is not JSON"),
        ('{"scenario": "x.toml"}', "has no 'sets'"),
        (
            '{"scenario": "x.toml", "sets": [], "seed": "one", "runs": 1, "modes": ["pa"], "dispersions": []}',
            "campaign.json",
        ),
        ('{"scenario": "x.toml", "sets": [], "seed": 1, "runs": 1, "modes": ["psg"], "dispersions": []}', "modes"),
        ("[1, 2]", "campaign.json"),
    ],
)
def test_a_corrupt_campaign_json_is_one_line(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "campaign.json").write_text(text)
    r = fswemu("mc", "--rerun", str(tmp_path), "--case", "0")
    one_line_error(r, f"{tmp_path} is not a valid campaign (", message)


def test_a_cases_csv_without_case_numbers_is_one_line(tmp_path: Path) -> None:
    manifest = {"scenario": str(MC), "sets": [], "seed": 1, "runs": 1, "modes": ["pa"], "dispersions": []}
    (tmp_path / "campaign.json").write_text(json.dumps(manifest))
    (tmp_path / "cases.csv").write_text("seed,guidance\n1,pa\n")
    one_line_error(fswemu("mc", "--rerun", str(tmp_path), "--case", "0"), "is not a valid campaign (cases.csv")


@pytest.mark.parametrize(
    ("rows", "says"), [([0, 1, 2], "(it has cases 0 to 2)"), ([0, 2], "(it has cases 0, 2)"), ([], "(it has no rows)")]
)
def test_a_rerun_of_a_case_the_campaign_lacks_says_which_it_has(tmp_path: Path, rows: list[int], says: str) -> None:
    manifest = {"scenario": str(MC), "sets": [], "seed": 1, "runs": 3, "modes": ["pa"], "dispersions": []}
    (tmp_path / "campaign.json").write_text(json.dumps(manifest))
    (tmp_path / "cases.csv").write_text("case,seed,guidance\n" + "".join(f"{k},1,pa\n" for k in rows))
    one_line_error(fswemu("mc", "--rerun", str(tmp_path), "--case", "7"), "cases.csv has no case 7 " + says)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--case", "3"], "--case 3 is for --rerun DIR"),
        (["--error-budget", "--runs", "5"], "--runs 5 has no meaning with --error-budget"),
        (["--executor", "dask://127.0.0.1:8786", "--workers", "N"], "--workers N with --executor"),
    ],
)
def test_options_that_would_be_ignored_are_refused(tmp_path: Path, args: list[str], message: str) -> None:
    from tools.mc import default_workers

    n = str(default_workers())  # the CPU count, the default: given, it is still an option the cluster ignores
    args, message = [n if a == "N" else a for a in args], message.replace("N", n)
    out = tmp_path / "o"
    r = fswemu("mc", str(MC), *args, "--out", str(out))
    one_line_error(r, message)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        # a command-line value is named as typed, not as the [mc] key it overrides
        (["--runs", "0"], "--runs 0: at least one run"),
        (["--runs", "1000001"], "--runs 1000001: at most 1_000_000 runs"),  # used to fill the memory, then raise
        (["--seed", "-1"], "--seed -1: must be in [0, 2^31)"),
        (["--guidance", "psg"], "--guidance 'psg': not one of"),
        (["--set", "mc.runs=0"], "runs = 0 is below the minimum 1 (set with --set mc.runs)"),
        # the plant is built as fswemu run builds it, before the workers: not one traceback per case
        (["--set", "launch_vehicle.data='nosuch.toml'"], "nosuch.toml: launch-vehicle data file not found"),
    ],
)
def test_bad_campaign_values_are_refused_before_dir_is_touched(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "o"
    one_line_error(fswemu("mc", str(MC), "--guidance", "pa", *args, "--out", str(out)), message)
    assert not out.exists()


@pytest.mark.parametrize("out", ["/proc/nosuch/o", "FILE/o", "FILE"])
def test_an_out_that_cannot_be_written_names_the_option(tmp_path: Path, out: str) -> None:
    (tmp_path / "f").write_text("")
    out = out.replace("FILE", str(tmp_path / "f"))
    r = fswemu("mc", str(MC), "--runs", "1", "--guidance", "pa", "--out", out)
    one_line_error(r, f"fswemu mc: {out}", "cannot write the campaign there (--out)")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([str(MC)], "a SCENARIO"),
        (["--seed", "3"], "--seed"),
        (["--set", "launch_vehicle.cd_factor=1.1"], "--set"),
        (["--runs", "4"], "--runs"),
        (["--error-budget"], "--error-budget"),
    ],
)
def test_rerun_refuses_what_it_would_ignore(tmp_path: Path, args: list[str], message: str) -> None:
    r = fswemu("mc", "--rerun", str(tmp_path), "--case", "0", *args)
    one_line_error(r, "--rerun DIR re-flies a case exactly as DIR/campaign.json recorded it", message)


def test_rerun_refuses_an_unknown_guidance_mode(tmp_path: Path) -> None:
    manifest = {"scenario": str(MC), "sets": [], "seed": 1, "runs": 1, "modes": ["pa"], "dispersions": []}
    (tmp_path / "campaign.json").write_text(json.dumps(manifest))
    one_line_error(fswemu("mc", "--rerun", str(tmp_path), "--case", "0", "--guidance", "psg"), "--guidance 'psg'")


# -- launch_vehicle numbers refused at load -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("stage4_misalignment_rad", [math.nan, 0.0], "element 0 (nan) is not a finite number"),
        ("stage4_misalignment_rad", [0.0, math.inf], "element 1 (inf) is not a finite number"),
        ("stage4_misalignment_rad", [0.0, 2.0], "beyond +/-0.35 rad"),
        ("stage3_attitude_error_rad", 100.0, "above the maximum 0.35"),
        ("stage3_attitude_error_rad", math.nan, "not a finite number"),
    ],
)
def test_launch_vehicle_angles_must_be_finite_and_small(key: str, value: Any, message: str) -> None:
    from bus.schema import ConfigError, validate_section
    from sim_plant.launch_vehicle.model import SECTION

    with pytest.raises(ConfigError, match=message.replace("+", r"\+").replace("(", r"\(").replace(")", r"\)")):
        validate_section({key: value}, SECTION, "[launch_vehicle]")


def test_a_nan_misalignment_is_refused_before_the_campaign(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = fswemu(
        "mc", str(MC), "--runs", "1", "--guidance", "pa", "--set", "launch_vehicle.stage4_misalignment_rad=[nan, 0.0]",
        "--out", str(out),
    )
    one_line_error(r, "stage4_misalignment_rad", "not a finite number")
    assert not out.exists()


@pytest.mark.parametrize(
    "args",
    [
        ["design", "launch", "--out", ""],  # used to mean: write the tracked mission file
        ["mc", str(MC), "--out", ""],
        ["mc", "", "--out", "x"],
        ["mc", "--rerun", "", "--case", "0"],
        ["run", "scenarios/lateral.toml", "--out", ""],
    ],
)
def test_an_empty_path_option_is_refused_not_taken_for_a_default(args: list[str]) -> None:
    r = fswemu(*args)
    assert r.returncode == 2 and "an empty path" in r.stderr and "Traceback" not in r.stderr
