"""Typed models of the pursuit wire contract (``api/openapi.json``).

Every model is a dataclass with ``to_dict()`` (the JSON body, optional fields left out
when unset) and ``from_dict()`` (tolerant: unknown fields, which the service may add as
the contract is extended, are ignored). SI units throughout: metres, seconds, radians;
world frame with ``theta`` counter-clockwise from +x.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Dict, List, Optional, Type, TypeVar

T = TypeVar("T")

JSON = Dict[str, Any]


def _pick(cls: Type[T], data: JSON) -> Dict[str, Any]:
    names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    return {k: v for k, v in data.items() if k in names}


def _drop_none(d: JSON) -> JSON:
    return {k: v for k, v in d.items() if v is not None}


class _Flat:
    """A model whose JSON is its fields (unset optional ones left out)."""

    def to_dict(self) -> JSON:
        return _drop_none(asdict(self))  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: Type[T], d: JSON) -> T:
        return cls(**_pick(cls, d))


@dataclass
class State(_Flat):
    """Unicycle state: position (m), heading (rad), speed (m/s), turn rate (rad/s)."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0


@dataclass
class Limits(_Flat):
    """Actuation limits: ``v_max`` (m/s), ``omega_max`` (rad/s), optional rate limits."""

    v_max: float
    omega_max: float
    a_max: Optional[float] = None
    alpha_max: Optional[float] = None


@dataclass
class Target(_Flat):
    """A target at ``(x, y)`` (m) moving at ``(vx, vy)`` (m/s), turning at ``turn_rate``."""

    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    turn_rate: float = 0.0

    def advanced(self, dt: float) -> "Target":
        """The same motion seen ``dt`` seconds later (position and rotated velocity)."""
        p = self.position(dt)
        c, s = math.cos(self.turn_rate * dt), math.sin(self.turn_rate * dt)
        return Target(p.x, p.y, c * self.vx - s * self.vy, s * self.vx + c * self.vy, self.turn_rate)

    def position(self, t: float) -> "Point":
        """Closed-form position at ``t`` seconds (constant speed and turn rate)."""
        w = self.turn_rate
        if abs(w) < 1e-9:
            return Point(self.x + self.vx * t, self.y + self.vy * t)
        s, c = math.sin(w * t), math.cos(w * t)
        return Point(
            self.x + (self.vx * s - self.vy * (1.0 - c)) / w,
            self.y + (self.vy * s + self.vx * (1.0 - c)) / w,
        )


@dataclass
class Point(_Flat):
    x: float
    y: float


@dataclass
class Obstacle(_Flat):
    """A circle (``x``, ``y``, ``radius``) or polygon (``vertices``), optionally moving."""

    shape: str = "circle"
    x: Optional[float] = None
    y: Optional[float] = None
    radius: Optional[float] = None
    vertices: Optional[List[List[float]]] = None
    vx: float = 0.0
    vy: float = 0.0
    buffer: Optional[float] = None
    id: Optional[str] = None

    @classmethod
    def circle(cls, x: float, y: float, radius: float, vx: float = 0.0, vy: float = 0.0) -> "Obstacle":
        return cls(shape="circle", x=x, y=y, radius=radius, vx=vx, vy=vy)

    @classmethod
    def polygon(cls, vertices: List[List[float]], vx: float = 0.0, vy: float = 0.0) -> "Obstacle":
        return cls(shape="polygon", vertices=[list(v) for v in vertices], vx=vx, vy=vy)

    def to_dict(self) -> JSON:
        d: JSON = {"shape": self.shape, "vx": self.vx, "vy": self.vy}
        if self.shape == "circle":
            d.update(x=self.x, y=self.y, radius=self.radius)
        else:
            d["vertices"] = self.vertices
        return _drop_none({**d, "buffer": self.buffer, "id": self.id})


@dataclass
class Weights(_Flat):
    """Cost weights (absent: the planner's defaults)."""

    wt: Optional[float] = None
    wd: Optional[float] = None
    wv: Optional[float] = None
    wb: Optional[float] = None


@dataclass
class TrajectoryPoint(_Flat):
    """State at ``t`` (s from the plan's start) and the control held until the next point."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


@dataclass
class Plan:
    """A vehicle's plan; ``t0`` / ``valid_until`` on the vehicle's clock."""

    vehicle: str
    seq: int
    t0: float
    valid_until: float
    mode: str
    trajectory: List[TrajectoryPoint]
    raw: JSON = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, d: JSON) -> "Plan":
        return cls(
            vehicle=d["vehicle"],
            seq=d["seq"],
            t0=d["t0"],
            valid_until=d["valid_until"],
            mode=d["mode"],
            trajectory=[TrajectoryPoint.from_dict(p) for p in d.get("trajectory", [])],
            raw=d,
        )


@dataclass
class Estimate(_Flat):
    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    slip_ratio: float = 0.0
    slip_angle: float = 0.0
    covariance: List[float] = field(default_factory=list, repr=False)


MISSION_STATUSES = ("pending", "intercepting", "tracking", "done", "infeasible", "cancelled")


@dataclass
class MissionTransition(_Flat):
    """One entry of a mission's ``history``: the ``status`` entered, the vehicle-clock
    time ``t`` it refers to (``None`` when the vehicle was never heard), the service's
    wall-clock time ``at`` (UNIX s) and the plan ``seq`` current then."""

    status: str
    at: float
    seq: int = 0
    t: Optional[float] = None


@dataclass
class Mission:
    """A target to intercept and track (or a fixed goal) and the known obstacles;
    ``track_for`` (s, with a target) ends the mission that long after the capture.

    As the service answers it (``MissionState``): ``status`` (one of
    :data:`MISSION_STATUSES`), ``eta`` (vehicle-clock time, s, of the current plan's
    predicted intercept; ``None`` when it predicts none), ``revision``, ``history``
    (:class:`MissionTransition`, oldest first) and ``etag`` (the strong ``ETag``, pass it
    as ``if_match`` to write conditionally).
    """

    target: Optional[Target] = None
    goal: Optional[Point] = None
    obstacles: List[Obstacle] = field(default_factory=list)
    t: Optional[float] = None
    track_for: Optional[float] = None
    status: Optional[str] = None
    eta: Optional[float] = None
    etag: Optional[str] = None
    revision: Optional[int] = None
    history: List[MissionTransition] = field(default_factory=list)
    raw: JSON = field(default_factory=dict, repr=False)

    def to_dict(self) -> JSON:
        d: JSON = {"obstacles": [o.to_dict() for o in self.obstacles]}
        if self.target is not None:
            d["target"] = self.target.to_dict()
        if self.goal is not None:
            d["goal"] = self.goal.to_dict()
        if self.t is not None:
            d["t"] = self.t
        if self.track_for is not None:
            d["track_for"] = self.track_for
        return d

    @classmethod
    def from_dict(cls, d: JSON, etag: Optional[str] = None) -> "Mission":
        return cls(
            target=Target.from_dict(d["target"]) if d.get("target") else None,
            goal=Point.from_dict(d["goal"]) if d.get("goal") else None,
            obstacles=[Obstacle.from_dict(o) for o in d.get("obstacles") or []],
            t=d.get("t"),
            track_for=d.get("track_for"),
            status=d.get("status"),
            eta=d.get("eta"),
            etag=etag or d.get("etag"),
            revision=d.get("revision"),
            history=[MissionTransition.from_dict(h) for h in d.get("history") or []],
            raw=d,
        )


@dataclass
class VehicleConfig:
    """Body of ``PUT /v1/vehicles/{id}``: only ``limits`` is required."""

    limits: Limits
    planner: Optional[str] = None
    weights: Optional[Weights] = None
    options: Optional[JSON] = None
    update_period: Optional[float] = None
    link_timeout: Optional[float] = None

    def to_dict(self) -> JSON:
        return _drop_none(
            {
                "limits": self.limits.to_dict(),
                "planner": self.planner,
                "weights": self.weights.to_dict() if self.weights else None,
                "options": self.options,
                "update_period": self.update_period,
                "link_timeout": self.link_timeout,
            }
        )


@dataclass
class Vehicle:
    """A registered vehicle as the service shows it."""

    id: str
    mode: str
    link: str
    limits: Limits
    planner: str
    estimate: Optional[Estimate] = None
    plan: Optional[Plan] = None
    mission: Optional[Mission] = None
    raw: JSON = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, d: JSON) -> "Vehicle":
        cfg = d.get("config", {})
        return cls(
            id=d["id"],
            mode=d["mode"],
            link=d["link"],
            limits=Limits.from_dict(cfg["limits"]),
            planner=cfg.get("planner", ""),
            estimate=Estimate.from_dict(d["estimate"]) if d.get("estimate") else None,
            plan=Plan.from_dict(d["plan"]) if d.get("plan") else None,
            mission=Mission.from_dict(d["mission"]) if d.get("mission") else None,
            raw=d,
        )


@dataclass
class VehiclePage:
    """One page of ``GET /v1/vehicles`` (``limit`` / ``cursor``): its vehicles (without
    ``plan`` unless asked for) and the cursor of the next page (``None`` on the last)."""

    items: List[Vehicle]
    next_cursor: Optional[str]

    @classmethod
    def from_dict(cls, d: JSON) -> "VehiclePage":
        return cls(items=[Vehicle.from_dict(v) for v in d.get("items", [])], next_cursor=d.get("next_cursor"))


@dataclass
class InterceptResult:
    """Answer of ``POST /v1/intercept-time``."""

    feasible: bool
    t_intercept: Optional[float]
    intercept_point: Optional[Point]
    lower_bound: Optional[float]
    cost: JSON
    trajectory: List[TrajectoryPoint]
    reason: Optional[str] = None
    raw: JSON = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, d: JSON) -> "InterceptResult":
        return cls(
            feasible=d["feasible"],
            t_intercept=d.get("t_intercept"),
            intercept_point=Point.from_dict(d["intercept_point"]) if d.get("intercept_point") else None,
            lower_bound=d.get("lower_bound"),
            cost=d.get("cost", {}),
            trajectory=[TrajectoryPoint.from_dict(p) for p in d.get("trajectory", [])],
            reason=d.get("reason"),
            raw=d,
        )


@dataclass
class PlanResult:
    """Answer of ``POST /v1/plan``."""

    planner: str
    status: str
    trajectory: List[TrajectoryPoint]
    metrics: JSON
    raw: JSON = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, d: JSON) -> "PlanResult":
        return cls(
            planner=d["planner"],
            status=d["status"],
            trajectory=[TrajectoryPoint.from_dict(p) for p in d.get("trajectory", [])],
            metrics=d.get("metrics", {}),
            raw=d,
        )


@dataclass
class Event:
    """One server-sent event: ``id``, ``event`` type and its JSON ``data``."""

    id: int
    event: str
    data: JSON

    @property
    def vehicle(self) -> Optional[str]:
        return self.data.get("vehicle")

    def plan(self) -> Plan:
        """The ``Plan`` of a ``plan`` event."""
        if self.event != "plan":
            raise ValueError(f"not a plan event: {self.event}")
        return Plan.from_dict(self.data)
