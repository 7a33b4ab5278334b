"""fswemu mc: the campaign files, same seeds across modes, --rerun bit for bit, local and dask workers,
the error budget, and clear errors for a bad [mc] section."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.mc import MODES, TIMING_COLUMNS, Campaign, Dispersion, columns, draw, jobs, load_campaign, run_jobs

REPO = Path(__file__).resolve().parent.parent
MC = REPO / "scenarios" / "launch_mc.toml"
REQUIRED = ("seed", "apogee_km", "perigee_km", "a_km", "e", "i_deg", "coast_apogee_km", "target_alt_km")
DISPERSED = (
    "cd_factor",
    "impulse_factor_stage1",
    "impulse_factor_stage2",
    "mass_factor",
    "stage4_misalignment_rad_0",
    "stage4_misalignment_rad_1",
)


def fswemu(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mc")
    r = fswemu("mc", str(MC), "--runs", "2", "--guidance", "none,pa+psg", "--workers", "1", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    assert "sigma(coast apogee - target)" in r.stdout
    return out


def test_cases_csv_has_the_named_columns_and_same_seeds_across_modes(campaign: Path) -> None:
    rows = rows_of(campaign / "cases.csv")
    assert len(rows) == 4
    assert not (campaign / "cases.partial.csv").exists()  # kept only while flying, or when stopped
    for k in (*REQUIRED, *DISPERSED, "guidance", "case"):
        assert k in rows[0], k
    by_case: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_case.setdefault(r["case"], []).append(r)
    for case_rows in by_case.values():
        assert [r["guidance"] for r in case_rows] == ["none", "pa+psg"]
        assert len({r["seed"] for r in case_rows}) == 1
        for k in DISPERSED:  # the same vehicle in every mode
            assert len({r[k] for r in case_rows}) == 1
    assert rows[0]["seed"] != rows[2]["seed"] and rows[0]["mass_factor"] != rows[2]["mass_factor"]
    for r in rows:
        assert 300.0 < float(r["perigee_km"]) <= float(r["apogee_km"]) < 2000.0
        assert float(r["target_alt_km"]) > 0.0


def test_summary_json_per_mode_statistics(campaign: Path) -> None:
    s = json.loads((campaign / "summary.json").read_text())
    assert set(s["modes"]) == {"none", "pa+psg"}
    rows = rows_of(campaign / "cases.csv")
    for mode, m in s["modes"].items():
        assert m["runs"] == 2
        for k in ("a_km", "e", "i_deg", "apogee_km", "perigee_km"):
            vals = np.array([float(r[k]) for r in rows if r["guidance"] == mode])
            assert m[k]["mean"] == pytest.approx(vals.mean(), rel=1e-12)
            assert m[k]["sigma"] == pytest.approx(vals.std(ddof=1), rel=1e-9)
            assert m[k]["three_sigma"] == pytest.approx(3 * m[k]["sigma"], rel=1e-12)
    assert s["timing"]["runs"] == 4 and s["timing"]["runs_per_core_hour"] > 0
    png = (campaign / "dispersion.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_rerun_reproduces_a_case_bit_for_bit(campaign: Path) -> None:
    r = fswemu("mc", "--rerun", str(campaign), "--case", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("identical to cases.csv, bit for bit") == 2
    assert "fswemu run" in r.stdout  # how to fly it again with full logging


def test_rerun_reports_a_difference(campaign: Path, tmp_path: Path) -> None:
    """The comparison can fail: a tampered row is caught, column named."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "campaign.json").write_text((campaign / "campaign.json").read_text())
    rows = rows_of(campaign / "cases.csv")
    rows[1]["perigee_km"] = repr(float(rows[1]["perigee_km"]) + 1e-9)
    with (bad / "cases.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    r = fswemu("mc", "--rerun", str(bad), "--case", "0", "--guidance", "pa+psg")
    assert r.returncode == 1
    assert "DIFFERS in perigee_km" in r.stdout


def test_local_workers_give_the_serial_rows(campaign: Path) -> None:
    c = load_campaign(MC, runs=2, modes=["none", "pa+psg"])
    got = {(r["case"], r["guidance"]): r for r in run_jobs(jobs(c), workers=2, progress=False)}
    want = rows_of(campaign / "cases.csv")
    cols = [k for k in columns(c) if k not in TIMING_COLUMNS]
    from tools.mc import _cell

    for w in want:
        g = got[(int(w["case"]), w["guidance"])]
        assert [_cell(g.get(k)) for k in cols] == [w[k] for k in cols]


def test_dask_local_cluster_executor(campaign: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        out = tmp_path / "dask"
        r = fswemu("mc", str(MC), "--runs", "1", "--guidance", "pa+psg", "--executor", address, "--out", str(out), "-q")
        assert r.returncode == 0, r.stderr
    got = rows_of(out / "cases.csv")
    want = [w for w in rows_of(campaign / "cases.csv") if w["case"] == "0" and w["guidance"] == "pa+psg"]
    assert len(got) == 1
    for k in got[0]:
        if k not in TIMING_COLUMNS:
            assert got[0][k] == want[0][k], k


def test_draws_have_the_asked_three_sigma() -> None:
    c = Campaign(
        MC,
        (),
        3,
        4000,
        MODES,
        (Dispersion("launch_vehicle.cd_factor", None, 1.0, 0.1), Dispersion("a.b", 1, 0.0, 0.03)),
    )
    cd = np.array([draw(c, k)["cd_factor"] for k in range(c.runs)])
    b = np.array([draw(c, k)["b_1"] for k in range(c.runs)])
    assert cd.mean() == pytest.approx(1.0, abs=3 * 0.1 / 3 / np.sqrt(c.runs) * 3)
    assert 3 * cd.std(ddof=1) == pytest.approx(0.1, rel=0.05)
    assert 3 * b.std(ddof=1) == pytest.approx(0.03, rel=0.05)
    assert abs(np.corrcoef(cd, b)[0, 1]) < 0.06  # independent sources
    assert draw(c, 17) == draw(c, 17)  # a case is its seed


def test_error_budget(tmp_path: Path) -> None:
    scn = tmp_path / "budget.toml"
    text = MC.read_text().split("[mc]")[0].replace('"../', f'"{REPO}/')
    scn.write_text(text + '[mc]\nguidance = ["pa+psg"]\n[mc.dispersions]\n"launch_vehicle.cd_factor" = 0.1\n')
    out = tmp_path / "eb"
    # a campaign first, in the same DIR: the error budget (another seed) must leave what its --rerun needs
    r = fswemu("mc", str(scn), "--runs", "1", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    manifest = (out / "campaign.json").read_text()
    r = fswemu("mc", str(scn), "--error-budget", "--seed", "7", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    assert (out / "campaign.json").read_text() == manifest and (out / "cases.csv").exists()
    assert not (out / "error_budget.partial.csv").exists()  # replaced by the finished table
    eb = json.loads((out / "error_budget.json").read_text())
    assert eb["campaign"]["seed"] == 7 and [x["source"] for x in eb["rows"]] == ["cd_factor", "cd_factor"]
    r = fswemu("mc", "--rerun", str(out), "--case", "0")
    assert r.returncode == 0 and "identical to cases.csv, bit for bit" in r.stdout, r.stdout + r.stderr
    rows = rows_of(out / "error_budget.csv")
    assert [(x["source"], x["sign"], x["guidance"]) for x in rows] == [
        ("cd_factor", "+3sigma", "pa+psg"),
        ("cd_factor", "-3sigma", "pa+psg"),
    ]
    plus, minus = (float(x["d_apogee_km"]) for x in rows)
    assert plus != 0.0 and minus != 0.0 and plus * minus < 0  # more drag, less energy, and the reverse
    assert (out / "error_budget.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("mc", "message"),
    [
        ('[mc.dispersions]\n"launch_vehicle.cd_fator" = 0.1\n', "has no key 'cd_fator'"),
        ('[mc.dispersions]\n"launch_vehicle.cd_factor" = -0.1\n', "is negative"),
        ('[mc.dispersions]\n"nosuch.cd_factor" = 0.1\n', "no [nosuch] section"),
        ('[mc.dispersions]\n"launch_vehicle.stage4_misalignment_rad" = 0.1\n', "not a finite number"),
        ('[mc]\nguidance = ["pa", "psg"]\n', "'psg': not one of"),
    ],
)
def test_bad_mc_section_is_refused_clearly(tmp_path: Path, mc: str, message: str) -> None:
    scn = tmp_path / "bad.toml"
    text = MC.read_text().split("[mc]")[0].replace('"../', f'"{REPO}/')
    scn.write_text(text + mc)
    r = fswemu("mc", str(scn), "--runs", "1", "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2
    assert message in r.stderr and "bad.toml" in r.stderr


def test_a_scenario_without_a_launch_vehicle_is_refused_before_any_worker_starts(tmp_path: Path) -> None:
    r = fswemu("mc", str(REPO / "scenarios" / "lateral.toml"), "--runs", "2", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "lateral.toml: [plant] models = ['aircraft']" in r.stderr and "launch_vehicle" in r.stderr
    assert "runs on" not in r.stderr  # the campaign did not start
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("value", "message"), [("0", "0: at least one worker"), ("two", "'two' is not a whole number")]
)
def test_workers_must_be_a_positive_count(tmp_path: Path, value: str, message: str) -> None:
    r = fswemu("mc", str(MC), "--runs", "1", "--workers", value, "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert f"argument --workers: {message}" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_stopped_campaign_keeps_the_rows_it_finished(tmp_path: Path, workers: str) -> None:
    import os
    import signal

    from conftest import start_fswemu, stop, wait_for

    out = tmp_path / "o"
    partial = out / "cases.partial.csv"
    out.mkdir()
    (out / "cases.csv").write_text("case,seed\n0,1\n")  # an earlier campaign's: it must not survive to mislead
    proc = start_fswemu("mc", str(MC), "--runs", "20", "--guidance", "pa", "--workers", workers, "--out", str(out))
    try:
        wait_for(lambda: partial.exists() and len(partial.read_text().splitlines()) >= 3, 120, "two finished rows")
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C at the terminal: the whole group
        _, err = proc.communicate(timeout=60)
    finally:
        stop(proc)
    assert proc.returncode == 130
    rows = list(csv.DictReader(partial.open()))
    assert 2 <= len(rows) < 20 and {r["guidance"] for r in rows} == {"pa"}
    assert all(r["apogee_km"] for r in rows)  # complete rows, not a torn last line
    assert f"of 20 runs; their rows are in {partial}" in err
    assert not (out / "cases.csv").exists()
    if workers == "1":  # a kept row re-runs like any other (once is enough)
        r = fswemu("mc", "--rerun", str(out), "--case", rows[0]["case"], timeout=120)
        assert r.returncode == 0, r.stderr
        assert "identical to cases.partial.csv, bit for bit" in r.stdout


def test_a_stopped_error_budget_keeps_the_cases_it_flew(tmp_path: Path) -> None:
    import os
    import signal

    from conftest import start_fswemu, stop, wait_for

    out = tmp_path / "o"
    partial = out / "error_budget.partial.csv"
    out.mkdir()
    (out / "error_budget.csv").write_text("source,sign\n")  # an earlier budget's: it must not survive to mislead
    proc = start_fswemu("mc", str(MC), "--error-budget", "--workers", "1", "--out", str(out))
    try:
        wait_for(lambda: partial.exists() and len(partial.read_text().splitlines()) >= 3, 120, "two flown cases")
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        stop(proc)
    assert proc.returncode == 130
    rows = list(csv.DictReader(partial.open()))
    assert len(rows) >= 2 and rows[0]["tag"] == "nominal" and all(r["apogee_km"] for r in rows)
    assert f"runs; their rows are in {partial}" in err
    assert not (out / "error_budget.csv").exists() and not (out / "campaign.json").exists()


def test_an_executor_address_that_is_no_dask_scheduler_is_refused_in_seconds(tmp_path: Path) -> None:
    import socket
    import threading

    # something listening that is not a scheduler (the dashboard's HTTP port, say): dask's client would wait
    # for ever on it, whatever its timeout
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    conns: list[socket.socket] = []
    threading.Thread(target=lambda: conns.append(srv.accept()[0]), daemon=True).start()
    try:
        r = fswemu("mc", str(MC), "--runs", "1", "--executor", f"dask://127.0.0.1:{port}", "--out", str(tmp_path / "o"),
                   timeout=60)
    finally:
        for c in conns:
            c.close()
        srv.close()
    assert r.returncode == 2 and "not a dask scheduler (no dask handshake in 5 s" in r.stderr
    assert "runs on" not in r.stderr  # refused before the campaign started
