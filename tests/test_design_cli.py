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
