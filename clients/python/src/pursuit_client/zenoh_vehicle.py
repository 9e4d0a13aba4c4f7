"""The vehicle's side of the pursuit service over Zenoh (``api/zenoh.md``), with
``eclipse-zenoh``: declare the liveliness token ``P/vehicles/{id}/alive``, put
observations on ``P/vehicles/{id}/observations``, receive plans from
``P/vehicles/{id}/plan`` (ordered by ``seq``; stale ones ignored) and problems from
``P/vehicles/{id}/problem``. A fleet manager may also put a mission on
``P/vehicles/{id}/mission``.

:func:`control_at` gives the control a plan holds at a vehicle-clock time, so a
simulated (or real) vehicle can track it; :class:`UnicycleSim` is a tiny exact-arc
unicycle for examples and tests.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from .models import Mission, Plan

JSON = Dict[str, Any]


def _zenoh():
    try:
        import zenoh  # type: ignore[import-not-found]
    except ImportError as e:  # pragma: no cover - exercised without the extra only
        raise ImportError("ZenohVehicle needs eclipse-zenoh: pip install 'pursuit-client[zenoh]'") from e
    return zenoh


def zenoh_config(connect: Optional[List[str]] = None, listen: Optional[List[str]] = None, mode: str = "peer"):
    """A Zenoh config: ``mode``, explicit ``connect`` / ``listen`` endpoints
    (``tcp/127.0.0.1:7447``) and multicast scouting off, as the service's own tests do."""
    zenoh = _zenoh()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class ZenohVehicle:
    """One vehicle's Zenoh link to the service.

    >>> with ZenohVehicle("r1", connect=["tcp/127.0.0.1:7447"]) as car:
    ...     car.observe({"t": 0.0, "pose": {"x": 0, "y": 0, "theta": 0}})
    ...     plan = car.wait_plan(timeout=5)
    """

    def __init__(
        self,
        vehicle_id: str,
        connect: Optional[List[str]] = None,
        prefix: str = "pursuit",
        session: Any = None,
        on_plan: Optional[Callable[[Plan], None]] = None,
    ):
        zenoh = _zenoh()
        self.id = vehicle_id
        self.prefix = prefix
        self._own_session = session is None
        self.session = session if session is not None else zenoh.open(zenoh_config(connect=connect))
        self._lock = threading.Condition()
        self._plan: Optional[Plan] = None
        self.problems: List[JSON] = []
        self._on_plan = on_plan
        base = f"{prefix}/vehicles/{vehicle_id}"
        self._token = self.session.liveliness().declare_token(f"{base}/alive")
        self._obs_pub = self.session.declare_publisher(f"{base}/observations")
        self._plan_sub = self.session.declare_subscriber(f"{base}/plan", self._plan_sample)
        self._problem_sub = self.session.declare_subscriber(f"{base}/problem", self._problem_sample)
        self._mission_key = f"{base}/mission"

    # --- callbacks (Zenoh threads) -----------------------------------------
    def _plan_sample(self, sample: Any) -> None:
        plan = Plan.from_dict(json.loads(sample.payload.to_string()))
        with self._lock:
            if self._plan is not None and plan.seq <= self._plan.seq:
                return
            self._plan = plan
            self._lock.notify_all()
        if self._on_plan:
            self._on_plan(plan)

    def _problem_sample(self, sample: Any) -> None:
        with self._lock:
            self.problems.append(json.loads(sample.payload.to_string()))
            self._lock.notify_all()

    # --- API ---------------------------------------------------------------
    @property
    def plan(self) -> Optional[Plan]:
        """The newest plan received (highest ``seq``)."""
        with self._lock:
            return self._plan

    def observe(self, observation: JSON) -> None:
        """Puts one ``Observation`` (``{"t", "pose"?, "odometry"?, ...}``)."""
        zenoh = _zenoh()
        self._obs_pub.put(json.dumps(observation), encoding=zenoh.Encoding.APPLICATION_JSON)

    def put_mission(self, mission: Mission) -> None:
        """Puts a mission on ``P/vehicles/{id}/mission`` (what a fleet manager may do)."""
        zenoh = _zenoh()
        self.session.put(self._mission_key, json.dumps(mission.to_dict()), encoding=zenoh.Encoding.APPLICATION_JSON)

    def wait_plan(
        self, timeout: float = 10.0, where: Optional[Callable[[Plan], bool]] = None, after_seq: int = -1
    ) -> Plan:
        """Blocks until a plan with ``seq > after_seq`` (and ``where(plan)``) arrives.

        Raises ``TimeoutError`` after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                p = self._plan
                if p is not None and p.seq > after_seq and (where is None or where(p)):
                    return p
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no matching plan for {self.id} within {timeout} s")
                self._lock.wait(left)

    def close(self) -> None:
        """Undeclares everything (the token's loss tells the service the link is gone)."""
        for x in (self._plan_sub, self._problem_sub, self._obs_pub, self._token):
            try:
                x.undeclare()
            except Exception:  # already closed with the session
                pass
        if self._own_session:
            self.session.close()

    def __enter__(self) -> "ZenohVehicle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def control_at(plan: Plan, t: float) -> Tuple[float, float]:
    """The control ``(v, omega)`` the plan holds at vehicle-clock time ``t``: point *i*
    carries the control held until point *i+1*; before the start or after the end, the
    first / last point's control (a ``stopped`` plan holds zeros)."""
    traj = plan.trajectory
    if not traj:
        return 0.0, 0.0
    tau = t - plan.t0
    chosen = traj[0]
    for p in traj:
        if p.t <= tau:
            chosen = p
        else:
            break
    return chosen.v, chosen.omega


class UnicycleSim:
    """Exact-arc unicycle ``ẋ = v cosθ, ẏ = v sinθ, θ̇ = ω`` with speed limits."""

    def __init__(self, x: float, y: float, theta: float, v_max: float, omega_max: float):
        self.x, self.y, self.theta = x, y, theta
        self.v, self.omega = 0.0, 0.0
        self.v_max, self.omega_max = v_max, omega_max

    def step(self, v: float, omega: float, dt: float) -> None:
        v = min(max(v, 0.0), self.v_max)
        omega = min(max(omega, -self.omega_max), self.omega_max)
        if abs(omega) < 1e-9:
            self.x += v * math.cos(self.theta) * dt
            self.y += v * math.sin(self.theta) * dt
        else:
            th1 = self.theta + omega * dt
            self.x += v / omega * (math.sin(th1) - math.sin(self.theta))
            self.y -= v / omega * (math.cos(th1) - math.cos(self.theta))
            self.theta = th1
        self.v, self.omega = v, omega

    def observation(self, t: float) -> JSON:
        """An observation with a camera pose fix and odometry."""
        return {
            "t": t,
            "pose": {"x": self.x, "y": self.y, "theta": self.theta},
            "odometry": {"v": self.v, "omega": self.omega},
        }
