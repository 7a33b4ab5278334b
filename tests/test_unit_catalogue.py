"""bus/catalogue.py: the generated codec against cantools, clamping, errors and period overrides."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cantools
import cantools.database
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.catalogue import DEFAULT_DBC, CatalogueError, MessageSpec, SignalSpec, load_catalogue

CAT = load_catalogue()
DB: Any = cantools.database.load_file(str(DEFAULT_DBC))
NAMES = [m.name for m in CAT.messages]

HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'

# A second catalogue exercising what the repository's DBC does not: offsets, odd start bits,
# narrow signed fields, an extended identifier and a short frame.
EXTRA_DBC = HEADER + (
    "BO_ 2147484244 EXT_MSG: 8 A\n"  # 0x254 | extended bit (cantools: bit 31 marks extended)
    ' SG_ temp : 3|11@1- (0.5,-40) [-552|471.5] "degC" B\n'
    ' SG_ level : 14|9@1+ (0.25,10) [10|137.75] "" B\n'
    ' SG_ flag : 23|1@1+ (1,0) [0|1] "" B\n'
    ' SG_ small : 24|5@1- (1,0) [-16|15] "" B\n'
    ' SG_ counter : 60|4@1+ (1,0) [0|15] "" B\n'
    "\n"
    "BO_ 300 SHORT_MSG: 3 A\n"
    ' SG_ a : 1|13@1- (0.001,2.5) [-1.596|6.595] "" B\n'
    ' SG_ b : 14|10@1+ (3,-7) [-7|3062] "" B\n'
)


def _values(spec: MessageSpec) -> st.SearchStrategy[dict[str, float]]:
    """Random in-range physical values, one per signal (ints for integer signals)."""
    parts: dict[str, st.SearchStrategy[Any]] = {}
    for s in spec.signals:
        lo = s.raw_min * s.scale + s.offset
        hi = s.raw_max * s.scale + s.offset
        if s.minimum is not None:
            lo = max(lo, s.minimum)
        if s.maximum is not None:
            hi = min(hi, s.maximum)
        if s.is_integer:
            parts[s.name] = st.integers(int(lo), int(hi))
        else:
            parts[s.name] = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return st.fixed_dictionaries(parts)


def _message_and_values(cat: Any) -> st.SearchStrategy[tuple[MessageSpec, dict[str, float]]]:
    return st.sampled_from(cat.messages).flatmap(lambda m: st.tuples(st.just(m), _values(m)))


def test_catalogue_has_every_dbc_message() -> None:
    assert {m.name for m in DB.messages} == set(NAMES)
    for m in DB.messages:
        spec = CAT.message(m.name)
        assert spec.frame_id == m.frame_id
        assert spec.length == m.length
        assert spec.signal_names == tuple(s.name for s in m.signals)
        assert CAT.lookup(m.frame_id, False) is spec


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_encode_matches_cantools(name: str, data: st.DataObject) -> None:
    spec = CAT.message(name)
    values = data.draw(_values(spec))
    ours = spec.encode(tuple(values[n] for n in spec.signal_names))
    theirs = DB.get_message_by_name(name).encode(values)
    assert ours == theirs, values
    assert spec.encode_dict(values) == theirs


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_decode_matches_cantools(name: str, data: st.DataObject) -> None:
    spec = CAT.message(name)
    raw = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    theirs = DB.get_message_by_name(name).decode(raw, decode_choices=False)
    ours = spec.decode_dict(raw)
    assert list(ours) == list(theirs)
    for sig, v in theirs.items():
        assert ours[sig] == v, sig
        assert isinstance(ours[sig], int) == isinstance(v, int), sig


@settings(max_examples=200, deadline=None)
@given(_message_and_values(CAT))
def test_encode_decode_round_trip_is_quantisation_only(mv: tuple[MessageSpec, dict[str, float]]) -> None:
    spec, values = mv
    decoded = spec.decode_dict(spec.encode_dict(values))
    for s in spec.signals:
        # Rounding to the nearest step loses at most half a step (plus the float error of the division).
        assert abs(decoded[s.name] - values[s.name]) <= s.scale * 0.5 + 1e-9 * max(1.0, abs(values[s.name]))


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=30, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_encode_c_equals_encode_with_counter(name: str, data: st.DataObject, counter: int) -> None:
    spec = CAT.message(name)
    values = data.draw(_values(spec))
    assert spec.counter_index is not None
    with_counter = dict(values, counter=counter)
    without = tuple(values[n] for n in spec.signal_names if n != "counter")
    assert spec.encode_c(without, counter) == spec.encode(tuple(with_counter[n] for n in spec.signal_names))
    assert spec.decode_dict(spec.encode_c(without, counter))["counter"] == counter


def test_every_catalogue_message_has_a_counter_in_the_top_nibble() -> None:
    for spec in CAT.messages:
        ci = spec.counter_index
        assert ci is not None, spec.name
        s = spec.signals[ci]
        assert (s.start, s.length, s.signed) == (60, 4, False)


@pytest.mark.parametrize("name", NAMES)
def test_out_of_range_values_clamp_to_raw_limits(name: str) -> None:
    spec = CAT.message(name)
    n = len(spec.signals)
    high = spec.decode(spec.encode(tuple(1e12 for _ in range(n))))
    low = spec.decode(spec.encode(tuple(-1e12 for _ in range(n))))
    for s, hv, lv in zip(spec.signals, high, low, strict=True):
        assert hv == pytest.approx(s.raw_max * s.scale + s.offset, rel=0, abs=1e-12), s.name
        assert lv == pytest.approx(s.raw_min * s.scale + s.offset, rel=0, abs=1e-12), s.name
    # A clamped value does not spill into its neighbours: each field alone at its limit.
    for i, s in enumerate(spec.signals):
        vals = [0.0] * n
        vals[i] = 1e12
        out = spec.decode(spec.encode(tuple(vals)))
        for j, v in enumerate(out):
            if j == i:
                assert v == pytest.approx(s.raw_max * s.scale + s.offset, abs=1e-12)
            else:
                assert v == pytest.approx(spec.signals[j].offset + 0.0, abs=1e-12), (s.name, spec.signals[j].name)


def test_clamp_examples() -> None:
    acc = CAT.message("ACCEL_CMD")
    raw = {"a_roll": 5.0, "a_yaw": -5.0, "aug_active": 7, "saturated": -2, "counter": 99}
    d = acc.decode_dict(acc.encode_dict(raw))
    assert d["a_roll"] == pytest.approx(3.2767, abs=1e-12)
    assert d["a_yaw"] == pytest.approx(-3.2768, abs=1e-12)
    assert d["aug_active"] == 1
    assert d["saturated"] == 0
    assert d["counter"] == 15
    sync = CAT.message("SYNC")
    assert sync.decode_dict(sync.encode_dict({"tick": 2**40, "n_frames": -1}))["tick"] == 0xFFFFFFFF


def test_infinite_values_clamp_to_raw_limits() -> None:
    rates = CAT.message("AIR_RATES")
    assert rates.decode_dict(rates.encode((math.inf, -math.inf, 0)))["p"] == pytest.approx(3.2767, abs=1e-12)
    assert rates.decode_dict(rates.encode((math.inf, -math.inf, 0)))["r"] == pytest.approx(-3.2768, abs=1e-12)


def test_signal_spec_raw_limits() -> None:
    def spec(length: int, signed: bool) -> SignalSpec:
        return SignalSpec("x", 0, length, signed, 1.0, 0.0, None, None, "", True)

    assert (spec(16, True).raw_min, spec(16, True).raw_max) == (-32768, 32767)
    assert (spec(4, False).raw_min, spec(4, False).raw_max) == (0, 15)
    assert (spec(1, False).raw_min, spec(1, False).raw_max) == (0, 1)


# -- a catalogue with offsets, odd bit positions and an extended ID ----------------------------


@pytest.fixture(scope="module")
def extra(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any]:
    p = tmp_path_factory.mktemp("dbc") / "extra.dbc"
    p.write_text(EXTRA_DBC)
    return load_catalogue(p), cantools.database.load_file(str(p))


EXTRA_NAMES = ["EXT_MSG", "SHORT_MSG"]


def test_extra_catalogue_shape(extra: tuple[Any, Any]) -> None:
    cat, _db = extra
    ext = cat.message("EXT_MSG")
    assert ext.is_extended and ext.frame_id == 0x254
    assert cat.lookup(0x254, True) is ext
    assert cat.lookup(0x254, False) is None
    short = cat.message("SHORT_MSG")
    assert short.length == 3 and not short.is_extended
    assert [s.offset for s in short.signals] == [2.5, -7.0]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(EXTRA_NAMES), st.data())
def test_extra_encode_matches_cantools(extra: tuple[Any, Any], name: str, data: st.DataObject) -> None:
    cat, db = extra
    spec = cat.message(name)
    values = data.draw(_values(spec))
    assert spec.encode_dict(values) == db.get_message_by_name(name).encode(values), values


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(EXTRA_NAMES), st.data())
def test_extra_decode_matches_cantools(extra: tuple[Any, Any], name: str, data: st.DataObject) -> None:
    cat, db = extra
    spec = cat.message(name)
    raw = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    assert spec.decode_dict(raw) == db.get_message_by_name(name).decode(raw, decode_choices=False)


# -- errors ------------------------------------------------------------------------------------


def _write(tmp_path: Path, name: str, body: str) -> Path:
    p = tmp_path / name
    p.write_text(HEADER + body)
    return p


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nope.dbc"
    with pytest.raises(CatalogueError, match="not found") as ei:
        load_catalogue(p)
    assert str(p) in str(ei.value)


def test_not_a_dbc_file(tmp_path: Path) -> None:
    p = tmp_path / "junk.dbc"
    p.write_text("this is { not a DBC file\n")
    with pytest.raises(CatalogueError, match="not a valid DBC") as ei:
        load_catalogue(p)
    assert str(p) in str(ei.value)


def test_binary_file_is_not_a_dbc(tmp_path: Path) -> None:
    p = tmp_path / "bin.dbc"
    p.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(CatalogueError, match="not a valid DBC"):
        load_catalogue(p)


def test_big_endian_signal(tmp_path: Path) -> None:
    p = _write(tmp_path, "be.dbc", 'BO_ 100 M1: 8 A\n SG_ s : 7|16@0+ (1,0) [0|65535] "" B\n')
    with pytest.raises(CatalogueError, match="little-endian") as ei:
        load_catalogue(p)
    assert "be.dbc" in str(ei.value) and "M1.s" in str(ei.value)


def test_duplicate_can_ids(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "dup.dbc",
        'BO_ 100 M1: 8 A\n SG_ s : 0|16@1+ (1,0) [0|65535] "" B\n\n'
        'BO_ 100 M2: 8 A\n SG_ t : 0|16@1+ (1,0) [0|65535] "" B\n',
    )
    with pytest.raises(CatalogueError, match="share CAN ID 0x64") as ei:
        load_catalogue(p)
    assert "M1" in str(ei.value) and "M2" in str(ei.value) and "dup.dbc" in str(ei.value)


def test_same_id_standard_and_extended_is_not_a_duplicate(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "both.dbc",
        'BO_ 100 M1: 8 A\n SG_ s : 0|16@1+ (1,0) [0|65535] "" B\n\n'
        f'BO_ {100 | 0x80000000} M2: 8 A\n SG_ t : 0|16@1+ (1,0) [0|65535] "" B\n',
    )
    cat = load_catalogue(p)
    assert cat.lookup(100, False).name == "M1"  # type: ignore[union-attr]
    assert cat.lookup(100, True).name == "M2"  # type: ignore[union-attr]


def test_unknown_period_override() -> None:
    with pytest.raises(CatalogueError, match=r"\[bus\] periods_ms: no message NOT_A_MESSAGE in catalogue.dbc") as ei:
        load_catalogue(period_overrides_ms={"NOT_A_MESSAGE": 5, "AIR_RATES": 20})
    assert "NOT_A_MESSAGE" in str(ei.value)
    assert "AIR_RATES" not in str(ei.value)


def test_negative_period_override() -> None:
    with pytest.raises(CatalogueError, match="AIR_RATES"):
        load_catalogue(period_overrides_ms={"AIR_RATES": -1.0})


@pytest.mark.parametrize("period_ms", [4e-7, 1e-300])
def test_a_period_below_one_nanosecond_is_refused_not_silently_event_driven(period_ms: float) -> None:
    # simulation time is integer ns: it would round to 0 ns, which means event-driven: never sent
    with pytest.raises(CatalogueError, match=r"^\[bus\] periods_ms.AIR_RATES: period .* ms is below 1 ns"):
        load_catalogue(period_overrides_ms={"AIR_RATES": period_ms})
    assert load_catalogue(period_overrides_ms={"AIR_RATES": 6e-7}).message("AIR_RATES").period_ns == 1


def test_period_overrides_applied() -> None:
    cat = load_catalogue(period_overrides_ms={"AIR_RATES": 20, "FSW_HK_TIMING": 0.5})
    assert cat.message("AIR_RATES").period_ns == 20_000_000
    assert cat.message("FSW_HK_TIMING").period_ns == 500_000
    assert cat.message("AIR_DATA").period_ns == 10_000_000  # untouched


def test_periods_and_attributes_from_the_dbc() -> None:
    assert CAT.message("SYNC").period_ns == 10_000_000
    assert CAT.message("FSW_HK_FRAMES").period_ns == 1_000_000_000
    assert CAT.message("SYNC").per_tick and CAT.message("FRAME_DONE").per_tick
    assert not CAT.message("AIR_RATES").per_tick
    assert CAT.message("ACCEL_CMD").senders == ("FSW",)
    assert CAT.message("ACCEL_CMD").receivers == ("PLANT",)
    assert set(CAT.nodes) == {"PLANT", "FSW"}
    assert {m.name for m in CAT.sent_by("PLANT")} == {
        "SYNC", "PILOT_INPUT", "AIR_RATES", "AIR_DATA", "NAV_POS_XY", "NAV_POS_Z", "NAV_VEL_XY", "NAV_VEL_Z", "NAV_ATT",
        "ROBOT_JOINTS", "ROBOT_RATES", "ROBOT_TIP", "ROBOT_STRAIN",
    }


def test_lookup_errors_name_the_item() -> None:
    with pytest.raises(CatalogueError, match="NOPE"):
        CAT.message("NOPE")
    with pytest.raises(CatalogueError, match=r"MESSAGE\.signal"):
        CAT.signal("AIR_RATES")
    with pytest.raises(CatalogueError, match="'q'"):
        CAT.signal("AIR_RATES.q")
    msg, idx = CAT.signal("AIR_RATES.r")
    assert msg.name == "AIR_RATES" and idx == 1
