"""fswemu mc: the campaign files, same seeds across modes, --rerun bit for bit, local and dask workers,
the error budget, and clear errors for a bad [mc] section."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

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


@pytest.mark.parametrize(("workers", "where"), [("1", "on this process"), ("2", "on 2 local workers")])
def test_rerun_flies_its_modes_on_the_workers_asked(campaign: Path, workers: str, where: str) -> None:
    """--rerun used to fly its modes one after the other in this process, whatever --workers said."""
    r = fswemu("mc", "--rerun", str(campaign), "--case", "0", "--workers", workers)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"re-flying case 0 in 2 mode(s) {where}" in r.stderr
    assert r.stdout.count("identical to cases.csv, bit for bit") == 2


def test_a_campaign_draws_its_cases_as_the_workers_take_them(monkeypatch: pytest.MonkeyPatch) -> None:
    """A huge campaign must not build (and submit) every case before the first flies: it filled the memory."""
    import concurrent.futures as cf

    from tools import mc

    c = load_campaign(MC, runs=1, modes=["pa"])
    job = jobs(c)[0]
    drawn: list[int] = []
    seen_at_first_row: list[int] = []

    def endless() -> Any:
        for k in range(10**9):
            if k == 1000:  # stands for the memory filling up
                raise AssertionError("the whole campaign was drawn before its first row came back")
            drawn.append(k)
            yield job

    monkeypatch.setattr(mc, "fly_case", lambda j: {"case": j.case, "guidance": j.mode})
    w = mc.Workers(1)
    w.workers = 2
    w.ex = cf.ThreadPoolExecutor(max_workers=2)
    try:
        rows = w.rows(endless())
        for _ in range(50):
            next(rows)
            seen_at_first_row.append(len(drawn))
    finally:
        w.ex.shutdown(cancel_futures=True)
    window = 2 * 2 + 2
    assert seen_at_first_row[0] <= window  # it was all 10**9 (or the memory) before the first row
    assert seen_at_first_row[-1] <= 50 + window  # and it stays a window ahead of what has flown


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
    timing = json.loads((out / "summary.json").read_text())["timing"]
    assert (timing["workers"], timing["executor"]) == (1, address)  # the cluster's one thread, not this host's CPUs
    assert "on the dask cluster (1 threads)" in r.stdout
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


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (a campaign's local workers)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _kill_left_behind(pids: list[int]) -> None:
    """Never leave a worker behind, whatever happened (one orphaned by its parent included)."""
    import os
    import signal

    from conftest import alive

    for w in pids:
        if alive(w):
            os.kill(w, signal.SIGKILL)

def _campaign_under_way(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, list[int]]:
    """A 20-run campaign on two local workers, started as a user would, once a row is written and both workers
    are up: (the main process, its cases.partial.csv, the workers' pids)."""
    from conftest import start_fswemu, stop, wait_for

    partial = tmp_path / "o" / "cases.partial.csv"
    args = ("--runs", "20", "--guidance", "pa", "--workers", "2", "--out", str(partial.parent))
    proc = start_fswemu("mc", str(MC), *args)
    try:
        wait_for(lambda: partial.exists() and len(partial.read_text().splitlines()) >= 2, 120, "a finished row")
        workers = wait_for(lambda: _children(proc.pid) if len(_children(proc.pid)) >= 2 else None, 30, "2 workers")
    except BaseException:
        stop(proc)
        raise
    return proc, partial, list(workers)



@pytest.mark.parametrize(("signame", "code"), [("SIGTERM", 143), ("SIGHUP", 129)])
def test_sigterm_stops_the_campaign_and_ends_its_workers(tmp_path: Path, signame: str, code: int) -> None:
    """A signal to the main process alone (systemd, a batch system): the workers end with it, the rows stay."""
    import os
    import signal

    from conftest import alive, stop, wait_for

    proc, partial, workers = _campaign_under_way(tmp_path)
    try:
        os.kill(proc.pid, getattr(signal, signame))  # the main process only
        _, err = proc.communicate(timeout=60)  # only against a hang
    finally:
        _kill_left_behind(workers)
        stop(proc)
    assert proc.returncode == code, err
    wait_for(lambda: not any(alive(w) for w in workers), 30, "the workers to end")
    assert "stopped after " in err and f"of 20 runs; their rows are in {partial}" in err and "Traceback" not in err
    rows = list(csv.DictReader(partial.open()))
    assert 1 <= len(rows) < 20 and all(r["apogee_km"] for r in rows)
    assert not (partial.parent / "cases.csv").exists()


# A plant sub-step of 10 us makes one case fly for a quarter of an hour or more: a campaign that let its workers
# finish the cases they fly would outlast the (generous) hang guard many times over, one that ends them does not.
ENDLESS_CASES = ("--set", "plant.max_step_ms=0.01")


@pytest.mark.parametrize(("signame", "to_group", "code"), [("SIGINT", True, 130), ("SIGTERM", False, 143)])
def test_a_stop_ends_the_workers_in_the_middle_of_their_cases(
    tmp_path: Path, signame: str, to_group: bool, code: int
) -> None:
    """Ctrl-C (the whole group: the workers ignore it and the parent ends them) or SIGTERM to the main process:
    the cases in flight are not flown to their end, nor the ones queued after them."""
    import os
    import signal

    from conftest import alive, start_fswemu, stop, wait_for

    partial = tmp_path / "o" / "cases.partial.csv"
    args = ("--runs", "20", "--guidance", "pa", "--workers", "2", *ENDLESS_CASES, "--out", str(partial.parent))
    proc = start_fswemu("mc", str(MC), *args)
    workers: list[int] = []
    try:
        wait_for(partial.exists, 120, "the campaign to start")
        two = wait_for(lambda: _children(proc.pid) if len(_children(proc.pid)) >= 2 else None, 60, "2 workers")
        workers = list(two)
        sig = getattr(signal, signame)
        if to_group:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        try:
            _, err = proc.communicate(timeout=120)  # a case in flight would take 15 min and more
        except subprocess.TimeoutExpired:
            pytest.fail(f"{signame}: the campaign went on flying its cases instead of stopping")
    finally:
        _kill_left_behind(workers)
        stop(proc)
    assert proc.returncode == code, err
    wait_for(lambda: not any(alive(w) for w in workers), 30, "the workers to end")
    assert "stopped after 0 of 20 runs" in err and "Traceback" not in err
    assert partial.read_text().splitlines()[0].startswith("case,")  # the header, no row: no case was finished
    assert not (partial.parent / "cases.csv").exists()


def test_a_dask_cluster_that_loses_its_only_worker_stops_the_campaign(tmp_path: Path) -> None:
    """docs/launch.md: a lost dask worker stops the campaign, keeping its rows (it used to wait for ever)."""
    distributed = pytest.importorskip("distributed")

    from conftest import stop, wait_for

    out = tmp_path / "o"
    partial = out / "cases.partial.csv"
    code = (  # the CLI, with the no-worker wait shortened from 30 s
        "import sys, tools.mc as m; m.DASK_NO_WORKERS_S = 3.0; from tools.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        args = ["mc", str(MC), "--runs", "3", "--guidance", "pa", "--executor", address, "--out", str(out)]
        proc = subprocess.Popen(
            [sys.executable, "-c", code, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            wait_for(lambda: partial.exists() and len(partial.read_text().splitlines()) >= 2, 120, "a finished row")
            cluster.scale(0)  # its only worker goes
            _, err = proc.communicate(timeout=120)  # only against a hang: it used to wait for ever
        finally:
            stop(proc)
    assert proc.returncode == 1, err
    assert "the dask cluster has had no workers for 3 s" in err and "Traceback" not in err
    assert len([x for x in err.splitlines() if "stopped after" in x]) == 1  # said once, in one line
    assert "of 3 runs" in err and str(partial) in err
    rows = list(csv.DictReader(partial.open()))
    assert 1 <= len(rows) < 3 and not (out / "cases.csv").exists()


@pytest.fixture(scope="module")
def one_pa_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """One case in mode pa alone (no mode none): case 0 aims at an alternate altitude (~780 km)."""
    out = tmp_path_factory.mktemp("mc_pa")
    r = fswemu("mc", str(MC), "--runs", "1", "--guidance", "pa", "--workers", "1", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    return out, r


def test_pa_alternate_altitude_is_reported(one_pa_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, _ = one_pa_run
    row = rows_of(out / "cases.csv")[0]
    assert abs(float(row["target_alt_km"]) - 750.0) > 1.0  # PA aimed elsewhere...
    assert row["alternate_altitude"] == "1"  # ...and says so
    s = json.loads((out / "summary.json").read_text())
    assert s["modes"]["pa"]["alternate_altitude"] == 1
    assert s["modes"]["pa"]["pa_not_converged"] == 0


def test_summary_target_is_the_missions_and_one_run_has_no_sigma(
    one_pa_run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, r = one_pa_run
    s = json.loads((out / "summary.json").read_text())
    assert s["target_alt_km"] == 750.0  # the mission's, not case 0's alternate
    m = s["modes"]["pa"]
    assert m["apogee_km"]["n"] == 1 and m["apogee_km"]["mean"] is not None
    assert m["apogee_km"]["sigma"] is None and m["apogee_km"]["three_sigma"] is None  # undefined for one sample
    line = next(x for x in r.stdout.splitlines() if x.startswith("pa "))
    assert "+/- -" in line and "+/- 0.0" not in line


def test_a_flight_that_does_not_reach_orbit_is_counted_and_said(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = fswemu(
        "mc", str(MC), "--runs", "1", "--guidance", "pa", "--workers", "1", "--set", "scenario.duration_s=150",
        "--out", str(out), "-q",
    )
    assert r.returncode == 0, r.stderr
    row = rows_of(out / "cases.csv")[0]
    assert row["reached_orbit"] == "0"
    s = json.loads((out / "summary.json").read_text())
    m = s["modes"]["pa"]
    assert (m["runs"], m["reached_orbit"], m["not_in_orbit"]) == (1, 0, 1)
    assert m["apogee_km"]["n"] == 0 and m["apogee_km"]["mean"] is None  # statistics over cases in orbit only
    assert "reached orbit" in s["statistics_over"]
    assert "warning: 1 of 1 pa cases did not reach orbit" in r.stderr


def test_progress_names_the_budget_item_and_fits_the_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    import io
    import os

    from tools.mc import Progress

    err = io.StringIO()
    err.isatty = lambda: True  # type: ignore[method-assign]
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr("shutil.get_terminal_size", lambda *a: os.terminal_size((60, 24)))
    bar = Progress(1000, enabled=True)
    bar.tick({"case": -1, "guidance": "pa+psg", "tag": "+cd_factor"})
    text = err.getvalue()
    assert text.startswith("\r") and text.endswith("\033[K")
    line = text[1 : -len("\033[K")]
    assert len(line) <= 59  # one column short of the terminal: no wrap, so \r redraws the whole line
    bar2 = Progress(3, enabled=True)
    monkeypatch.setattr("shutil.get_terminal_size", lambda *a: os.terminal_size((200, 24)))
    err.truncate(0)
    err.seek(0)
    bar2.tick({"case": -1, "guidance": "pa", "tag": "+cd_factor"})
    assert "last: +cd_factor pa" in err.getvalue() and "case -1" not in err.getvalue()


def _saved_figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figs: list[Any] = []
    real = Figure.savefig

    def keep(self: Any, *a: Any, **kw: Any) -> None:
        real(self, *a, **kw)
        title = self._suptitle.get_window_extent(self.canvas.get_renderer()) if self._suptitle else None
        figs.append((self, title))  # measured as drawn (the canvas goes with plt.close)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figs


def test_one_mode_dispersion_title_fits_and_budget_bars_do_not_overlap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tools.mc import plot_budget, plot_dispersion

    figs = _saved_figures(monkeypatch)
    c = load_campaign(MC, runs=2, modes=["pa"])
    rows = [
        {"guidance": "pa", "reached_orbit": True, "apogee_km": 760.0 + i, "perigee_km": 740.0 + i, "a_km": 7128.0}
        | {"e": 1e-3}
        for i in range(2)
    ]
    plot_dispersion(tmp_path / "d.png", c, rows, 750.0)
    fig, box = figs[-1]
    page = fig.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and box.y1 <= page.y1  # the title is inside the figure

    c3 = load_campaign(MC, runs=1, modes=["none", "pa", "pa+psg"])
    table = [
        {"source": d.column, "sign": sign, "guidance": m, "d_apogee_km": 5.0, "d_perigee_km": -5.0}
        for d in c3.dispersions
        for sign in ("+3sigma", "-3sigma")
        for m in c3.modes
    ]
    plot_budget(tmp_path / "b.png", c3, table)
    ax = figs[-1][0].axes[0]
    spans = sorted((p.get_y(), p.get_y() + p.get_height()) for p in ax.patches)
    assert len(spans) == len(table)
    import itertools

    for (_, hi), (lo, _) in itertools.pairwise(spans):
        assert lo >= hi - 1e-9  # no two bars (+3 sigma and -3 sigma of one mode included) share a y


def test_summary_counts_pas_that_did_not_converge_and_cases_not_in_orbit() -> None:
    from tools.mc import summarise

    c = load_campaign(MC, runs=3, modes=["pa"])

    def row(k: int, converged: bool, orbit: bool) -> dict[str, Any]:
        r: dict[str, Any] = {"case": k, "guidance": "pa", "pa_converged": converged, "reached_orbit": orbit}
        r.update({e: 750.0 + k for e in ("a_km", "e", "i_deg", "apogee_km", "perigee_km", "coast_apogee_km")})
        return r | {"target_alt_km": 750.0, "alternate_altitude": False, "wall_s": 1.0, "cpu_s": 1.0}

    s = summarise(c, [row(0, True, True), row(1, False, True), row(2, True, False)], 3.0, 1)
    m = s["modes"]["pa"]
    assert m["pa_not_converged"] == 1
    assert (m["runs"], m["reached_orbit"], m["not_in_orbit"]) == (3, 2, 1)
    assert m["apogee_km"]["n"] == 2 and m["apogee_km"]["max"] == 751.0  # case 2 (not in orbit) left out
