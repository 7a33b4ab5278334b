"""The compiled hot path (bus/_accel.py, tools/accel.py): used only when fresh, and the same results.

``make test`` builds it first (``fswemu accel build --if-stale``), so on a machine with a C compiler
the whole suite runs the compiled modules; these tests check that this is so, that pure Python and
the compiled build fly bit-identical runs, and that a stale or foreign build is never used.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bus import _accel
from tools.accel import compiler

REPO = Path(__file__).resolve().parent.parent

_WHICH = """
import importlib, json
from bus import _accel
files = {m: importlib.import_module(m).__file__ for m in _accel.MODULES}
print(json.dumps({"active": _accel.active(), "files": files}))
"""

# One launch case (PA+PSG, dispersed, in process, every packet recorded) and a lockstep lateral run:
# a digest of every stamped bus packet both ways, the injection orbit and the executive counters.
_FLY = """
import hashlib, json
from pathlib import Path
from bus import _accel
from bus.catalogue import load_catalogue
from tools.inproc import run_inprocess
from tools.mc import jobs, load_campaign
from tools.scenario import load_scenario

def fly(path, sets, seed):
    r = load_scenario(path, sets, seed=seed).resolved
    b = r["bus"]
    cat = load_catalogue(b["dbc"], period_overrides_ms=b["periods_ms"], offsets_ms=b.get("offsets_ms"))
    res = run_inprocess(r, cat, record=True)
    h = hashlib.sha256()
    for p in res.frames:
        h.update(p)
    return {"packets": len(res.frames), "sha256": h.hexdigest(), "results": res.results, "counters": res.counters}

c = load_campaign(Path("scenarios/launch_mc.toml"), runs=1, modes=["pa+psg"])
j = jobs(c)[0]
out = {"active": _accel.active(), "launch": fly(j.scenario, j.sets, j.seed),
       "lateral": fly("scenarios/lateral.toml", ("scenario.duration_s=5",), 7)}
print(json.dumps(out, sort_keys=True, default=str))
"""


def _python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


def _json(p: subprocess.CompletedProcess[str]) -> Any:
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


HOST_MEASURED = (
    "budget_overruns",
    "frame_overruns",
    "consecutive_frame_overruns",
    "max_consecutive_frame_overruns",
    "peak_frame_exec_ns",
)

needs_build = pytest.mark.skipif(
    compiler() is None or os.environ.get("FSWEMU_PURE", "") not in ("", "0"),
    reason="no C compiler here (or FSWEMU_PURE is set): the suite runs pure Python",
)


@needs_build
def test_the_suite_runs_the_fresh_compiled_build() -> None:
    fresh, why = _accel.check()
    assert fresh, f"the compiled build is {why}: `make test` rebuilds it (fswemu accel build)"
    out = _json(_python(_WHICH, FSWEMU_PURE="0"))
    assert out["active"]
    for mod, f in out["files"].items():
        assert f.startswith(str(_accel.accel_dir())) and not f.endswith(".py"), (mod, f)


@needs_build
def test_pure_python_and_the_compiled_build_fly_bit_identical_runs() -> None:
    pure = _json(_python(_FLY, FSWEMU_PURE="1"))
    comp = _json(_python(_FLY, FSWEMU_PURE="0"))
    assert (pure.pop("active"), comp.pop("active")) == (False, True)
    assert pure["launch"]["packets"] > 30_000 and pure["lateral"]["packets"] == 2 * 500
    assert pure["launch"]["results"]["launch_vehicle"]["perigee_km"] > 600  # it reached orbit
    for run in (pure, comp):  # measured on this host, not simulated: they differ between any two runs
        for c in run["launch"]["counters"], run["lateral"]["counters"]:
            for k in HOST_MEASURED:
                c.pop(k)
    assert comp == pure


@needs_build
def test_the_console_script_from_another_directory_finds_every_package(tmp_path: Path) -> None:
    # the installed `fswemu` (an editable install, run from elsewhere): the build must not hide the
    # real packages (it once did, by putting its own bus/ flight_sw/ sim_plant/ tree on sys.path)
    code = _WHICH.replace("print(", "import flight_sw.apps.registry, tools.mc\nprint(")
    p = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={**os.environ, "FSWEMU_PURE": "0", "PYTHONPATH": ""},
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = _json(p)
    assert out["active"] and not any(f.endswith(".py") for f in out["files"].values())
    fswemu = Path(sys.executable).with_name("fswemu")
    r = subprocess.run([str(fswemu), "mc", "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--runs" in r.stdout, r.stderr


@needs_build
def test_fswemu_pure_ignores_a_fresh_build() -> None:
    out = _json(_python(_WHICH, FSWEMU_PURE="1"))
    assert not out["active"]
    assert all(f.endswith(".py") for f in out["files"].values())


def _fake_build(root: Path, **change: Any) -> None:
    """A manifest as `fswemu accel build` writes it (no compiled files: nothing could load anyway)."""
    manifest: dict[str, Any] = {
        "abi": _accel.abi(),
        "modules": list(_accel.MODULES),
        "sources": {str(p.relative_to(REPO)): _accel.fingerprint(p) for p in _accel.sources()},
    }
    manifest.update(change)
    root.mkdir(parents=True)
    (root / _accel.MANIFEST).write_text(json.dumps(manifest))


def test_a_build_of_edited_sources_is_not_used(tmp_path: Path) -> None:
    root = tmp_path / "accel"
    _fake_build(root)
    manifest = json.loads((root / _accel.MANIFEST).read_text())
    assert _accel.check(root) == (True, "fresh")
    entry = manifest["sources"]["bus/model.py"]
    entry.update(mtime_ns=entry["mtime_ns"] - 1, sha256="0" * 64)  # same size, other content
    (root / _accel.MANIFEST).write_text(json.dumps(manifest))
    assert _accel.check(root) == (False, "bus/model.py changed since the build")
    p = _python(_WHICH, FSWEMU_PURE="0", FSWEMU_ACCEL_DIR=str(root))
    out = _json(p)
    assert not out["active"] and all(f.endswith(".py") for f in out["files"].values())
    assert "compiled modules not used (bus/model.py changed since the build)" in p.stderr


def test_a_touched_but_unchanged_source_keeps_the_build(tmp_path: Path) -> None:
    root = tmp_path / "accel"
    _fake_build(root)
    manifest = json.loads((root / _accel.MANIFEST).read_text())
    manifest["sources"]["sim_plant/process.py"]["mtime_ns"] -= 10**9  # e.g. a fresh git checkout
    (root / _accel.MANIFEST).write_text(json.dumps(manifest))
    assert _accel.check(root) == (True, "fresh")


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({"abi": "cpython-39 .so"}, "built for cpython-39 .so"),
        ({"modules": ["bus.model"]}, "built for another module list"),
    ],
)
def test_a_build_for_another_interpreter_or_module_list_is_not_used(
    tmp_path: Path, change: dict[str, Any], why: str
) -> None:
    _fake_build(tmp_path / "accel", **change)
    fresh, reason = _accel.check(tmp_path / "accel")
    assert not fresh and reason.startswith(why)


def test_no_build_is_silent_pure_python(tmp_path: Path) -> None:
    p = _python(_WHICH, FSWEMU_PURE="0", FSWEMU_ACCEL_DIR=str(tmp_path / "none"))
    out = _json(p)
    assert not out["active"] and all(f.endswith(".py") for f in out["files"].values())
    assert p.stderr == ""


def test_every_compiled_module_exists_and_its_package_asks_for_the_build() -> None:
    for mod in _accel.MODULES:
        src = REPO / (mod.replace(".", "/") + ".py")
        assert src.is_file(), mod
        init = (src.parent / "__init__.py").read_text()
        assert "extend_path(__path__, __name__)" in init, f"{src.parent}/__init__.py does not load {mod} compiled"


def test_no_compiled_module_finds_its_data_through_file() -> None:
    # compiled, a module's __file__ is in the build directory: a data file next to the source is not there
    for mod in _accel.MODULES:
        text = (REPO / (mod.replace(".", "/") + ".py")).read_text()
        assert "__file__" not in text, f"{mod} uses __file__"


def test_host_steal_share_from_proc_stat(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from tools import hostcpu

    stat = tmp_path / "stat"
    monkeypatch.setattr(hostcpu, "STAT", stat)
    stat.write_text("cpu  100 0 50 800 0 0 0 50 0 0\ncpu0 1 2 3\n")
    a = hostcpu.snapshot()
    assert a == (1000, 50)
    stat.write_text("cpu  200 0 60 900 0 0 0 140 0 0\n")  # 300 jiffies more, 90 of them stolen
    assert hostcpu.steal_pct(a, hostcpu.snapshot()) == 30.0
    stat.write_text("intr 1 2 3\n")
    assert hostcpu.snapshot() is None and hostcpu.steal_pct(a, None) is None


def test_the_bench_child_flies_its_cases_and_says_which_build_it_ran() -> None:
    from tools.bench import _ACCEL_MC

    p = subprocess.run(
        [sys.executable, "-c", _ACCEL_MC, str(REPO / "scenarios" / "launch_mc.toml"), "1"],
        cwd=REPO,
        env={**os.environ, "FSWEMU_PURE": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = _json(p)
    assert out["compiled"] is False and out["s"] > 0
    (row,) = out["rows"]
    assert row["guidance"] == "pa+psg" and "wall_s" not in row and row["perigee_km"] > 600


def test_a_damaged_build_falls_back_to_pure_python(tmp_path: Path) -> None:
    root = tmp_path / "accel"
    _fake_build(root)  # fresh by its manifest, but the shared library is not there
    p = _python(_WHICH, FSWEMU_PURE="0", FSWEMU_ACCEL_DIR=str(root))
    out = _json(p)
    assert not out["active"] and all(f.endswith(".py") for f in out["files"].values())
    assert "compiled modules not used" in p.stderr and str(root) in p.stderr
