"""fswemu design lateral from the command line: Table 1, Fig. 1, gains files, model files, errors."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, fswemu

from tools.design_lateral import PAPER_GAINS, TABLE1


def test_sweep_json_reproduces_table1() -> None:
    r = fswemu("design", "lateral", "--sweep", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 10
    for row, (re_, rg, je, jg) in zip(rows, TABLE1, strict=True):
        assert set(row) >= {"G", "J_e", "J_g", "closed_loop_eigenvalues", "rho_e", "rho_g"}
        assert (row["rho_e"], row["rho_g"]) == (re_, rg)
        assert row["J_e"] == pytest.approx(je, rel=1e-3, abs=1e-4)
        assert row["J_g"] == pytest.approx(jg, rel=1e-3)
        eigs = [complex(a, b) for a, b in row["closed_loop_eigenvalues"]]
        for want in (-0.005, -2.5, complex(-1.5, 1.5), complex(-1.5, -1.5)):
            assert min(abs(e - want) for e in eigs) < 1e-9
    by_ratio = {row["rho_g"] / row["rho_e"]: row for row in rows}
    for ratio, paper in PAPER_GAINS.items():
        got = next(v for k, v in by_ratio.items() if np.isclose(k, ratio, rtol=1e-9, atol=0))
        assert np.max(np.abs(np.array(got["G"]) - np.array(paper))) < 2e-3


def test_sweep_text_and_plot(tmp_path: Path) -> None:
    png = tmp_path / "fig1.png"
    r = fswemu("design", "lateral", "--sweep", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "Table 1" in r.stdout and "J_g note" in r.stdout and "search:" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_single_point_json_and_rho_r_default() -> None:
    r = fswemu("design", "lateral", "--rho-g", "0.05", "--json")
    d = json.loads(r.stdout)
    assert d["rho_e"] == 1.0 and d["rho_g"] == 0.05 and d["rho_r"] == 100.0
    assert d["J_g"] == pytest.approx(22.69, rel=1e-3)
    r2 = fswemu("design", "lateral", "--rho-g", "0.05", "--rho-r", "1e6", "--json")
    assert json.loads(r2.stdout)["rho_r"] == 1e6


@pytest.mark.parametrize(("ratio", "args"), [(0.0, []), (0.05, ["--rho-g", "0.05"]),
                                             (1e5, ["--rho-e", "1e-5", "--rho-g", "1"])])
def test_committed_gains_files_are_the_tools_output(tmp_path: Path, ratio: float, args: list[str]) -> None:
    from flight_sw.apps.lateral.task import design_file

    out = tmp_path / "g.json"
    r = fswemu("design", "lateral", *args, "--out", str(out))
    assert r.returncode == 0, r.stderr
    fresh = json.loads(out.read_text())
    committed = json.loads((REPO / "gains" / design_file(ratio)).read_text())
    # Equal to the optimiser's precision, not bit for bit: BFGS stops at a scaled gradient of 1e-10, and where
    # inside that the minimum lands depends on the BLAS kernels numpy's OpenBLAS picks for the CPU. The files
    # were made with its SkylakeX kernels (OPENBLAS_CORETYPE=SkylakeX reproduces them exactly); its Haswell
    # and Zen kernels end 4.6e-9 (this one) and 1.9e-9 (rho 1e5) away, out of gains of 5.2 and 1.5.
    assert np.max(np.abs(np.array(fresh["G"]) - np.array(committed["G"]))) < 1e-7
    assert committed["N"] == fresh["N"] and committed["rho_g"] == fresh["rho_g"]


def test_model_file_and_fewer_measurements_than_states(tmp_path: Path) -> None:
    raw = json.loads((REPO / "sim_plant" / "aircraft" / "lateral_note.json").read_text())
    # Drop the beta_dot measurement: l = 3 < n = 4, so three eigenvalues are assigned.
    raw["M"], raw["N"] = raw["M"][:3], raw["N"][:3]
    raw["eigenvalues"] = [-2.5, [-1.5, 1.5], [-1.5, -1.5]]
    raw["desired_eigenvectors"] = [row[1:] for row in raw["desired_eigenvectors"]]
    model = tmp_path / "l3.json"
    model.write_text(json.dumps(raw))
    r = fswemu("design", "lateral", str(model), "--rho-g", "0.1")
    assert r.returncode == 0, r.stderr
    assert "only 3 eigenvalues are assigned" in r.stdout
    rj = json.loads(fswemu("design", "lateral", str(model), "--rho-g", "0.1", "--json").stdout)
    assert rj["assigned_eigenvalues"] == 3 and np.array(rj["G"]).shape == (2, 3)
    eigs = [complex(a, b) for a, b in rj["closed_loop_eigenvalues"]]
    for want in (-2.5, complex(-1.5, 1.5), complex(-1.5, -1.5)):
        assert min(abs(e - want) for e in eigs) < 1e-9
    # another aircraft's sweep is not set beside the note's Table 1 and printed gains
    r = fswemu("design", "lateral", str(model), "--sweep", timeout=300)
    assert r.returncode == 0, r.stderr
    assert "designs over rho_g/rho_e" in r.stdout and "J_e note" not in r.stdout and "Table 1" not in r.stdout
    assert "the note's printed matrix" not in r.stdout


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"A": [[1]]}', "missing key 'B'"),
        (None, "model file not found"),
    ],
)
def test_bad_model_files(tmp_path: Path, content: str | None, message: str) -> None:
    f = tmp_path / "m.json"
    if content is not None:
        f.write_text(content)
    r = fswemu("design", "lateral", str(f))
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr and "m.json" in r.stderr


def test_sampled_loop_table() -> None:
    r = fswemu("design", "lateral", "--rho-g", "0.05", "--sampled", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)  # one JSON document: the design and its sampled loop
    assert doc["design"]["rho_g"] == 0.05 and doc["sampled"]["rho_g"] == 0.05
    rows = doc["sampled"]["rows"]
    by_rate = {row["rate_hz"]: row for row in rows}
    # The sampled loop converges to the continuous design as the rate rises, for both handlings.
    for ft in ("delay", "solve"):
        err = [abs(by_rate[r][ft]["dutch_roll_wn"] - 2.1213) for r in (25.0, 100.0, 500.0)]
        assert err[0] > err[1] > err[2]
    assert abs(by_rate[100.0]["solve"]["dutch_roll_zeta"] - 0.7071) < 0.01


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "x"])
def test_a_weight_that_is_not_a_finite_non_negative_number_is_refused(value: str) -> None:
    r = fswemu("design", "lateral", "--rho-g", value)
    assert r.returncode == 2 and "argument --rho-g" in r.stderr and "Traceback" not in r.stderr


def test_sweep_sampled_says_which_design_it_samples() -> None:
    r = fswemu("design", "lateral", "--sweep", "--sampled")
    assert r.returncode == 0, r.stderr
    assert "sampled loop of the rho_g/rho_e = 0 design (rho_e 1, rho_g 0), the sweep's first" in r.stdout
    doc = json.loads(fswemu("design", "lateral", "--sweep", "--sampled", "--json").stdout)
    assert len(doc["designs"]) == 10 and (doc["sampled"]["rho_e"], doc["sampled"]["rho_g"]) == (1.0, 0.0)


def _refused(r: subprocess.CompletedProcess[str], *words: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip() and "compiled modules not used" not in x]
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert r.stdout == ""  # refused before anything was designed or printed
    for w in words:
        assert w in r.stderr, r.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--sweep", "--rho-g", "0.05"], ["--sweep", "--rho-g"]),
        (["--sweep", "--rho-e", "2", "--rho-r", "5"], ["--rho-e", "--rho-r"]),
        (["--sweep", "--out", "{tmp}/g.json"], ["--out", "--sweep"]),
        (["--identify", "{tmp}/run.mcap", "--out", "{tmp}/g.json", "--plot", "{tmp}/f.png"], ["--identify", "--out"]),
        (["--identify", "{tmp}/run.mcap", "--sweep"], ["--identify", "--sweep"]),
        (["--out", "{tmp}/afile/g.json"], ["--out", "afile is a file"]),
        (["--out", "{tmp}"], ["--out", "is a directory"]),
        (["--plot", "{tmp}/f.txt"], ["--plot", "'.txt'", "png"]),
        (["--sweep", "--plot", "{tmp}/afile/f.png"], ["--plot", "afile is a file"]),
        (["--out", "{tmp}/g.json", "--plot", "{tmp}/g.json"], ["same file"]),
    ],
)
def test_flag_combinations_that_cannot_be_honoured_are_refused_first(
    tmp_path: Path, args: list[str], words: list[str]
) -> None:
    (tmp_path / "afile").write_text("")
    r = fswemu("design", "lateral", *[a.format(tmp=tmp_path) for a in args])
    _refused(r, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing written


def test_out_or_plot_onto_the_input_model_is_refused(tmp_path: Path) -> None:
    model = tmp_path / "m.json"
    text = (REPO / "sim_plant" / "aircraft" / "lateral_note.json").read_text()
    model.write_text(text)
    _refused(fswemu("design", "lateral", str(model), "--out", str(model)), "is the model file")
    _refused(fswemu("design", "lateral", str(model), "--out", str(tmp_path / "." / "m.json")), "is the model file")
    # the default model is an input too
    _refused(fswemu("design", "lateral", "--out", "sim_plant/aircraft/lateral_note.json"), "is the model file")
    fig = tmp_path / "m.png"
    fig.write_bytes(b"not a model")
    (tmp_path / "link.png").symlink_to(fig)
    _refused(fswemu("design", "lateral", str(fig), "--plot", str(tmp_path / "link.png")), "is the model file")
    assert model.read_text() == text and fig.read_bytes() == b"not a model"


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"hello\n", ["not an MCAP file", "not a fswemu run log"]),
        (b"", ["holds no MCAP records", "not a fswemu run log"]),
        (None, ["is a directory"]),
    ],
)
def test_identify_of_something_that_is_not_a_run_log(tmp_path: Path, content: bytes | None, words: list[str]) -> None:
    f = tmp_path / "run.mcap"
    if content is None:
        f.mkdir()
    else:
        f.write_bytes(content)
    _refused(fswemu("design", "lateral", "--identify", str(f)), "run.mcap", *words)


def test_identify_of_a_run_without_the_aircraft(tmp_path: Path) -> None:
    from tools.runlog.writer import McapWriter

    f = tmp_path / "run.mcap"
    with f.open("wb") as stream, McapWriter(stream, profile="x-fswemu") as w:
        cid = w.add_channel("/plant/robot/truth", "json", 0, {})
        w.add_message(cid, 0, b"{}")
    _refused(fswemu("design", "lateral", "--identify", str(f)), "not a lateral run log", "/plant/aircraft/truth")


def test_singular_direct_start_is_not_blamed_on_rho_g(tmp_path: Path) -> None:
    raw = json.loads((REPO / "sim_plant" / "aircraft" / "lateral_note.json").read_text())
    raw["eigenvalues"][0] = -1e9  # far from the plant's scale: A_D is numerically rank deficient
    model = tmp_path / "huge.json"
    model.write_text(json.dumps(raw))
    r = fswemu("design", "lateral", str(model), "--rho-g", "0.05")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "use rho_g > 0" not in r.stderr and "rho_g = 0.05 does not avoid it" in r.stderr
    assert "|lambda| = 1e+09" in r.stderr


def test_out_never_replaces_an_existing_file(tmp_path: Path) -> None:
    import os

    gains = tmp_path / "lateral_rho_0.05.json"
    text = (REPO / "gains" / "lateral_rho_0.05.json").read_text()
    gains.write_text(text)
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes")
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)  # not a regular file: neither read (it would block) nor written
    for target, words in ((gains, ["exists: a gains file", "label"]), (notes, ["not a gains file"]),
                          (fifo, ["not a regular file"])):
        r = fswemu("design", "lateral", "--rho-g", "0.05", "--out", str(target), timeout=30)
        _refused(r, "--out", str(target), "would be overwritten", *words)
    assert gains.read_text() == text and notes.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lateral_rho_0.05.json", "notes.txt", "pipe.json"]


def test_out_onto_a_gains_file_the_scenarios_fly_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tools.design_lateral as dl

    monkeypatch.setattr(dl, "NOTE_GAINS_DIR", tmp_path)  # stands in for gains/: the committed files stay untouched
    (tmp_path / "lateral_rho_0.json").write_text((REPO / "gains" / "lateral_rho_0.json").read_text())
    with pytest.raises(dl.DesignError, match="a gains file the scenarios fly"):
        dl.check_output("--out", str(tmp_path / "lateral_rho_0.json"), [], replace=False)
    assert dl.check_output("--out", str(tmp_path / "new.json"), [], replace=False) == tmp_path / "new.json"


def test_out_that_cannot_be_written_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import errno
    import os

    import tools.design_lateral as dl

    def full(_fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(dl.os, "fsync", full)  # the disk fills as the gains file is written
    out = tmp_path / "g.json"
    assert dl.main_design_lateral(None, None, 0.05, None, False, False, None, str(out), None, False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fswemu design lateral: --out {out}: cannot write it: No space left on device"]
    assert list(tmp_path.iterdir()) == []  # neither a truncated g.json nor the temporary file


def test_a_search_that_stalls_is_not_passed_off_as_the_design(tmp_path: Path) -> None:
    # rho_r = 1e15 makes the cost so stiff that BFGS stops at its start, the direct solution (J_g 32.8, where
    # the design is J_g 5.2): said on stderr, "converged": false in the JSON, and no gains file written from it
    r = fswemu("design", "lateral", "--rho-g", "1", "--rho-r", "1e15", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["converged"] is False and d["cost_shortfall"] > 0.1
    assert "search stopped short of the minimum" in r.stderr and "rho_r / max(rho_e, rho_g) = 1e+15" in r.stderr
    out = tmp_path / "g.json"
    r = fswemu("design", "lateral", "--rho-g", "1", "--rho-r", "1e15", "--out", str(out))
    assert r.returncode == 2 and "not written" in r.stderr and not out.exists()
    # the note's ten weightings, and weights scaled far up or down, all converge
    assert all(row["converged"] for row in json.loads(fswemu("design", "lateral", "--sweep", "--json").stdout))
    for args in (["--rho-g", "1e300"], ["--rho-e", "1e-300", "--rho-g", "1"], ["--rho-g", "1", "--rho-r", "1e10"]):
        r = fswemu("design", "lateral", *args, "--json")
        assert json.loads(r.stdout)["converged"] is True and "warning" not in r.stderr, args


def _truth_log(
    path: Path, states: np.ndarray, pilot_samples: int, h: float = 0.01, gains: dict[str, object] | None = None
) -> None:
    """A run log whose /plant/aircraft/truth is ``states`` (beta, p, r, phi), the pilot's input on for the first
    ``pilot_samples`` samples; ``gains``: the gains file attached, as a run attaches the one it flies."""
    from tools.runlog.writer import McapWriter

    with path.open("wb") as stream, McapWriter(stream, profile="x-fswemu") as w:
        if gains is not None:
            w.add_attachment("lateral_law.gains.json", "application/json", json.dumps(gains).encode())
        cid = w.add_channel("/plant/aircraft/truth", "json", 0, {})
        for k, (beta, p, r, phi) in enumerate(states):
            rec = {"t_ns": round(k * h * 1e9), "beta": beta, "p": p, "r": r, "phi": phi,
                   "u_pilot": [0.5 if k < pilot_samples else 0.0, 0.0], "u": [0.0, 0.0]}
            w.add_message(cid, rec["t_ns"], json.dumps(rec).encode())


def _free_response(eigs: list[complex], n: int = 1500, h: float = 0.01) -> np.ndarray:
    """x_k of a 4-state system with these (s-plane) eigenvalues, every mode excited."""
    rng = np.random.default_rng(3)
    V = rng.normal(size=(4, 4))
    lam = np.zeros((4, 4))
    for i, e in enumerate(eigs):
        if e.imag > 0:
            lam[i : i + 2, i : i + 2] = [[e.real, e.imag], [-e.imag, e.real]]
        elif e.imag == 0:
            lam[i, i] = e.real
    from scipy.linalg import expm

    phi = expm(V @ lam @ np.linalg.inv(V) * h)
    x, out = np.ones(4) * 0.01, []
    for _ in range(n):
        out.append(x)
        x = phi @ x
    return np.array(out)


def test_identify_refuses_a_run_without_pilot_input(tmp_path: Path) -> None:
    f = tmp_path / "run.mcap"
    _truth_log(f, np.zeros((1200, 4)), pilot_samples=0)  # a steady, noise-free flight: nothing moves
    _refused(fswemu("design", "lateral", "--identify", str(f)), "run.mcap", "no pilot input")
    # an input, then a response the fit finds no modes in: one line, not a traceback
    _truth_log(f, np.zeros((1200, 4)), pilot_samples=1)
    _refused(fswemu("design", "lateral", "--identify", str(f)), "run.mcap", "cannot be identified")


def test_identify_says_when_a_mode_is_unstable(tmp_path: Path) -> None:
    f = tmp_path / "run.mcap"
    _truth_log(f, _free_response([complex(-1.5, 1.5), complex(-1.5, -1.5), -2.5, 0.05]), pilot_samples=1)
    r = fswemu("design", "lateral", "--identify", str(f), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["identified"]["spiral_eigenvalue"] == pytest.approx(0.05, rel=1e-3)
    assert d["unstable_modes"] == ["spiral"]
    text = fswemu("design", "lateral", "--identify", str(f)).stdout
    assert "warning: spiral identified unstable" in text
    _truth_log(f, _free_response([complex(-1.5, 1.5), complex(-1.5, -1.5), -2.5, -0.05]), pilot_samples=1)
    d = json.loads(fswemu("design", "lateral", "--identify", str(f), "--json").stdout)
    assert d["unstable_modes"] == [] and "unstable" not in fswemu("design", "lateral", "--identify", str(f)).stdout


def test_identify_compares_with_the_design_the_run_flew(tmp_path: Path) -> None:
    f = tmp_path / "run.mcap"
    flown = [complex(-2.0, 2.0), complex(-2.0, -2.0), -4.0, -0.02]  # not the note's design
    evs = [[e.real, e.imag] for e in flown]
    _truth_log(f, _free_response(flown), pilot_samples=1, gains={"G": [[0.0] * 4] * 2, "design_eigenvalues": evs})
    d = json.loads(fswemu("design", "lateral", "--identify", str(f), "--json").stdout)
    assert d["design"] == pytest.approx(
        {"dutch_roll_zeta": 2**-0.5, "dutch_roll_wn": 8**0.5, "roll_eigenvalue": -4.0, "spiral_eigenvalue": -0.02}
    )
    assert max(abs(v) for v in d["relative_error"].values()) < 1e-3 and "gains file" in d["design_source"]
    # no gains file in the log (or one without design_eigenvalues): the note's design, exactly
    _truth_log(f, _free_response(flown), pilot_samples=1)
    d = json.loads(fswemu("design", "lateral", "--identify", str(f), "--json").stdout)
    assert d["design"]["dutch_roll_zeta"] == 2**-0.5 and d["design"]["dutch_roll_wn"] == pytest.approx(1.5 * 2**0.5)
    assert "the note's design" in d["design_source"]
    assert d["relative_error"]["roll_eigenvalue"] == pytest.approx(0.6, rel=1e-3)  # -4 against -2.5
