"""In-process lockstep: the plant and the flight software in one Python process, no sockets.

A Monte Carlo campaign runs hundreds of flights; three processes and a hub per case would spend
most of the time in the kernel. This transport runs the *same* objects the processes run (``Plant``
with its ``begin_tick``/``feed``/``end_tick``, the executive behind a ``LockstepBarrier``) and
times every frame with the same ``BusModel.stamp`` the hub uses, under the same node ids. So a
case gives the same bus traffic, frame for frame, as ``fswemu run`` with the same scenario and seed
(tests/test_inproc.py checks it against a three-process run).

What it leaves out is what only the processes have: the MCAP log, realtime pacing, process
faults. Telemetry records are built (the executive's code path is the same) and dropped unless a
``TelemetryLink`` is given.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bus.catalogue import Catalogue
from bus.model import BusModel
from bus.telemetry import TelemetryLink
from bus.wire import FSW_NODE_ID, PLANT_NODE_ID, pack_frames
from flight_sw.config import build_flight_software
from flight_sw.executive.executive import Executive
from flight_sw.executive.timesource import LockstepBarrier, expected_inputs
from sim_plant.process import Plant


class InprocError(RuntimeError):
    pass


@dataclass
class InprocResult:
    ticks: int  # ticks the plant ran (fewer than scheduled when a model finished early)
    t_end_ns: int
    results: dict[str, dict[str, object]]  # per plant model: results() (e.g. the injection orbit)
    task_summaries: dict[str, dict[str, object]]  # per flight-software task: summary(), when it has one
    counters: dict[str, int]
    bus_frames: int
    bus_busy_ns: int
    frames: list[bytes] = field(default_factory=list)  # stamped FRAMES packets, when recorded


def run_inprocess(
    resolved: dict[str, Any],
    catalogue: Catalogue,
    *,
    record: bool = False,
    fsw_telemetry: TelemetryLink | None = None,
    plant_telemetry: TelemetryLink | None = None,
    on_tick: Callable[[int, Plant], None] | None = None,
) -> InprocResult:
    """Run one lockstep scenario to its end; ``record`` keeps every stamped packet (both directions).

    ``on_tick(k, plant)`` is called after each tick (design tools read the plant's state there).
    """
    if resolved["run"]["mode"] != "lockstep":
        raise InprocError("the in-process transport runs lockstep scenarios only (realtime needs the processes)")
    plant = Plant(resolved, catalogue)
    fsw = build_flight_software(resolved, catalogue)
    bus = BusModel(int(resolved["bus"]["bitrate"]), int(resolved["bus"]["data_bitrate"]))
    stamp = bus.stamp
    seq = 0
    to_plant: deque[bytes] = deque()
    packets: list[bytes] = []

    def wire(node: int, frames: list[tuple[int, int, int, bytes]]) -> bytes:
        nonlocal seq
        buf = bytearray(pack_frames(node, frames))
        s = stamp(buf, len(buf), node, seq)
        if s < 0:
            raise InprocError(f"node {node} sent a malformed packet")
        seq = s
        pkt = bytes(buf)
        if record:
            packets.append(pkt)
        return pkt

    def fsw_send(frames: list[tuple[int, int, int, bytes]]) -> None:
        to_plant.append(wire(FSW_NODE_ID, frames))

    n_ticks = int(resolved["run"]["n_ticks"])
    ex = Executive(
        fsw.schedule,
        fsw.tasks,
        catalogue,
        fsw.config,
        fsw_send,
        fsw_telemetry or TelemetryLink(None),
        injections=fsw.injections,
        cost_model=fsw.cost_model,
    )
    barrier = LockstepBarrier(
        ex,
        n_ticks,
        expected_inputs(
            catalogue, "PLANT", fsw.schedule.minor_period_ns, fsw.schedule.hyperperiod, fsw.consumed_messages
        ),
    )
    plant.start(plant_telemetry or TelemetryLink(None))
    k = 0
    while k < plant.ticks_run:
        barrier.feed(wire(PLANT_NODE_ID, plant.begin_tick(k)))
        while not plant.tick_complete(k):
            if not to_plant:
                raise InprocError(f"tick {k}: the flight software did not answer with FRAME_DONE {k}")
            if plant.feed(to_plant.popleft(), k):
                break
        plant.end_tick(k)
        if on_tick is not None:
            on_tick(k, plant)
        k += 1
    t_end = plant.t_end_ns
    ex.finish(ex.next_frame * ex.period_ns)
    summaries = fsw.task_summaries()
    return InprocResult(
        ticks=plant.ticks_run,
        t_end_ns=t_end,
        results={m.name: m.results(t_end, x) for m, x in zip(plant.models, plant.states, strict=True)},
        task_summaries=summaries,
        counters=ex.counters.as_dict(),
        bus_frames=bus.stats.frames,
        bus_busy_ns=bus.stats.busy_ns,
        frames=packets,
    )
