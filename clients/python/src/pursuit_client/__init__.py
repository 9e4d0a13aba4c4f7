"""Python client of the pursuit planning service.

- :class:`PursuitClient`: HTTP (register / mission / cancel / ETA / intercept-time /
  plan, and an iterator over the server-sent event streams);
- :mod:`pursuit_client.models`: typed dataclasses of the wire contract;
- :class:`pursuit_client.zenoh_vehicle.ZenohVehicle`: a vehicle's side over Zenoh
  (needs the ``zenoh`` extra, ``eclipse-zenoh``);
- :class:`pursuit_client.fleet_adapter.RobotAPI`: an Open-RMF ``fleet_adapter_template``
  style adapter (position, navigate, stop, remaining duration).
"""

from .client import PursuitClient, PursuitError
from .models import (
    Estimate,
    Event,
    InterceptResult,
    Limits,
    Mission,
    Obstacle,
    Plan,
    PlanResult,
    Point,
    State,
    Target,
    TrajectoryPoint,
    Vehicle,
    VehicleConfig,
    Weights,
)

__all__ = [
    "PursuitClient",
    "PursuitError",
    "Estimate",
    "Event",
    "InterceptResult",
    "Limits",
    "Mission",
    "Obstacle",
    "Plan",
    "PlanResult",
    "Point",
    "State",
    "Target",
    "TrajectoryPoint",
    "Vehicle",
    "VehicleConfig",
    "Weights",
]
