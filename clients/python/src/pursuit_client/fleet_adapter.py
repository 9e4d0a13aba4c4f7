"""An Open-RMF fleet adapter's robot API, in the shape of ``fleet_adapter_template``'s
``RobotAPI`` (``position``, ``navigate``, ``stop``, ``navigation_remaining_duration``,
``navigation_completed``, ``battery_soc``, ``check_connection``), backed by the pursuit
service: navigation is a mission (a fixed ``goal``, or a moving target with
:meth:`RobotAPI.intercept`), stopping cancels it, and the remaining duration is the
service's ETA.

The template's fleet adapter calls these from its update loop; every method answers at
once (no blocking on motion) and returns ``None`` / ``False`` when the service cannot
be reached, as the template expects.
"""

from __future__ import annotations

import math
from typing import List, Optional

from .client import PursuitClient, PursuitError
from .models import Mission, Obstacle, Point, Target

#: Modes in which a vehicle has finished its navigation.
DONE_MODES = ("intercepted",)


class RobotAPI:
    """``RobotAPI(prefix, user, password)`` as in the template; ``prefix`` is the
    service's base URL and ``password`` its bearer token (``user`` is unused)."""

    def __init__(self, prefix: str, user: str = "", password: Optional[str] = None, timeout: float = 10.0):
        self.client = PursuitClient(prefix, token=password or None, timeout=timeout)
        self.connected = self.check_connection()

    def check_connection(self) -> bool:
        """Whether the service is ready."""
        try:
            return self.client.ready()
        except Exception:
            return False

    def position(self, robot_name: str) -> Optional[List[float]]:
        """``[x, y, theta]`` (m, m, rad) of the robot's latest estimate, or ``None``."""
        try:
            e = self.client.vehicle(robot_name).estimate
        except Exception:
            return None
        return None if e is None else [e.x, e.y, e.theta]

    def navigate(
        self,
        robot_name: str,
        pose: List[float],
        map_name: str = "",
        speed_limit: float = 0.0,
        obstacles: Optional[List[Obstacle]] = None,
    ) -> bool:
        """Sends the robot to ``pose`` (``[x, y]`` or ``[x, y, theta]``; the heading is
        not controlled): a mission with a fixed goal. ``map_name`` and ``speed_limit``
        are accepted for the template's signature (limits are the vehicle's)."""
        mission = Mission(goal=Point(float(pose[0]), float(pose[1])), obstacles=list(obstacles or []))
        return self._set(robot_name, mission)

    def intercept(self, robot_name: str, target: Target, obstacles: Optional[List[Obstacle]] = None) -> bool:
        """Sends the robot after a moving target (intercept, then track)."""
        return self._set(robot_name, Mission(target=target, obstacles=list(obstacles or [])))

    def _set(self, robot_name: str, mission: Mission) -> bool:
        try:
            self.client.set_mission(robot_name, mission)
            return True
        except Exception:
            return False

    def stop(self, robot_name: str) -> bool:
        """Cancels the mission: the service sends a ``stopped`` plan at once. ``True``
        also when there was no mission to cancel (the robot is stopped either way)."""
        try:
            self.client.cancel(robot_name)
            return True
        except PursuitError as e:
            return e.status == 404 and self._registered(robot_name)
        except Exception:
            return False

    def _registered(self, robot_name: str) -> bool:
        try:
            self.client.vehicle(robot_name)
            return True
        except Exception:
            return False

    def navigation_remaining_duration(self, robot_name: str) -> float:
        """Seconds until the robot reaches its goal / intercepts its target (the
        service's ETA); ``0.0`` when done, ``math.inf`` when it cannot."""
        if self.navigation_completed(robot_name):
            return 0.0
        try:
            eta = self.client.eta(robot_name)
        except Exception:
            return math.inf
        return math.inf if eta is None else eta

    def navigation_completed(self, robot_name: str) -> bool:
        """Whether the robot has arrived: its mission is ``done`` (a goal reached; the
        service then stops the robot), or its current plan says ``intercepted``."""
        try:
            v = self.client.vehicle(robot_name)
        except Exception:
            return False
        return v.mission is not None and (v.mission.status == "done" or v.mode in DONE_MODES)

    def battery_soc(self, robot_name: str) -> Optional[float]:
        """State of charge in [0, 1]; the service does not know it (``None``)."""
        return None
