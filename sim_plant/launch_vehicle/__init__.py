"""VLS-class four-stage solid launch vehicle: the plant model and its pure helpers.

- ``model.LaunchVehicle`` (PlantModel, section [launch_vehicle], ``model.SECTION``);
- ``data``: the vehicle data file vls.toml (every number, with its source), motors, mass budget,
  ``data_table()`` (README's table);
- ``earth``: site, launch frame L, Euler angles <-> direction, J2 gravity (frames documented there);
- ``atmosphere``: U.S. Standard Atmosphere 1976;
- ``orbit``: ``orbit_elements(r, v, mu)`` and ``state_from_elements``;
- ``flight``: fly the model without the bus (tests, design tools).

The flight software does not import this package (separate process): README.md states every frame,
convention and equation an onboard predictor needs to replicate.
"""

from bus._accel import extend_path

extend_path(__path__, __name__)  # the compiled hot path, when built and fresh (bus/_accel.py)
