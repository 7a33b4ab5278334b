"""Time sources: what decides when the executive runs which minor frame, and feeds it its inputs.

All sources have one interface, ``run(executive) -> EndReason``, and drive the executive the same
way (``Executive.apply_plan``); they differ only in what says "frame k is due":

- ``LockstepSource``: the plant is the time master. Frame k runs when SYNC k *and* every input
  frame scheduled for tick k have arrived (the barrier is tied to the data, so the frames a
  minor frame consumes are the same in every run). A tick's frames travel in one packet;
  if that packet ends with an expected frame missing, the frame is counted as a barrier miss
  and the executive runs on the last good value (freshness limits then decide).
- ``RealtimeSource``: absolute deadlines on the monotonic clock; the frame consumes whatever was
  delivered before it started, and records the last hub sequence number it consumed so the
  run can be replayed bit-exact.
- replay (tools/replay): the log drives the frames (issue 7).

The lateness policy applies in all of them: in lockstep "late" means the simulated onboard CPU
is still busy (target-CPU emulation); in realtime it means the OS woke us up late.
"""

from __future__ import annotations

import errno
import time
from abc import ABC, abstractmethod
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

from bus import rtclock
from bus.catalogue import Catalogue
from bus.node import BusNode
from bus.wire import PKT_CONTROL, PKT_FRAMES, PKT_NODE, unpack_json
from flight_sw.executive.executive import Executive
from flight_sw.executive.lateness import plan
from flight_sw.executive.task import EVENT_ERROR, EVENT_INFO, EVENT_WARNING


def answer_hub(node: BusNode, ex: Executive, msg: dict[str, Any]) -> None:
    """A control message from the hub; a fault request it handed over (its number in ``req``) gets the
    executive's answer back, which the hub passes to whoever asked."""
    answer = ex.control(msg)
    if answer is not None and isinstance(msg.get("req"), int):
        node.control("inject_result", req=msg["req"], **{k: v for k, v in answer.items() if k != "op"})


@dataclass(frozen=True)
class EndReason:
    ok: bool
    text: str


def expected_inputs(
    catalogue: Catalogue,
    master: str,
    minor_period_ns: int,
    hyperperiod: int,
    consumed: Collection[str] | None = None,
) -> list[frozenset[int]]:
    """Per tick (over a cycle), the catalogue indices of the frames the master sends with that tick's SYNC.

    ``consumed``: only these messages (the ones the scheduled tasks read); the plant sends only what its
    models produce, so a message nobody reads must not hold the barrier.
    """
    msgs = [
        (i, m)
        for i, m in enumerate(catalogue.messages)
        if master in m.senders and m.name != "SYNC" and (consumed is None or m.name in consumed)
    ]
    cycle = hyperperiod
    for _, m in msgs:
        if m.period_ns and not m.per_tick:
            if m.period_ns % minor_period_ns:
                raise ValueError(
                    f"{m.name}: period {m.period_ns / 1e6:g} ms is not a whole number of "
                    f"minor frames ({minor_period_ns / 1e6:g} ms)"
                )
            n = m.period_ns // minor_period_ns
            cycle = cycle * n // _gcd(cycle, n)
    out = []
    for k in range(cycle):
        s = set()
        for i, m in msgs:
            if m.due(k * minor_period_ns):
                s.add(i)
        out.append(frozenset(s))
    return out


def _gcd(a: int, b: int) -> int:
    while b:
        a, b = b, a % b
    return a


class TimeSource(ABC):
    @abstractmethod
    def run(self, ex: Executive) -> EndReason:
        """Drive ``ex`` until its last frame (or until the bus says stop)."""


def _node_left(pkt: bytes, watch: str) -> str | None:
    info = unpack_json(pkt)
    if info.get("event") == "left" and info.get("name") == watch:
        return f"the {watch} left the bus ({info.get('why', 'gone')})"
    return None


class LockstepBarrier:
    """The lockstep barrier without a socket: feed it the bus packets, it runs the frames they complete.

    ``LockstepSource`` feeds it from the hub; the in-process transport of a Monte Carlo case feeds it
    directly, so both run the executive through exactly the same code. A SYNC with its ``last`` bit
    set ends the run after that frame (the plant finished early, e.g. the vehicle reached orbit).
    """

    def __init__(self, ex: Executive, n_frames: int, expected: list[frozenset[int]]) -> None:
        self.ex = ex
        self.n_frames = n_frames
        self.expected = expected
        inputs = ex.inputs
        self._sync_idx = inputs.index["SYNC"]
        self._tick = -1
        self._t = 0
        self._ready = 0
        self._last = False
        self._got: set[int] = set()
        self._skip_until = -1
        self._sync_candidate = -2  # an implausible SYNC tick, believed if the next SYNC follows it
        self._last_tick = -1  # the last SYNC believed, and its rolling counter
        self._last_ctr = 0
        self._sync_ctr_idx = inputs.messages[self._sync_idx].counter_index
        self.ended_early = False

    @property
    def done(self) -> bool:
        # stop_reason: a ground command (MAVLink abort) ended the run at this frame boundary
        return self.ex.next_frame >= self.n_frames or self.ex.stop_reason is not None

    def _on_frame(self, mi: int, t_ns: int) -> None:
        if mi == self._sync_idx:
            v = self.ex.inputs.values[mi]
            tick = int(v[0])
            ci = self._sync_ctr_idx
            if not self._plausible(tick, int(v[ci]) if ci is not None else 0, t_ns):
                return
            self._tick = tick
            self._last = bool(v[2])
            self._t = self._ready = t_ns
            self._got.clear()
        else:
            self._got.add(mi)
            if t_ns > self._ready:
                self._ready = t_ns

    def _plausible(self, tick: int, ctr: int, t_ns: int) -> bool:
        """A noisy SYNC must not make the executive give up frames for nothing, nor run one twice.

        A SYNC is believed when its tick advanced as far as its rolling counter did (lost SYNCs move
        both alike; a garbled tick does not), within max_sync_gap; or when the next SYNC follows it.
        """
        ex = self.ex
        k = ex.next_frame
        gap = ex.config.max_sync_gap
        if tick >= k:
            if tick == self._sync_candidate + 1:
                ok = True
            elif self._last_tick < 0:
                ok = tick - k <= gap
            else:
                d = tick - self._last_tick
                ok = 1 <= d <= gap and (d & 0xF) == ((ctr - self._last_ctr) & 0xF)
            if ok:
                self._sync_candidate = -2
                self._last_tick = tick
                self._last_ctr = ctr
                return True
        self._sync_candidate = tick
        ex.counters.sync_rejected += 1
        ex.inputs.report(
            "sync_implausible",
            0,
            f"SYNC says tick {tick} while frame {k} is next; not believed (a second SYNC in sequence would be)",
            t_ns,
        )
        return False

    def feed(self, pkt: bytes | bytearray | memoryview) -> None:
        """One FRAMES packet from the bus: ingest it and run the minor frame it completes, if any."""
        ex = self.ex
        inputs = ex.inputs
        inputs.ingest(pkt, self._on_frame)
        k = ex.next_frame
        tick = self._tick
        if tick < k:
            return  # no SYNC for k yet (frames of no tick, or a late duplicate)
        if tick > k:
            # SYNC of k never came: the ticks in between are lost. Give them up explicitly.
            ex.counters.lost_frames += tick - k
            ex.event(EVENT_WARNING, "sync_lost", f"SYNC {k}..{tick - 1} never arrived; frames skipped", t_ns=self._t)
            ex.give_up(range(k, tick), self._t)
            for lost in range(k, tick):
                ex.skip_frame(lost, self._t)
            k = tick
        missing = self.expected[k % len(self.expected)] - self._got
        if missing:
            ex.counters.barrier_misses += len(missing)
            names = ", ".join(sorted(inputs.messages[i].name for i in missing))
            ex.event(
                EVENT_WARNING,
                "barrier_miss",
                f"tick {k}: {names} did not arrive with SYNC; running on last values",
                t_ns=self._ready,
            )
        period = ex.period_ns
        t_sched = k * period
        start = t_sched if t_sched > ex.cpu_free_ns else ex.cpu_free_ns
        if k < self._skip_until:
            ex.skip_frame(k, start)  # given up (and counted) when the policy decided
        else:
            behind = (start - t_sched) // period
            p = plan(ex.config.policy, k, k + behind)
            if len(p.skipped):
                # The policy gives up frames whose SYNC has not come yet: each is answered
                # (FRAME_DONE, skipped) as it arrives, so the plant never waits.
                ex.give_up(p.skipped, start, p.enter_safe_mode)
                self._skip_until = p.run.start
                ex.skip_frame(k, start)
            else:
                if behind > 0:
                    ex.counters.multi_slot_catchups += 1  # a late frame run: catching up
                ex.run_frame(k, start, self._ready, catch_up=behind > 0, barrier_miss=bool(missing))
        if self._last and ex.next_frame < self.n_frames:
            self.n_frames = ex.next_frame  # the plant's last tick: stop after it
            self.ended_early = True
        self._tick = -1
        self._got.clear()


class LockstepSource(TimeSource):
    def __init__(self, node: BusNode, n_frames: int, expected: list[frozenset[int]], master: str = "plant") -> None:
        self.node = node
        self.n_frames = n_frames
        self.expected = expected
        self.master = master

    def run(self, ex: Executive) -> EndReason:
        barrier = LockstepBarrier(ex, self.n_frames, self.expected)
        recv = self.node.recv_packet
        # The stall watchdog is the host's business, not the simulation's: a plant that stops for a while
        # changes nothing in simulated time, but an operator wants to hear of it, and a dead one must end the run.
        warn_s = ex.config.stall_warn_s
        self.node.settimeout(warn_s if warn_s > 0 else None)
        silent_s = 0.0
        while not barrier.done:
            try:
                pkt = recv()
            except TimeoutError:
                silent_s += warn_s
                if silent_s <= warn_s:
                    ex.counters.master_stalls += 1
                    ex.event(
                        EVENT_WARNING,
                        "plant_stalled",
                        f"the {self.master} has sent nothing for {warn_s:g} s (wall clock) at frame {ex.next_frame}",
                        t_ns=ex.next_frame * ex.period_ns,
                    )
                    ex.telemetry.flush()
                if silent_s >= ex.config.stall_timeout_s > 0:
                    return EndReason(False, f"the {self.master} has been silent for {silent_s:g} s (stall timeout)")
                continue
            if silent_s:
                ex.event(
                    EVENT_INFO,
                    "plant_resumed",
                    f"the {self.master} is back after about {silent_s:g} s (wall clock) of silence",
                    t_ns=ex.next_frame * ex.period_ns,
                )
                silent_s = 0.0
            if not pkt:
                return EndReason(False, "the bus hub closed the connection")
            ptype = pkt[0]
            if ptype == PKT_FRAMES:
                barrier.feed(pkt)
            elif ptype == PKT_NODE:
                why = _node_left(pkt, self.master)
                if why:
                    ex.counters.master_lost += 1
                    ex.event(EVENT_ERROR, "plant_lost", f"{why}: no time master, the run cannot go on", t_ns=ex.now_ns)
                    return EndReason(False, why)
            elif ptype == PKT_CONTROL:
                answer_hub(self.node, ex, unpack_json(pkt))
        if ex.stop_reason is not None:
            return EndReason(True, ex.stop_reason)
        if barrier.ended_early:
            return EndReason(True, f"{_frames_text(ex, barrier.n_frames)} (the plant ended the run)")
        return EndReason(True, _frames_text(ex, self.n_frames))


def _frames_text(ex: Executive, n: int) -> str:
    """How many minor frames the run had, and, when the lateness policy gave some up, how many ran."""
    skipped = ex.counters.skipped_slots
    return f"{n} minor frames run" if not skipped else f"{n} minor frames: {n - skipped} run, {skipped} skipped"


class RealtimeSource(TimeSource):
    def __init__(
        self, node: BusNode, n_frames: int, epoch_ns: int, *, spin_ns: int = 50_000, master: str = "plant"
    ) -> None:
        self.node = node
        self.n_frames = n_frames
        self.epoch_ns = epoch_ns
        self.spin_ns = spin_ns
        self.master = master

    def sim_now(self) -> int:
        return time.monotonic_ns() - self.epoch_ns

    def run(self, ex: Executive) -> EndReason:
        rtclock.set_timer_slack_ns(1)
        sock = self.node.sock
        sock.setblocking(False)
        inputs = ex.inputs
        period = ex.period_ns
        epoch = self.epoch_ns
        policy = ex.config.policy
        n = self.n_frames
        mono = time.monotonic_ns
        sync_values = inputs.values
        sync_idx = inputs.index["SYNC"]
        rx = inputs.rx_ns
        sync_timeout = ex.config.sync_timeout_ns
        timed_out = False
        while ex.next_frame < n:
            if ex.stop_reason is not None:
                return EndReason(True, ex.stop_reason)  # a ground command ended the run at this boundary
            k = ex.next_frame
            rtclock.sleep_until(epoch + k * period, self.spin_ns)
            now = mono()
            due = (now - epoch) // period
            if due < k:
                ex.counters.same_slot_wakeups += 1
                continue
            while True:
                try:
                    pkt = sock.recv(65536)
                except BlockingIOError:
                    break
                except OSError as exc:
                    if exc.errno == errno.EAGAIN:
                        break
                    return EndReason(False, f"bus error: {exc}")
                if not pkt:
                    return EndReason(False, "the bus hub closed the connection")
                if pkt[0] == PKT_FRAMES:
                    inputs.ingest(pkt)
                elif pkt[0] == PKT_NODE:
                    why = _node_left(pkt, self.master)
                    if why and not sync_values[sync_idx][2]:
                        ex.counters.master_lost += 1
                        ex.event(EVENT_ERROR, "plant_lost", f"{why} before its last tick", t_ns=mono() - epoch)
                        return EndReason(False, why)
                    if why:
                        break  # its last SYNC is already in: run that frame, then stop below
                elif pkt[0] == PKT_CONTROL:
                    answer_hub(self.node, ex, unpack_json(pkt))
            t = now - epoch
            if sync_timeout and k:
                # No SYNC: the plant has stopped (or the bus has). The tasks' freshness limits degrade them;
                # this says why, once per outage.
                quiet = t - rx[sync_idx] > sync_timeout
                if quiet and not timed_out:
                    ex.counters.sync_timeouts += 1
                    ex.event(EVENT_WARNING, "sync_timeout", f"no SYNC for {sync_timeout / 1e6:g} ms", t_ns=t)
                elif timed_out and not quiet:
                    ex.event(EVENT_INFO, "sync_resumed", "SYNC is back", t_ns=t)
                timed_out = quiet
            ex.apply_plan(plan(policy, k, min(due, n - 1)), t, t)
            if sync_values[sync_idx][2] and ex.next_frame < n:
                n = ex.next_frame  # the plant's last tick has come: it has stopped, so do we
                self.n_frames = n
                return EndReason(True, f"{_frames_text(ex, n)} (the plant ended the run)")
        return EndReason(True, _frames_text(ex, n))
