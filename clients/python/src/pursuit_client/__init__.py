"""Python client of the pursuit planning service.

- :class:`PursuitClient`: HTTP (register / mission with ``If-Match`` / cancel / ETA /
  intercept-time / plan, a paging iterator over the vehicles, and an iterator over the
  server-sent event streams);
- :mod:`pursuit_client.models`: typed dataclasses of the wire contract;
- :class:`pursuit_client.zenoh_vehicle.ZenohVehicle`: a vehicle's side over Zenoh
  (needs the ``zenoh`` extra, ``eclipse-zenoh``);
- :class:`pursuit_client.fleet_adapter.RobotAPI`: an Open-RMF ``fleet_adapter_template``
  style adapter (position, navigate, stop, remaining duration).
"""

from .client import PreconditionFailed, PursuitClient, PursuitError
from .models import (
    MISSION_STATUSES,
    Estimate,
    Event,
    InterceptResult,
    Limits,
    Mission,
    MissionTransition,
    Obstacle,
    Plan,
    PlanResult,
    Point,
    State,
    Target,
    TrajectoryPoint,
    Vehicle,
    VehicleConfig,
    VehiclePage,
    Weights,
)

__all__ = [
    "PursuitClient",
    "PursuitError",
    "PreconditionFailed",
    "MISSION_STATUSES",
    "Estimate",
    "Event",
    "InterceptResult",
    "Limits",
    "Mission",
    "MissionTransition",
    "Obstacle",
    "Plan",
    "PlanResult",
    "Point",
    "State",
    "Target",
    "TrajectoryPoint",
    "Vehicle",
    "VehicleConfig",
    "VehiclePage",
    "Weights",
]
