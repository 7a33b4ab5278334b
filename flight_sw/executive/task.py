"""The contract between the executive and a task.

A task declares what it reads (catalogue signals, each with a freshness limit) and what it
writes (whole catalogue messages). It never sees the bus, a socket or a clock: each activation
gets a ``TaskContext`` with simulation time, the declared inputs in declared order and whether
each is fresh, and returns one value tuple per declared output (or None: nothing to send this
time). The executive encodes, stamps rolling counters, queues the frames and times the call.
That is what makes replay possible: a task's behaviour is a function of its configuration and
the frames it was given.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

EVENT_DEBUG = 1
EVENT_INFO = 2
EVENT_WARNING = 3
EVENT_ERROR = 4
EVENT_FATAL = 5


@dataclass(frozen=True)
class Input:
    signal: str  # "MESSAGE.signal" in the catalogue
    max_age_ms: float  # older than this (simulation time since delivery) is stale
    optional: bool = False  # may legitimately never come (e.g. guidance commands): not counted as stale


@dataclass(frozen=True)
class Output:
    message: str  # the task supplies every signal of the message except 'counter', in DBC order
    # Two sends of the output are at least this many activations of the task apart (it returns None for it in
    # between). The bus analysis takes the output's period from it: a task that decimates must declare it.
    every: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"output {self.message}: every = {self.every!r} must be a whole number >= 1")


@dataclass(frozen=True)
class Tunable:
    """A value the ground may change while the software runs (the MAVLink parameter protocol).

    ``set`` is only ever called between two minor frames (never during an activation), with a value
    already checked against ``minimum``..``maximum`` (and whole, when ``integer``); it may still refuse
    by raising ValueError, whose text says why (e.g. the budgets of a frame would exceed the frame).
    Names are MAVLink param_ids: at most 16 characters, upper case by convention (LAT_LIM_ROLL).
    """

    get: Callable[[], float]
    set: Callable[[float], None]
    minimum: float
    maximum: float
    description: str
    integer: bool = False


@dataclass
class TaskContext:
    frame: int = 0  # minor-frame index
    t_ns: int = 0  # scheduled start of this minor frame (simulation ns)
    period_ns: int = 0  # the task's nominal period (its δt)
    values: tuple[float, ...] = ()  # declared inputs, in declared order (last value received, 0 if never)
    fresh: tuple[bool, ...] = ()  # per declared input
    all_fresh: bool = True
    counters: Any = field(default_factory=dict)  # executive counters, read like a mapping (housekeeping)
    events: list[tuple[int, str, str]] = field(default_factory=list)  # (level, name, text) raised by the task
    # Resumable activities (schedule: resumable = true). slice: 0 at a release, then 1, 2, ... for the
    # continuations; the task sets ``more`` to be resumed in the next minor frame. deadline_missed: this
    # release found the previous job unfinished (the executive has counted and reported it; the task
    # applies its own fallback).
    slice: int = 0
    more: bool = False
    deadline_missed: bool = False
    # Units of work done in this activation (e.g. guidance's predictor runs), for the target-CPU cost
    # model's per-unit term (schedule: cost_per_unit_us). Reset to 0 before each activation.
    work: int = 0

    def event(self, name: str, text: str, level: int = EVENT_INFO) -> None:
        self.events.append((level, name, text))


class Task(ABC):
    """Base class of every scheduled task. Subclasses set ``name``, ``inputs`` and ``outputs``.

    ``inputs`` and ``outputs`` may be class attributes or, where the configuration decides them (a freshness
    limit, an output's ``every``), set per instance in ``__init__``: the executive and the tools read them from
    the built task."""

    name: ClassVar[str]
    inputs: tuple[Input, ...] = ()
    outputs: tuple[Output, ...] = ()

    @abstractmethod
    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        """One activation; returns one entry per declared output."""

    def describe(self) -> dict[str, object]:
        """What the run metadata records about this task's configuration."""
        return {}

    def tunables(self) -> Mapping[str, Tunable]:
        """Parameters the ground may change at a frame boundary (name -> Tunable); none by default."""
        return {}
