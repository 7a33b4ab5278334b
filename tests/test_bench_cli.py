"""``fswemu bench``: the names ``--only`` takes, and the Monte Carlo pair measurement."""

from __future__ import annotations

import json

from conftest import fswemu


def test_an_unknown_benchmark_name_is_refused_with_the_choices() -> None:
    r = fswemu("bench", "--only", "ipc,lockstepp")
    assert r.returncode == 2
    assert "unknown benchmark lockstepp" in r.stderr
    assert "lockstep" in r.stderr.split("choose from", 1)[1]
    assert "Traceback" not in r.stderr


def test_an_empty_only_is_refused_rather_than_running_everything() -> None:
    for value in ("", " , "):
        r = fswemu("bench", "--only", value, "--quick", timeout=60)
        assert r.returncode == 2 and "--only names no benchmark" in r.stderr
        assert r.stdout == ""


def test_only_takes_a_comma_separated_list_and_runs_just_those() -> None:
    r = fswemu("bench", "--only", "codec,design", "--quick", "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert {"codec_encode_us", "design_point_ms"} <= res.keys()
    assert "lockstep_frames_per_s" not in res and "mc_1_worker_s" not in res


def test_the_help_lists_every_benchmark_name() -> None:
    from tools.bench import BENCHMARKS

    r = fswemu("bench", "--help")
    assert r.returncode == 0
    for name in BENCHMARKS:
        assert f"\n  {name} " in r.stdout


def test_the_monte_carlo_pairs_give_a_speed_up_and_the_hosts_ceiling() -> None:
    from tools.bench import mc

    lines: list[str] = []
    out = mc(1, 1, lines.append)  # one case a half, one pair: the rows of the two halves must agree or it raises
    assert len(lines) == 1 and lines[0].startswith("mc: pair 1/1: 1 worker ")
    assert out["mc_pairs"] == 1 and len(out["mc_speedup_each"]) == 1
    assert out["mc_1_worker_s"] > 0 and out["mc_2_worker_s"] > 0
    assert abs(out["mc_speedup_1_to_2_workers"] - out["mc_speedup_each"][0]) < 1e-3  # one pair: its ratio
    assert 0.5 < out["mc_cpu_ceiling_1_to_2_workers"] < 2.5


def test_the_native_floor_builds_runs_and_ends_by_itself() -> None:
    import shutil

    import pytest

    from tools.bench import ipc_floor_native

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: the bench reports the native floor as null")
    rates, why = ipc_floor_native(2_000, 2)
    assert why == "" and len(rates) == 2
    assert all(r > 1_000 for r in rates)  # 2,000 ticks through three processes; it raises if the chain broke
