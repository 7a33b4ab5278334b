"""Executive counters, named for what they count (after cFS SCH housekeeping telemetry)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(slots=True)
class Counters:
    slots_processed: int = 0  # minor frames whose activities ran
    skip_events: int = 0  # times the lateness policy jumped ahead
    skipped_slots: int = 0  # minor frames not run because of those jumps
    skipped_activations: int = 0  # activations released in those frames, not run
    multi_slot_catchups: int = 0  # wake-ups that ran more than one minor frame back to back
    same_slot_wakeups: int = 0  # wake-ups before the next slot was due (slept again)
    frame_overruns: int = 0  # minor frames whose work took longer than the minor frame
    consecutive_frame_overruns: int = 0  # current run of overrunning frames
    max_consecutive_frame_overruns: int = 0
    budget_overruns: int = 0  # activations over their budget (all tasks), as measured on this host
    target_budget_overruns: int = 0  # ... on the onboard computer (simulated in lockstep; = host in realtime)
    target_frame_overruns: int = 0
    target_consecutive_frame_overruns: int = 0
    target_max_consecutive_frame_overruns: int = 0
    target_peak_frame_exec_ns: int = 0
    peak_lateness_ns: int = 0  # worst minor-frame start lateness
    peak_frame_exec_ns: int = 0  # longest minor-frame execution (by the overrun clock): peak utilisation
    safe_mode_entries: int = 0
    safe_mode: int = 0  # 1 while in safe mode
    frames_received: int = 0
    frames_sent: int = 0
    malformed_frames: int = 0  # unknown ID + wrong length + undecodable
    unknown_id_frames: int = 0
    bad_length_frames: int = 0
    lost_frames: int = 0  # gaps in rolling counters
    duplicate_frames: int = 0  # repeated rolling counter
    barrier_misses: int = 0  # lockstep: expected input frames missing when the tick's data was complete
    stale_inputs: int = 0  # activations that had at least one stale declared input
    injected_faults: int = 0
    bus_errors: int = 0  # error frames seen on the bus (CRC and other protocol errors)
    bus_off_events: int = 0  # this node's CAN controller went bus-off
    input_rejects: int = 0  # frames the input monitors refused (the last good value is kept)
    invalid_inputs: int = 0  # ... a signal at full scale: saturated, or the sensor's not-available pattern (NaN)
    out_of_range_inputs: int = 0  # ... a signal outside its plausibility limits
    step_rejects: int = 0  # ... a signal that jumped more than its step limit since the last good frame
    frozen_inputs: int = 0  # ... a payload repeated unchanged (counter aside) for too many frames: a stuck sensor
    sync_rejected: int = 0  # lockstep: SYNC frames whose tick was implausible (noisy SYNC)
    master_stalls: int = 0  # lockstep: the time master (plant) went quiet for longer than the stall watchdog
    sync_timeouts: int = 0  # realtime: no SYNC for longer than the SYNC timeout
    master_lost: int = 0  # the time master (plant) left the bus before the end of the run
    slices: int = 0  # continuation slices run for resumable activities
    deadline_misses: int = 0  # releases of a resumable activity whose previous job was unfinished

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def __getitem__(self, key: str) -> int:
        return int(getattr(self, key))
