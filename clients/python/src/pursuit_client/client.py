"""HTTP client of the pursuit service (``api/openapi.json``), on httpx.

>>> c = PursuitClient("http://127.0.0.1:8080", token="secret")
>>> c.register("r1", VehicleConfig(limits=Limits(1.0, 2.0)))
>>> c.set_mission("r1", Mission(target=Target(3, 1, -0.2, 0)))
>>> for ev in c.events(vehicle="r1", types=["plan", "mode"]):
...     print(ev.event, ev.data["mode"])

Errors are raised as :class:`PursuitError` carrying the RFC 9457 problem
(``status``, ``code``, ``field``).
"""

from __future__ import annotations

from typing import Any, Dict, Iterable, Iterator, List, Optional, Union

import httpx

from .models import (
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
    Vehicle,
    VehicleConfig,
    VehiclePage,
    Weights,
)
from .sse import iter_events

JSON = Dict[str, Any]


class PursuitError(Exception):
    """A problem+json answer (or a non-JSON error) from the service."""

    def __init__(self, status: int, problem: JSON):
        self.status = status
        self.problem = problem
        self.code: Optional[str] = problem.get("code")
        self.field: Optional[str] = problem.get("field")
        super().__init__(f"{status} {self.code}: {problem.get('detail', problem)}")


class PreconditionFailed(PursuitError):
    """412 ``precondition-failed``: a conditional mission write (``if_match``) found the
    mission changed by someone else meanwhile; nothing was written. Read it again."""


class PursuitClient:
    """Synchronous client; ``token`` is sent as ``Authorization: Bearer``."""

    def __init__(self, base_url: str, token: Optional[str] = None, timeout: float = 30.0):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.base_url = base_url.rstrip("/")
        self._token = token
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "PursuitClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # --- plumbing -------------------------------------------------------------
    def _request(self, method: str, path: str, body: Optional[JSON] = None, **kw: Any) -> httpx.Response:
        r = self._http.request(method, path, json=body, **kw)
        if r.status_code >= 400:
            try:
                problem = r.json()
            except ValueError:
                problem = {"detail": r.text}
            if r.status_code == 412:
                raise PreconditionFailed(r.status_code, problem)
            raise PursuitError(r.status_code, problem)
        return r

    # --- health ---------------------------------------------------------------
    def ready(self) -> bool:
        """Whether ``/readyz`` answers 200."""
        return self._http.get("/readyz").status_code == 200

    # --- vehicles -------------------------------------------------------------
    def register(self, vehicle_id: str, config: Union[VehicleConfig, Limits]) -> Vehicle:
        """Registers (or replaces) a vehicle: ``PUT /v1/vehicles/{id}``."""
        if isinstance(config, Limits):
            config = VehicleConfig(limits=config)
        return Vehicle.from_dict(self._request("PUT", f"/v1/vehicles/{vehicle_id}", config.to_dict()).json())

    def vehicle(self, vehicle_id: str) -> Vehicle:
        return Vehicle.from_dict(self._request("GET", f"/v1/vehicles/{vehicle_id}").json())

    def vehicles(self, **params: Any) -> List[Vehicle]:
        """``GET /v1/vehicles``: every vehicle. Without parameters the server's single
        array (with plans); with paging parameters (``limit``, ``include``) every page,
        following ``next_cursor``."""
        out: List[Vehicle] = []
        params = {k: v for k, v in params.items() if v is not None}
        while True:
            body = self._request("GET", "/v1/vehicles", params=params).json()
            items = body if isinstance(body, list) else body.get("items", [])
            out.extend(Vehicle.from_dict(v) for v in items)
            cursor = None if isinstance(body, list) else body.get("next_cursor")
            if not cursor:
                return out
            params["cursor"] = cursor

    def vehicle_page(
        self, limit: Optional[int] = None, cursor: Optional[str] = None, trajectories: bool = False
    ) -> VehiclePage:
        """One page of ``GET /v1/vehicles`` (``limit`` 1–1000, default 100 on the server);
        ``trajectories`` adds each vehicle's current plan (``include=trajectory``)."""
        params: JSON = {"limit": limit if limit is not None else 100}
        if cursor is not None:
            params["cursor"] = cursor
        if trajectories:
            params["include"] = "trajectory"
        return VehiclePage.from_dict(self._request("GET", "/v1/vehicles", params=params).json())

    def iter_vehicles(self, page_size: int = 100, trajectories: bool = False) -> Iterator[Vehicle]:
        """Every vehicle, page by page (``limit`` = ``page_size``, following
        ``next_cursor``): a vehicle registered for the whole walk comes exactly once."""
        cursor: Optional[str] = None
        while True:
            page = self.vehicle_page(page_size, cursor, trajectories)
            yield from page.items
            if not page.next_cursor:
                return
            cursor = page.next_cursor

    def unregister(self, vehicle_id: str) -> None:
        self._request("DELETE", f"/v1/vehicles/{vehicle_id}")

    def plan_of(self, vehicle_id: str) -> Plan:
        """The vehicle's current plan: ``GET /v1/vehicles/{id}/plan``."""
        return Plan.from_dict(self._request("GET", f"/v1/vehicles/{vehicle_id}/plan").json())

    def observe(self, vehicle_id: str, observation: JSON) -> JSON:
        """Posts one ``Observation``; answers ``{"estimate", "plan"?}``."""
        return self._request("POST", f"/v1/vehicles/{vehicle_id}/observations", observation).json()

    # --- missions -------------------------------------------------------------
    def set_mission(self, vehicle_id: str, mission: Mission, if_match: Optional[str] = None) -> Mission:
        """``PUT /v1/vehicles/{id}/mission``; answers the mission with its ``status``
        (``pending``) and ``etag``. ``if_match`` (an ``ETag``, e.g. ``mission.etag`` of a
        previous answer) makes the write conditional: a mission changed meanwhile by
        someone else raises :class:`PreconditionFailed` (412) and nothing is written."""
        headers = {"If-Match": if_match} if if_match else {}
        r = self._request("PUT", f"/v1/vehicles/{vehicle_id}/mission", mission.to_dict(), headers=headers)
        return Mission.from_dict(r.json(), etag=r.headers.get("etag"))

    def mission(self, vehicle_id: str) -> Mission:
        """``GET /v1/vehicles/{id}/mission``: the mission with ``status``, ``eta``,
        ``history`` and ``etag``; 404 (:class:`PursuitError`) without one."""
        r = self._request("GET", f"/v1/vehicles/{vehicle_id}/mission")
        return Mission.from_dict(r.json(), etag=r.headers.get("etag"))

    def cancel(self, vehicle_id: str, if_match: Optional[str] = None) -> Mission:
        """Cancels the mission (``DELETE /v1/vehicles/{id}/mission``): the vehicle gets a
        ``stopped`` plan and stays registered. Answers the mission with status
        ``cancelled``; ``if_match`` as in :meth:`set_mission`."""
        headers = {"If-Match": if_match} if if_match else {}
        r = self._request("DELETE", f"/v1/vehicles/{vehicle_id}/mission", headers=headers)
        return Mission.from_dict(r.json(), etag=r.headers.get("etag"))

    def eta(self, vehicle_id: str) -> Optional[float]:
        """Seconds from the vehicle's latest estimate until it intercepts its mission's
        target (or reaches its goal); ``None`` when it cannot (no mission, no estimate,
        infeasible).

        From the mission's ``status``: ``0.0`` once ``tracking`` or ``done``, ``None``
        when ``infeasible``; else its ``eta`` when the server reports one; otherwise
        (``pending``, or a planner that predicts no intercept) the service's own optimal
        intercept time from the latest estimate (``POST /v1/intercept-time``), with the
        target propagated to the estimate's time.
        """
        v = self.vehicle(vehicle_id)
        m = v.mission
        if m is None:
            return None
        if m.status in ("tracking", "done"):
            return 0.0
        if m.status == "infeasible" or v.estimate is None:
            return None
        if m.eta is not None:
            # The mission's `eta` is the vehicle-clock time of the planned intercept.
            return max(0.0, m.eta - v.estimate.t)
        aim = m.target
        if aim is None and m.goal is not None:
            aim = Target(m.goal.x, m.goal.y)
        if aim is None:
            return None
        if m.target is not None and m.t is not None:
            aim = m.target.advanced(v.estimate.t - m.t)
        e = v.estimate
        r = self.intercept_time(State(e.x, e.y, e.theta, max(e.v, 0.0), e.omega), v.limits, aim)
        return r.t_intercept if r.feasible else None

    # --- one-shot queries -----------------------------------------------------
    def intercept_time(
        self,
        pursuer: State,
        limits: Limits,
        target: Target,
        weights: Optional[Weights] = None,
        horizon: Optional[float] = None,
    ) -> InterceptResult:
        """``POST /v1/intercept-time``: the optimal intercept (free time, or ``horizon`` s)."""
        body: JSON = {"pursuer": pursuer.to_dict(), "limits": limits.to_dict(), "target": target.to_dict()}
        if weights is not None:
            body["weights"] = weights.to_dict()
        if horizon is not None:
            body["horizon"] = horizon
        return InterceptResult.from_dict(self._request("POST", "/v1/intercept-time", body).json())

    def plan(
        self,
        pursuer: State,
        limits: Limits,
        planner: str,
        target: Optional[Target] = None,
        goal: Optional[Point] = None,
        obstacles: Iterable[Obstacle] = (),
        weights: Optional[Weights] = None,
        options: Optional[JSON] = None,
    ) -> PlanResult:
        """``POST /v1/plan`` with one of the planners (``decoupled``, ``barrier``, …)."""
        body: JSON = {
            "pursuer": pursuer.to_dict(),
            "limits": limits.to_dict(),
            "planner": planner,
            "obstacles": [o.to_dict() for o in obstacles],
        }
        if target is not None:
            body["target"] = target.to_dict()
        if goal is not None:
            body["goal"] = goal.to_dict()
        if weights is not None:
            body["weights"] = weights.to_dict()
        if options is not None:
            body["options"] = options
        return PlanResult.from_dict(self._request("POST", "/v1/plan", body).json())

    # --- events ---------------------------------------------------------------
    def events(
        self,
        vehicle: Optional[str] = None,
        types: Optional[Iterable[str]] = None,
        last_event_id: Optional[int] = None,
        reconnect: bool = True,
        read_timeout: Optional[float] = 30.0,
    ) -> Iterator[Event]:
        """Iterates over server-sent events (``GET /v1/events`` or
        ``/v1/vehicles/{id}/events``), ``types`` filtering (``plan``, ``mode``,
        ``estimate``, ``link``, ``mission``; ``gap`` always comes).

        When the stream ends (the server dropped a slow client, or restarted) and
        ``reconnect`` is true, it reconnects with ``Last-Event-ID`` so that nothing in
        the server's buffer is lost; a ``gap`` event reports what was. ``read_timeout``
        bounds the silence between two messages (heartbeats come every 5 s).
        """
        path = f"/v1/vehicles/{vehicle}/events" if vehicle else "/v1/events"
        params: JSON = {}
        if types:
            params["types"] = ",".join(types)
        last = last_event_id
        timeout = httpx.Timeout(10.0, read=read_timeout)
        while True:
            headers = {"Accept": "text/event-stream"}
            if last is not None:
                headers["Last-Event-ID"] = str(last)
            with self._http.stream("GET", path, params=params, headers=headers, timeout=timeout) as r:
                if r.status_code >= 400:
                    r.read()
                    try:
                        problem = r.json()
                    except ValueError:
                        problem = {"detail": r.text}
                    raise PursuitError(r.status_code, problem)
                for ev in iter_events(r.iter_lines()):
                    last = ev.id
                    yield ev
            if not reconnect:
                return


__all__ = ["PursuitClient", "PursuitError", "PreconditionFailed"]
