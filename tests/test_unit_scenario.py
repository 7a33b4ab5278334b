"""tools/scenario.py: load_scenario, apply_set, parse_value and their error messages."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.catalogue import DEFAULT_DBC, load_catalogue
from bus.schema import ConfigError
from flight_sw.config import build_flight_software
from tools.scenario import apply_set, load_scenario, parse_value

REPO = Path(__file__).resolve().parent.parent
LATERAL = REPO / "scenarios" / "lateral.toml"
SCHEDULE = REPO / "schedules" / "lateral.toml"
RAW = tomllib.loads(LATERAL.read_text())


def scenario_file(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    """A scenario in tmp_path whose schedule is the repository's (by absolute path)."""
    p = tmp_path / name
    p.write_text(f'[executive]\nschedule = "{SCHEDULE}"\n{body}')
    return p


def load_error(path: Path, sets: tuple[str, ...] = (), **kw: Any) -> str:
    with pytest.raises(ConfigError) as ei:
        load_scenario(path, sets, **kw)
    return str(ei.value)


# -- the repository's scenario -------------------------------------------------------------------------


def test_lateral_scenario_resolves() -> None:
    sc = load_scenario(LATERAL)
    r = sc.resolved
    assert sc.name == "lateral"
    assert sc.path == LATERAL and sc.text == LATERAL.read_text()
    assert r["run"]["tick_ns"] == 10_000_000
    assert r["run"]["n_ticks"] == 2000  # 20 s * 100 Hz
    assert r["run"]["duration_s"] == 20.0
    assert r["run"]["mode"] == "lockstep" and r["run"]["seed"] == 1
    assert r["scenario"]["dir"] == str(LATERAL.resolve().parent)
    assert r["scenario"]["file"] == str(LATERAL.resolve())
    assert r["bus"]["dbc"] == str(DEFAULT_DBC)
    assert r["bus"]["bitrate"] == 1_000_000
    assert r["lateral_law"]["max_age_ms"] == 25.0


def test_keyword_overrides() -> None:
    r = load_scenario(LATERAL, mode="realtime", duration_s=1.5, seed=9).resolved
    assert r["run"]["mode"] == "realtime"
    assert r["run"]["n_ticks"] == 150
    assert r["run"]["seed"] == 9


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 1_000_000))
def test_n_ticks_is_duration_times_100(k: int) -> None:
    r = load_scenario(LATERAL, duration_s=k / 100).resolved
    assert r["run"]["tick_ns"] == 10_000_000
    assert r["run"]["n_ticks"] == k
    assert r["run"]["duration_s"] == pytest.approx(k / 100)


def test_duration_rounds_down_to_whole_ticks() -> None:
    assert load_scenario(LATERAL, duration_s=0.0149).resolved["run"]["n_ticks"] == 1


def test_duration_shorter_than_a_tick() -> None:
    msg = load_error(LATERAL, duration_s=0.005)
    assert str(LATERAL) in msg and "[scenario] duration_s = 0.005" in msg and "10 ms" in msg


def test_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    assert load_scenario(scenario_file(tmp_path, "", "my_case.toml")).name == "my_case"


def test_resolved_does_not_alias_the_file() -> None:
    sc1 = load_scenario(LATERAL, ["lateral_law.max_age_ms=40"])
    sc2 = load_scenario(LATERAL)
    assert sc1.resolved["lateral_law"]["max_age_ms"] == 40
    assert sc2.resolved["lateral_law"]["max_age_ms"] == 25.0


# -- file errors ------------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "none.toml"
    msg = load_error(p)
    assert str(p) in msg and "not found" in msg


def test_directory(tmp_path: Path) -> None:
    assert "is a directory" in load_error(tmp_path)


def test_not_toml(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[scenario\nname = 1\n")
    msg = load_error(p)
    assert str(p) in msg and "not valid TOML" in msg


def test_unknown_section_with_suggestion(tmp_path: Path) -> None:
    p = scenario_file(tmp_path, "[lateral_lw]\nmax_age_ms = 30\n")
    msg = load_error(p)
    assert msg.startswith(str(p))
    assert "unknown section [lateral_lw]" in msg and "did you mean 'lateral_law'?" in msg
    assert "known sections:" in msg and "inject" in msg


def test_unknown_key(tmp_path: Path) -> None:
    p = scenario_file(tmp_path, "[scenario]\nduraton_s = 3\n")
    msg = load_error(p)
    assert str(p) in msg and "[scenario]" in msg
    assert "unknown key 'duraton_s'" in msg and "did you mean 'duration_s'?" in msg


def test_unknown_key_in_executive(tmp_path: Path) -> None:
    p = scenario_file(tmp_path, "lateness = 'skip'\n")
    msg = load_error(p)
    assert str(p) in msg and "[executive]" in msg and "unknown key 'lateness'" in msg


def test_unknown_key_in_a_task_section_of_the_file(tmp_path: Path) -> None:
    p = scenario_file(tmp_path, "[lateral_law]\nmaxage_ms = 30\n")
    msg = load_error(p)
    assert "[lateral_law]" in msg and "maxage_ms" in msg


@pytest.mark.parametrize(
    ("body", "section", "key", "value"),
    [
        ("[scenario]\nduration_s = 'long'\n", "[scenario]", "duration_s", "'long'"),
        ("[scenario]\nseed = 1.5\n", "[scenario]", "seed", "1.5"),
        ("[bus]\nbitrate = 'fast'\n", "[bus]", "bitrate", "'fast'"),
        ("[bus]\nperiods_ms = 3\n", "[bus]", "periods_ms", "3"),
    ],
)
def test_bad_value_type(tmp_path: Path, body: str, section: str, key: str, value: str) -> None:
    p = scenario_file(tmp_path, body)
    msg = load_error(p)
    assert str(p) in msg and section in msg and f"{key} = {value} is not a" in msg


def test_value_out_of_range_or_choice(tmp_path: Path) -> None:
    msg = load_error(scenario_file(tmp_path, "[scenario]\nmode = 'fast'\n"))
    assert "mode = 'fast' is not one of 'lockstep', 'realtime'" in msg
    msg = load_error(scenario_file(tmp_path, "[bus]\nbitrate = 5\n"))
    assert "bitrate = 5 is below the minimum" in msg
    msg = load_error(scenario_file(tmp_path, "[bus]\nperiods_ms = { AIR_RATES = -1 }\n"))
    assert "periods_ms.AIR_RATES = -1" in msg


def test_missing_schedule_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('[executive]\nschedule = "nowhere.toml"\n')
    msg = load_error(p)
    assert "nowhere.toml" in msg and "not found" in msg


def test_bad_inject_table(tmp_path: Path) -> None:
    p = scenario_file(tmp_path, "[[inject]]\nkind = 'overrun'\ntask = 'lateral_law'\nframes = [1]\nextra = 3\n")
    msg = load_error(p)
    assert str(p) in msg and "[[inject]] #0" in msg and "unknown key 'extra'" in msg


# -- --set ---------------------------------------------------------------------------------------


def test_set_applies_a_value() -> None:
    r = load_scenario(LATERAL, ["lateral_law.max_age_ms=30", "scenario.duration_s = 2"]).resolved
    assert r["lateral_law"]["max_age_ms"] == 30
    assert r["run"]["n_ticks"] == 200


def test_set_nested_and_list_index() -> None:
    r = load_scenario(LATERAL, ["aircraft.pilot.1.amplitude=0.7", "aircraft.noise_std.p=0.01"]).resolved
    assert r["aircraft"]["pilot"][1]["amplitude"] == 0.7
    assert r["aircraft"]["pilot"][0]["amplitude"] == 0.5
    assert r["aircraft"]["noise_std"]["p"] == 0.01


def test_set_unknown_key() -> None:
    raw = copy.deepcopy(RAW)
    with pytest.raises(ConfigError) as ei:
        apply_set(raw, "lateral_law.maxage=3")
    msg = str(ei.value)
    assert "--set lateral_law.maxage" in msg and "[lateral_law] has no key 'maxage'" in msg
    assert "did you mean 'max_age_ms'?" in msg and "known keys:" in msg
    assert raw == RAW  # nothing was changed


def test_set_unknown_section() -> None:
    with pytest.raises(ConfigError, match=r"unknown section 'lateral_lw' \(did you mean 'lateral_law'\?\)"):
        apply_set(copy.deepcopy(RAW), "lateral_lw.max_age_ms=3")


@pytest.mark.parametrize("assignment", ["lateral_law.max_age_ms", "", "=3", "  =x"])
def test_set_without_equals_or_key(assignment: str) -> None:
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        apply_set(copy.deepcopy(RAW), assignment)


@pytest.mark.parametrize("key", ["lateral\nlaw.max_age_ms", "lateral_law.max\tage_ms", "lateral_law\x1b.x"])
def test_set_key_with_a_control_character_is_one_line(key: str) -> None:
    with pytest.raises(ConfigError, match="control character") as ei:
        apply_set(copy.deepcopy(RAW), f"{key}=3")
    assert "\n" not in str(ei.value) and "\t" not in str(ei.value)


def test_set_section_only() -> None:
    with pytest.raises(ConfigError, match=r"give section\.key"):
        apply_set(copy.deepcopy(RAW), "scenario=3")


def test_set_bad_list_index() -> None:
    with pytest.raises(ConfigError, match="not an index of the list"):
        apply_set(copy.deepcopy(RAW), "aircraft.pilot.5.amplitude=1")
    with pytest.raises(ConfigError, match="cannot set a list element by name"):
        apply_set(copy.deepcopy(RAW), "aircraft.pilot.x=1")


def test_set_through_a_value_is_refused() -> None:
    with pytest.raises(ConfigError, match="is not a table"):
        apply_set(copy.deepcopy(RAW), "lateral_law.max_age_ms.x=1")


def test_set_returns_the_key() -> None:
    assert apply_set(copy.deepcopy(RAW), " lateral_law.max_age_ms = 3") == "lateral_law.max_age_ms"


def test_set_bad_value_names_the_set() -> None:
    msg = load_error(LATERAL, ("scenario.duration_s=long",))
    assert str(LATERAL) in msg and "[scenario]" in msg and "duration_s = 'long'" in msg
    assert msg.endswith("(set with --set scenario.duration_s)")


def test_set_inject() -> None:
    sets = ["inject=[{kind='overrun', task='lateral_law', frames=[3, 5], extra_us=3000}]"]
    sc = load_scenario(LATERAL, sets)
    assert sc.resolved["inject"] == [{"kind": "overrun", "task": "lateral_law", "frames": [3, 5], "extra_us": 3000}]
    fsw = build_flight_software(sc.resolved, load_catalogue())
    (inj,) = fsw.injections
    assert (inj.kind, inj.task, inj.frames, inj.extra_ns) == ("overrun", "lateral_law", frozenset({3, 5}), 3_000_000)


@pytest.mark.parametrize("value", ["5", "'x'", "[1, 2]", "[{kind='overrun'}, 3]", "{kind='overrun'}"])
def test_set_inject_must_be_an_array_of_tables(value: str) -> None:
    with pytest.raises(ConfigError, match="expected an array of tables"):
        apply_set(copy.deepcopy(RAW), f"inject={value}")


def test_set_inject_is_validated() -> None:
    msg = load_error(LATERAL, ("inject=[{kind='crash', task='lateral_law', frames=[3], extra_us=1}]",))
    assert "[[inject]] #0" in msg and "kind = 'crash'" in msg


# -- parse_value -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("30", 30),
        ("-1.5", -1.5),
        ("1e3", 1000.0),
        ("true", True),
        ("false", False),
        ("'quoted'", "quoted"),
        ('"double"', "double"),
        ("[1, 2.5]", [1, 2.5]),
        ("{ a = 1 }", {"a": 1}),
        ("hello", "hello"),
        ("my run", "my run"),
        ("1.2.3", "1.2.3"),
        ("../gains/other.json", "../gains/other.json"),
        ("[unclosed", "[unclosed"),
    ],
)
def test_parse_value(text: str, value: Any) -> None:
    got = parse_value(text)
    assert got == value and type(got) is type(value)


def test_set_plain_string() -> None:
    assert load_scenario(LATERAL, ["scenario.name=my run"]).name == "my run"


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.characters(categories=["L"]), min_size=1, max_size=20))
def test_words_that_are_not_toml_stay_strings(word: str) -> None:
    got = parse_value(word)
    if word in ("true", "false", "inf", "nan"):
        assert got != word
    else:
        assert got == word


@settings(max_examples=200, deadline=None)
@given(st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.booleans())
def test_toml_scalars_parse(v: Any) -> None:
    text = ("true" if v else "false") if isinstance(v, bool) else repr(v)
    assert parse_value(text) == v


def test_a_missing_default_schedule_says_it_is_the_default(tmp_path: Path) -> None:
    # a scenario of its own folder, no [executive]: the schedule path is the default's, not one the user wrote
    p = tmp_path / "mine.toml"
    p.write_text('[scenario]\nname = "mine"\nduration_s = 1.0\n[plant]\nmodels = ["aircraft"]\n')
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    assert "schedule table not found (the default [executive] schedule = '../schedules/lateral.toml'" in str(exc.value)


def test_frozen_payload_monitors_are_off_only_where_the_sensors_are_noise_free() -> None:
    lateral = REPO / "scenarios" / "lateral.toml"
    on = load_scenario(lateral)
    assert on.notes == () and set(on.resolved["monitor"]["frozen_frames"]) == {"AIR_RATES", "AIR_DATA"}
    rates_clean = load_scenario(lateral, ["aircraft.noise_std.p=0", "aircraft.noise_std.r=0"])
    assert set(rates_clean.resolved["monitor"]["frozen_frames"]) == {"AIR_DATA"}
    (note,) = rates_clean.notes
    assert note.startswith("[monitor] frozen_frames is off for AIR_RATES: [aircraft] noise_std of p and r = 0")
    off = load_scenario(lateral, ["aircraft.noise=false"])
    assert off.resolved["monitor"]["frozen_frames"] == {} and "AIR_RATES, AIR_DATA" in off.notes[0]


# -- [plant] models ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "why"),
    [
        ('["aircraft", "aircraft"]', "'aircraft' is listed twice"),
        ("[]", "give at least one model"),
        ('["aircraft", "glider"]', "unknown model 'glider'"),
    ],
)
def test_plant_models_must_be_known_distinct_and_not_empty(value: str, why: str) -> None:
    msg = load_error(LATERAL, (f"plant.models={value}",))
    assert "[plant] models" in msg and why in msg and "(set with --set plant.models)" in msg
    assert "\n" not in msg


def test_plant_models_in_the_file_are_checked(tmp_path: Path) -> None:
    msg = load_error(scenario_file(tmp_path, '[plant]\nmodels = ["aircraft", "aircraft"]\n'))
    assert "[plant] models" in msg and "listed twice" in msg


# -- quoted keys in --set paths ------------------------------------------------------------------------


def test_set_a_quoted_key_that_holds_a_dot() -> None:
    sc = load_scenario(LATERAL, ('monitor.range."AIR_RATES.p"=[-1, 1]', "monitor.max_step.'AIR_DATA.a_y'=0.5"))
    assert sc.resolved["monitor"]["range"]["AIR_RATES.p"] == [-1, 1]
    assert sc.resolved["monitor"]["max_step"]["AIR_DATA.a_y"] == 0.5
    cfg = build_flight_software(sc.resolved, load_catalogue()).config.monitor
    assert cfg is not None


def test_set_a_quoted_key_returns_its_parts_as_written() -> None:
    raw = copy.deepcopy(RAW)
    assert apply_set(raw, 'lateral_law."max_age_ms"=30') == 'lateral_law."max_age_ms"'
    assert raw["lateral_law"]["max_age_ms"] == 30


def test_set_an_unquoted_signal_reference_says_to_quote_it() -> None:
    with pytest.raises(ConfigError, match=r"""hold a dot: quote the key, --set 'monitor.range."AIR_RATES.p"=\.\.\.'"""):
        apply_set(copy.deepcopy(RAW), "monitor.range.AIR_RATES.p=[-1,1]")


@pytest.mark.parametrize("key", ['monitor.range."AIR_RATES.p', 'monitor."range" x', '"a".'])
def test_set_a_badly_quoted_key(key: str) -> None:
    with pytest.raises(ConfigError, match="not a dotted key") as ei:
        apply_set(copy.deepcopy(RAW), f"{key}=1")
    assert "\n" not in str(ei.value)
