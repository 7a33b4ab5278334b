"""flight_sw/executive/inputs.py InputTable: decoding, rolling counters, bad frames, freshness."""

from __future__ import annotations

from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.catalogue import CatalogueError, load_catalogue
from bus.wire import FLAG_ERROR, FLAG_EXTENDED, FRAME_HEADER, PACKET_HEADER, PKT_FRAMES, pack_frames
from flight_sw.executive.counters import Counters
from flight_sw.executive.inputs import NEVER, InputTable
from flight_sw.executive.task import EVENT_WARNING, Input

CAT = load_catalogue()
RATES = CAT.message("AIR_RATES")
DATA = CAT.message("AIR_DATA")
PILOT = CAT.message("PILOT_INPUT")
MS = 1_000_000

def packet(frames: Sequence[tuple[int, int, int, bytes] | tuple[int, int, int, bytes, int]], sender: int = 1) -> bytes:
    """A FRAMES packet as the hub delivers it: (t_ns, seq, can_id, data[, flags]) per frame."""
    parts = [PACKET_HEADER.pack(PKT_FRAMES, sender, len(frames))]
    for f in frames:
        t_ns, seq, can_id, data = f[:4]
        flags = f[4] if len(f) > 4 else 0
        parts.append(FRAME_HEADER.pack(t_ns, t_ns - 1000, seq, can_id, flags, len(data), sender, 0))
        parts.append(data)
    return b"".join(parts)


def stamped(pkt: bytes, t_ns: int, seq0: int = 1) -> bytes:
    """Stamp delivery times into a pack_frames() packet, as the hub would."""
    buf = bytearray(pkt)
    off = PACKET_HEADER.size
    for i in range(buf[2] | (buf[3] << 8)):
        fields = list(FRAME_HEADER.unpack_from(buf, off))
        fields[0] = t_ns
        fields[2] = seq0 + i
        FRAME_HEADER.pack_into(buf, off, *fields)
        off += FRAME_HEADER.size + fields[5]
    return bytes(buf)


class Table:
    def __init__(self) -> None:
        self.counters = Counters()
        self.events: list[tuple[int, str, str]] = []
        self.t = InputTable(CAT, self.counters, lambda lvl, name, text, t_ns: self.events.append((lvl, name, text)))

    def value(self, name: str) -> tuple[float, ...]:
        return self.t.values[self.t.index[name]]

    def rx(self, name: str) -> int:
        return self.t.rx_ns[self.t.index[name]]


def rates(p: float, r: float, ctr: int) -> bytes:
    return RATES.encode_c((p, r), ctr)


# -- decoding -------------------------------------------------------------------------------------


def test_initial_state() -> None:
    tb = Table()
    assert tb.value("AIR_RATES") == (0.0, 0.0, 0.0)
    assert tb.rx("AIR_RATES") == NEVER
    assert tb.t.rx_count == [0] * len(CAT.messages)


def test_values_and_rx_time_recorded() -> None:
    tb = Table()
    seen: list[tuple[int, int]] = []
    sent = [(0, RATES.frame_id, 0, rates(0.1, -0.2, 0)), (0, DATA.frame_id, 0, DATA.encode_c((0.5, 0.01), 0))]
    pkt = stamped(pack_frames(1, sent), 20 * MS, seq0=7)
    assert tb.t.ingest(pkt, on_frame=lambda mi, t: seen.append((mi, t))) == 2
    assert tb.value("AIR_RATES") == RATES.decode(rates(0.1, -0.2, 0))
    assert tb.value("AIR_RATES")[:2] == pytest.approx((0.1, -0.2), abs=5e-5)
    assert tb.value("AIR_DATA")[:2] == pytest.approx((0.5, 0.01), abs=5e-5)
    assert tb.rx("AIR_RATES") == 20 * MS and tb.rx("AIR_DATA") == 20 * MS
    assert tb.rx("PILOT_INPUT") == NEVER
    assert seen == [(tb.t.index["AIR_RATES"], 20 * MS), (tb.t.index["AIR_DATA"], 20 * MS)]
    assert tb.counters.frames_received == 2
    assert tb.t.last_seq == 8
    assert tb.t.frames_since_mark == 2
    assert tb.t.rx_count[tb.t.index["AIR_RATES"]] == 1
    assert tb.events == []
    assert tb.counters.malformed_frames == 0


def test_later_frame_replaces_value_and_time() -> None:
    tb = Table()
    tb.t.ingest(packet([(10 * MS, 1, RATES.frame_id, rates(0.1, 0.1, 0))]))
    tb.t.ingest(packet([(20 * MS, 2, RATES.frame_id, rates(-0.3, 0.2, 1))]))
    assert tb.value("AIR_RATES")[:2] == pytest.approx((-0.3, 0.2), abs=5e-5)
    assert tb.rx("AIR_RATES") == 20 * MS
    assert tb.t.rx_count[tb.t.index["AIR_RATES"]] == 2
    assert tb.counters.lost_frames == 0 and tb.counters.duplicate_frames == 0


# -- rolling counters -------------------------------------------------------------------------------


def feed_counters(tb: Table, ctrs: Sequence[int]) -> None:
    for i, c in enumerate(ctrs):
        tb.t.ingest(packet([((i + 1) * MS, i + 1, RATES.frame_id, rates(0.001 * i, 0.0, c))]))


def test_counter_gap_counts_lost_frames() -> None:
    tb = Table()
    feed_counters(tb, [0, 1, 4])
    assert tb.counters.lost_frames == 2
    assert [e[1] for e in tb.events] == ["lost_frames"]
    assert "1 -> 4" in tb.events[0][2] and "AIR_RATES" in tb.events[0][2]
    assert tb.events[0][0] == EVENT_WARNING
    # The frame after the gap is taken.
    assert tb.rx("AIR_RATES") == 3 * MS
    assert tb.value("AIR_RATES")[2] == 4


def test_counter_wraps_mod_16_without_loss() -> None:
    tb = Table()
    feed_counters(tb, [13, 14, 15, 0, 1])
    assert tb.counters.lost_frames == 0 and tb.events == []


def test_counter_gap_across_the_wrap() -> None:
    tb = Table()
    feed_counters(tb, [15, 2])
    assert tb.counters.lost_frames == 2  # 0 and 1


def test_first_frame_of_a_message_is_never_a_gap() -> None:
    tb = Table()
    feed_counters(tb, [9])
    assert tb.counters.lost_frames == 0


def test_counters_are_per_message() -> None:
    tb = Table()
    tb.t.ingest(packet([(1, 1, RATES.frame_id, rates(0, 0, 5)), (1, 2, DATA.frame_id, DATA.encode_c((0, 0), 0))]))
    tb.t.ingest(packet([(2, 3, RATES.frame_id, rates(0, 0, 6)), (2, 4, DATA.frame_id, DATA.encode_c((0, 0), 1))]))
    assert tb.counters.lost_frames == 0 and tb.counters.duplicate_frames == 0


def test_repeated_counter_is_a_duplicate_and_ignored() -> None:
    tb = Table()
    seen: list[int] = []
    tb.t.ingest(packet([(1 * MS, 1, RATES.frame_id, rates(0.1, 0.0, 3))]))
    got = tb.t.ingest(packet([(2 * MS, 2, RATES.frame_id, rates(0.9, 0.9, 3))]), on_frame=lambda mi, t: seen.append(t))
    assert got == 1  # the frame was in the packet ...
    assert tb.counters.duplicate_frames == 1
    assert tb.counters.lost_frames == 0
    assert tb.value("AIR_RATES")[:2] == pytest.approx((0.1, 0.0), abs=5e-5)  # ... but not taken
    assert tb.rx("AIR_RATES") == 1 * MS
    assert tb.t.rx_count[tb.t.index["AIR_RATES"]] == 1
    assert seen == []
    assert [e[1] for e in tb.events] == ["duplicate_frame"]
    # The next counter after the duplicate is in sequence.
    tb.t.ingest(packet([(3 * MS, 3, RATES.frame_id, rates(0.2, 0.0, 4))]))
    assert tb.counters.lost_frames == 0 and tb.rx("AIR_RATES") == 3 * MS


# -- bad frames ------------------------------------------------------------------------------------


def test_unknown_id() -> None:
    tb = Table()
    assert tb.t.ingest(packet([(1, 1, 0x555, bytes(8))], sender=4)) == 1
    c = tb.counters
    assert (c.malformed_frames, c.unknown_id_frames, c.bad_length_frames) == (1, 1, 0)
    assert c.frames_received == 1
    ((lvl, name, text),) = tb.events
    assert lvl == EVENT_WARNING and name == "unknown_id"
    assert "0x555" in text and "node 4" in text


def test_standard_id_sent_as_extended_is_unknown() -> None:
    tb = Table()
    tb.t.ingest(packet([(1, 1, RATES.frame_id, rates(0.1, 0.1, 0), FLAG_EXTENDED)]))
    assert tb.counters.unknown_id_frames == 1
    assert tb.rx("AIR_RATES") == NEVER


@pytest.mark.parametrize("length", [0, 7, 9, 64])
def test_wrong_length(length: int) -> None:
    tb = Table()
    tb.t.ingest(packet([(1, 1, RATES.frame_id, bytes(length))]))
    c = tb.counters
    assert (c.malformed_frames, c.unknown_id_frames, c.bad_length_frames) == (1, 0, 1)
    assert tb.rx("AIR_RATES") == NEVER
    ((_lvl, name, text),) = tb.events
    assert name == "bad_length"
    assert "AIR_RATES" in text and f"{length} data bytes" in text and "expected 8" in text


def test_good_frames_around_a_bad_one_are_taken() -> None:
    tb = Table()
    got = tb.t.ingest(
        packet(
            [
                (5, 1, RATES.frame_id, rates(0.1, 0, 0)),
                (5, 2, 0x7EE, bytes(8)),
                (5, 3, DATA.frame_id, bytes(3)),
                (5, 4, PILOT.frame_id, PILOT.encode_c((0.2, 0.3), 0)),
            ]
        )
    )
    assert got == 4
    assert tb.rx("AIR_RATES") == 5 and tb.rx("PILOT_INPUT") == 5 and tb.rx("AIR_DATA") == NEVER
    assert tb.counters.malformed_frames == 2
    assert tb.t.frames_since_mark == 4


def test_events_throttled_per_kind_and_id() -> None:
    tb = Table()
    for i in range(250):
        tb.t.ingest(packet([(i, i, 0x555, bytes(8))]))
    assert tb.counters.unknown_id_frames == 250
    texts = [e[2] for e in tb.events]
    assert len(texts) == 5 + 2  # the first five in full, then occurrences 100 and 200
    assert "(occurrence" not in texts[0]
    assert texts[1].endswith("(occurrence 2)") and texts[4].endswith("(occurrence 5)")
    assert texts[5].endswith("(occurrence 100)") and texts[6].endswith("(occurrence 200)")
    # Another ID has its own allowance.
    tb.t.ingest(packet([(0, 0, 0x556, bytes(8))]))
    assert len(tb.events) == 8 and "0x556" in tb.events[-1][2] and "occurrence" not in tb.events[-1][2]


def test_short_packet() -> None:
    tb = Table()
    assert tb.t.ingest(b"\x01\x00") == 0
    assert tb.counters.malformed_frames == 1
    assert tb.events[0][1] == "malformed_packet" and "shorter than its header" in tb.events[0][2]


def test_packet_ends_inside_a_frame_header() -> None:
    tb = Table()
    pkt = packet([(1, 1, RATES.frame_id, rates(0.1, 0, 0)), (1, 2, DATA.frame_id, DATA.encode_c((0, 0), 0))])
    cut = PACKET_HEADER.size + FRAME_HEADER.size + 8 + 10
    assert tb.t.ingest(pkt[:cut]) == 1
    assert tb.rx("AIR_RATES") == 1
    assert tb.counters.malformed_frames == 1
    assert "inside a frame header" in tb.events[-1][2]


def test_frame_claims_bytes_beyond_the_packet() -> None:
    tb = Table()
    pkt = packet([(1, 1, RATES.frame_id, rates(0.1, 0, 0))])
    assert tb.t.ingest(pkt[:-2]) == 0
    assert tb.counters.malformed_frames == 1 and tb.rx("AIR_RATES") == NEVER
    assert "claims 8 bytes" in tb.events[-1][2]


def test_trailing_bytes() -> None:
    tb = Table()
    assert tb.t.ingest(packet([(1, 1, RATES.frame_id, rates(0.1, 0, 0))]) + b"xyz") == 1
    assert tb.rx("AIR_RATES") == 1
    assert tb.counters.malformed_frames == 1
    assert "3 trailing bytes" in tb.events[-1][2]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_raise(data: bytes) -> None:
    tb = Table()
    got = tb.t.ingest(data)
    assert 0 <= got <= max(0, (data[2] | (data[3] << 8)) if len(data) >= 4 else 0)
    c = tb.counters
    assert c.malformed_frames >= c.unknown_id_frames + c.bad_length_frames


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([RATES.frame_id, DATA.frame_id, PILOT.frame_id, 0x123, 0x7FF]),
            st.integers(0, 15),
            st.integers(0, 12),
        ),
        max_size=10,
    ),
    st.integers(0, 8),
    st.binary(max_size=8),
)
def test_mutated_packets_never_raise(frames: list[tuple[int, int, int]], cut: int, tail: bytes) -> None:
    tb = Table()
    recs: list[tuple[int, int, int, bytes]] = []
    for i, (cid, ctr, length) in enumerate(frames):
        data = (bytes(7) + bytes([ctr << 4]) + bytes(8))[:length]
        recs.append((i, i, cid, data))
    pkt = packet(recs)
    pkt = pkt[: len(pkt) - cut] + tail
    tb.t.ingest(pkt)
    c = tb.counters
    assert c.frames_received >= c.duplicate_frames + c.unknown_id_frames + c.bad_length_frames
    assert c.malformed_frames >= c.unknown_id_frames + c.bad_length_frames


# -- bind / gather -----------------------------------------------------------------------------------


def test_gather_values_in_declared_order_and_freshness() -> None:
    tb = Table()
    b = tb.t.bind(
        [
            Input("AIR_DATA.a_y", 25.0),
            Input("AIR_RATES.p", 25.0),
            Input("AIR_RATES.r", 25.0),
            Input("AIR_DATA.counter", 25),
        ],
        "t",
    )
    assert b.picks == ((tb.t.index["AIR_DATA"], 0), (tb.t.index["AIR_RATES"], 0), (tb.t.index["AIR_RATES"], 1),
                       (tb.t.index["AIR_DATA"], 2))
    vals, fresh, all_fresh = tb.t.gather(b, 0)
    assert vals == (0.0, 0.0, 0.0, 0.0)
    assert fresh == (False, False, False, False) and all_fresh is False  # never received: stale
    tb.t.ingest(packet([(100 * MS, 1, RATES.frame_id, rates(0.25, -0.5, 0))]))
    tb.t.ingest(packet([(90 * MS, 2, DATA.frame_id, DATA.encode_c((0.75, 0.0), 3))]))
    vals, fresh, all_fresh = tb.t.gather(b, 110 * MS)
    assert vals == pytest.approx((0.75, 0.25, -0.5, 3), abs=5e-5)
    assert fresh == (True, True, True, True) and all_fresh
    # Exactly max_age old is still fresh; one ns more is stale.
    assert tb.t.gather(b, 115 * MS)[1] == (True, True, True, True)
    vals, fresh, all_fresh = tb.t.gather(b, 115 * MS + 1)
    assert fresh == (False, True, True, False) and not all_fresh
    assert vals == pytest.approx((0.75, 0.25, -0.5, 3), abs=5e-5)  # stale values are still handed over
    assert tb.t.gather(b, 125 * MS + 1)[1] == (False, False, False, False)


def test_ages_are_per_input() -> None:
    tb = Table()
    b = tb.t.bind([Input("AIR_RATES.p", 25.0), Input("AIR_RATES.r", 10.0)], "t")
    tb.t.ingest(packet([(0, 1, RATES.frame_id, rates(0.1, 0.2, 0))]))
    assert tb.t.gather(b, 15 * MS)[1:] == ((True, False), False)
    assert tb.t.gather(b, 10 * MS)[1:] == ((True, True), True)


def test_bind_fractional_ms() -> None:
    tb = Table()
    b = tb.t.bind([Input("AIR_RATES.p", 0.5)], "t")
    assert b.ages == ((tb.t.index["AIR_RATES"], 500_000),)


def test_bind_nothing() -> None:
    tb = Table()
    b = tb.t.bind([], "t")
    assert tb.t.gather(b, 123) == ((), (), True)


def test_bind_unknown_signal() -> None:
    tb = Table()
    with pytest.raises(CatalogueError, match="'q'"):
        tb.t.bind([Input("AIR_RATES.q", 10)], "t")
    with pytest.raises(CatalogueError, match="NOPE"):
        tb.t.bind([Input("NOPE.p", 10)], "t")


def test_an_identifier_too_wide_for_its_format_is_unknown() -> None:
    # Extended messages are keyed id | 1 << 31: a standard frame with bit 31 set must not alias one.
    tb = Table()
    pkt = stamped(pack_frames(1, [(0, RATES.frame_id | (1 << 31), 0, rates(0.1, 0.1, 0))]), 0)
    tb.t.ingest(pkt)
    assert tb.counters.unknown_id_frames == 1 and tb.rx("AIR_RATES") == NEVER


def test_error_frames_are_counted_not_decoded() -> None:
    # CAN_ERR_TRX (0x10) has SYNC's identifier and length: as data it would be taken for a SYNC.
    tb = Table()
    pkt = stamped(pack_frames(1, [(0, 0x10, FLAG_ERROR, bytes(8)), (0, 0x40, FLAG_ERROR, bytes(8))]), 0)
    tb.t.ingest(pkt)
    assert tb.counters.bus_errors == 1 and tb.counters.bus_off_events == 1 and tb.rx("SYNC") == NEVER
    assert [e[1] for e in tb.events] == ["bus_error", "bus_off"]


# -- rolling counters against the cycle time (AIR_RATES: 10 ms) --------------------------------------

PERIOD = 10 * MS


def feed_at(tb: Table, frames: Sequence[tuple[int, int]]) -> None:
    """AIR_RATES frames as (period number, counter): delivered at n cycle times (+0.2 ms)."""
    for i, (n, c) in enumerate(frames):
        tb.t.ingest(packet([(n * PERIOD + 200_000, i + 1, RATES.frame_id, rates(0.001 * i, 0.0, c))]))


@pytest.mark.parametrize("dropped", [1, 14, 15, 16, 17, 20, 31, 32, 100])
def test_dropped_frames_are_counted_by_the_counter_and_the_frame_after_them_is_taken(dropped: int) -> None:
    assert RATES.period_ns == PERIOD
    tb = Table()
    n_after = 4 + dropped
    feed_at(tb, [(0, 0), (1, 1), (2, 2), (3, 3), (n_after, n_after & 0xF), (n_after + 1, (n_after + 1) & 0xF)])
    # the counter sees the gap modulo 16; where it says "repeat" (15, 31 dropped), the time gap says it wrapped
    lost = dropped if dropped % 16 == 15 else dropped % 16
    assert tb.counters.lost_frames == lost
    assert tb.counters.duplicate_frames == 0  # the frame after the gap is fresh, and taken (15 used to be refused)
    assert tb.rx("AIR_RATES") == (n_after + 1) * PERIOD + 200_000
    assert [e[1] for e in tb.events] == (["lost_frames"] if lost else [])
    if lost:
        assert f"{lost} frames lost" in tb.events[0][2]


def test_a_sensor_resending_its_last_frame_every_period_is_a_repeat() -> None:
    # The 'stale' fault: the same frame, counter and all, at the message's rate; then the counter goes on.
    tb = Table()
    feed_at(tb, [(0, 5), (1, 6), (2, 6), (3, 6), (4, 6), (5, 7)])
    assert tb.counters.duplicate_frames == 3 and tb.counters.lost_frames == 0
    assert tb.rx("AIR_RATES") == 5 * PERIOD + 200_000


def test_a_sender_that_paused_lost_nothing() -> None:
    # A stalled plant (realtime) or a frame the bus held up: a long gap, the counter one step on. Nothing was lost.
    tb = Table()
    feed_at(tb, [(0, 5), (1, 6), (31, 7), (32, 8)])
    assert tb.counters.lost_frames == 0 and tb.counters.duplicate_frames == 0 and tb.events == []


def test_counter_steps() -> None:
    from flight_sw.executive.inputs import counter_steps

    assert counter_steps(3, 3, 16 * PERIOD, PERIOD) == 16  # wrapped once: 15 lost, not a repeat
    assert counter_steps(3, 3, 32 * PERIOD, PERIOD) == 32  # twice
    assert counter_steps(3, 3, PERIOD, PERIOD) == 0  # a repeat
    assert counter_steps(3, 3, 7 * PERIOD, PERIOD) == 0  # a repeat a while later is still one
    assert counter_steps(3, 4, 30 * PERIOD, PERIOD) == 1  # a sender that paused: the counter, not the clock
    assert counter_steps(3, 7, PERIOD, PERIOD) == 4  # the counter
    assert counter_steps(3, 3, 16 * PERIOD, 0) == 0  # event-driven: the counter alone
    assert counter_steps(3, 5, -PERIOD, PERIOD) == 2  # time going backwards says nothing: the counter alone


def test_a_controllers_own_report_does_not_move_the_bus_sequence_mark() -> None:
    # bus-off / restarted reach only the node, with no bus sequence number: a realtime frame's last_seq must stay
    # the last bus frame's, or a replay feeds that frame none of the bus frames it took in (found on bus_off runs)
    from bus.hubfaults import CAN_ERR_RESTARTED

    tb = Table()
    tb.t.ingest(packet([(10 * MS, 854, RATES.frame_id, rates(0.1, 0.2, 0)), (10 * MS, 855, DATA.frame_id,
                                                                             DATA.encode_c((0.5, 0.01), 0))]))
    tb.t.ingest(packet([(11 * MS, 0, CAN_ERR_RESTARTED, bytes(8), FLAG_ERROR)], sender=0))
    assert tb.t.last_seq == 855
    assert tb.counters.frames_received == 3
