"""The tasks the flight software can schedule, by the names schedule tables use."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from bus.schema import ConfigError
from flight_sw.executive.schedule import Schedule
from flight_sw.executive.task import Task

TASK_NAMES = ("lateral_law", "attitude_ref", "housekeeping", "guidance", "robot_joint", "mavlink")
# The section a task reads, where it is not the task's name ([robot] is shared with the plant's robot model).
SECTION_OF = {"robot_joint": "robot"}


def task_sections() -> dict[str, dict[str, Any]]:
    """Scenario sections owned by tasks (section name = task name)."""
    from flight_sw.apps.attitude_ref.task import SECTION as ATT
    from flight_sw.apps.guidance.task import SECTION as GUID
    from flight_sw.apps.lateral.task import SECTION as LAT
    from flight_sw.apps.mavlink.task import SECTION as MAV
    from flight_sw.apps.robot.task import SECTION as ROBOT

    return {
        "lateral_law": LAT,
        "attitude_ref": ATT,
        "housekeeping": {},
        "guidance": GUID,
        "robot": ROBOT,
        "mavlink": MAV,
    }


def build_tasks(names: Iterable[str], resolved: dict[str, Any], base: Path, schedule: Schedule) -> dict[str, Task]:
    tasks: dict[str, Task] = {}
    for name in names:
        section = resolved.get(SECTION_OF.get(name, name), {})
        try:
            if name == "lateral_law":
                from flight_sw.apps.lateral.task import LateralLawTask

                tasks[name] = LateralLawTask.from_config(section, base)
            elif name == "attitude_ref":
                from flight_sw.apps.attitude_ref.task import AttitudeRefTask

                tasks[name] = AttitudeRefTask.from_config(section, base)
            elif name == "guidance":
                from flight_sw.apps.guidance.task import GuidanceTask

                tasks[name] = GuidanceTask.from_config(section, base)
            elif name == "robot_joint":
                from flight_sw.apps.robot.task import RobotJointTask

                tasks[name] = RobotJointTask.from_config(
                    section, base, schedule.task_period_ns(name), schedule.minor_period_ns
                )
            elif name == "housekeeping":
                from flight_sw.apps.housekeeping.task import HousekeepingTask

                tasks[name] = HousekeepingTask.from_config(section, base, schedule.minor_period_ns)
            elif name == "mavlink":
                from flight_sw.apps.mavlink.task import MavlinkTask

                tasks[name] = MavlinkTask.from_config(section, base, schedule, resolved)
            else:
                raise ConfigError(f"no task named {name!r}")
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    return tasks
