"""The one interface every physical model implements, so the plant process can host any mix.

A model owns its state vector (plain floats: the plant step is on the lockstep critical path,
and small numpy arrays cost ~20x more per operation than floats at this size), its actuator
inputs (set from bus frames at their delivery time), its sensor messages and its truth record.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence


class PlantModel(ABC):
    name: str  # used in topics: /plant/<name>/truth
    truth_fields: tuple[tuple[str, int], ...]  # (field, size): the truth record layout
    actuator_messages: tuple[str, ...] = ()  # catalogue messages this model consumes
    sensor_messages: tuple[str, ...] = ()  # catalogue messages this model produces

    @abstractmethod
    def initial_state(self) -> list[float]: ...

    @abstractmethod
    def derivatives(self, t: float, x: Sequence[float]) -> list[float]:
        """dx/dt at time t (s) with the actuator inputs currently held."""

    @abstractmethod
    def actuate(self, message: str, values: Sequence[float], t_ns: int) -> None:
        """A consumed frame was delivered at t_ns: update the held inputs."""

    @abstractmethod
    def sensors(self, message: str, t_ns: int, x: Sequence[float]) -> tuple[float, ...]:
        """Values (DBC order, without 'counter') of a sensor message sampled at t_ns."""

    @abstractmethod
    def truth(self, t_ns: int, x: Sequence[float]) -> list[float]:
        """Flat truth record in ``truth_fields`` order."""

    def fastest_modes(self) -> list[tuple[complex, str]]:
        """Eigenvalues (1/s) of the model's fastest dynamics, each with the keys that set it: the plant checks
        that its fixed RK4 sub-step keeps every damped mode damped (sim_plant/integrator.py). Default none."""
        return []

    def discrete_update(self, t_ns: int, x: list[float]) -> list[float]:
        """Events at a step boundary (staging, impulses); default none."""
        return x

    def results(self, t_ns: int, x: Sequence[float]) -> dict[str, object]:
        """End-of-run results for summary.json (e.g. injection orbit); default none."""
        return {}

    def finished(self, t_ns: int, x: Sequence[float]) -> bool:
        """True when the model has nothing left to simulate (the run may end early)."""
        return False
