"""The Python client against a real ``pursuit serve`` (see conftest.py)."""

from __future__ import annotations

import math
import threading
import time
import uuid

import pytest

from pursuit_client import (
    Limits,
    Mission,
    Obstacle,
    Point,
    PreconditionFailed,
    PursuitClient,
    PursuitError,
    State,
    Target,
    VehicleConfig,
)
from pursuit_client.fleet_adapter import RobotAPI
from pursuit_client.sse import iter_events
from pursuit_client.zenoh_vehicle import UnicycleSim, ZenohVehicle, control_at


def vid(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def drive_over_http(client: PursuitClient, vehicle: str, sim: UnicycleSim, t0: float, steps: int, dt: float = 0.05):
    """A simulated vehicle on the HTTP observation route: observe, take the plan in the
    reply, hold its control for dt. Returns the last plan."""
    plan = None
    t = t0
    for _ in range(steps):
        reply = client.observe(vehicle, sim.observation(t))
        if reply.get("plan"):
            from pursuit_client.models import Plan

            plan = Plan.from_dict(reply["plan"])
        v, w = control_at(plan, t) if plan else (0.0, 0.0)
        sim.step(v, w, dt)
        t += dt
    return plan, t


def test_sse_parser_handles_comments_multiline_and_ids():
    lines = [": heartbeat", "id: 3", "event: plan", 'data: {"a":', "data: 1}", "", "event: x", "data: {}", "", "id: 4", "data: {\"b\": 2}", ""]
    evs = list(iter_events(lines))
    assert [(e.id, e.event, e.data) for e in evs] == [(3, "plan", {"a": 1}), (4, "message", {"b": 2})]


def test_register_get_list_and_problems(client: PursuitClient):
    a, b = vid("py-a"), vid("py-b")
    v = client.register(a, VehicleConfig(limits=Limits(1.0, 2.0), planner="decoupled"))
    assert (v.id, v.limits.v_max, v.planner) == (a, 1.0, "decoupled")
    client.register(b, Limits(0.5, 1.0))
    ids = [x.id for x in client.vehicles()]
    assert a in ids and b in ids
    assert client.vehicle(b).limits.omega_max == 1.0
    with pytest.raises(PursuitError) as e:
        client.register(vid("py-bad"), Limits(-1.0, 2.0))
    assert (e.value.status, e.value.code, e.value.field) == (422, "invalid-field", "limits.v_max")
    client.unregister(b)
    with pytest.raises(PursuitError) as e:
        client.vehicle(b)
    assert e.value.status == 404


def test_unauthorized_without_token(server):
    with PursuitClient(server.url) as anon, pytest.raises(PursuitError) as e:
        anon.vehicles()
    assert e.value.status == 401


def test_intercept_time_of_a_stationary_target(client: PursuitClient):
    r = client.intercept_time(State(0, 0, 0), Limits(1.0, 2.0), Target(3.0, 0.0))
    assert r.feasible
    # Straight ahead at 1 m/s: never sooner than the lower bound, 3 m / (1 m/s); the
    # effort weight makes the optimum a little slower.
    assert r.lower_bound == pytest.approx(3.0, abs=1e-6)
    assert r.lower_bound - 1e-6 <= r.t_intercept < r.lower_bound + 1.5
    assert r.intercept_point.x == pytest.approx(3.0) and r.intercept_point.y == pytest.approx(0.0)
    end = r.trajectory[-1]
    assert end.t == pytest.approx(r.t_intercept)
    assert math.hypot(end.x - 3.0, end.y) <= 0.01
    assert all(p.v <= 1.0 + 1e-6 for p in r.trajectory)


def test_plan_around_an_obstacle(client: PursuitClient):
    r = client.plan(
        State(0, 0, 0),
        Limits(1.0, 2.0),
        "decoupled",
        target=Target(4.0, 0.0, 0.0, 0.0),
        obstacles=[Obstacle.circle(2.0, 0.0, 0.3)],
    )
    assert r.status == "intercepted", r.status
    assert r.metrics["collisions"] == 0
    assert r.metrics["min_clearance"] > 0


def test_mission_events_eta_and_cancel(client: PursuitClient):
    car = vid("py-m")
    client.register(car, VehicleConfig(limits=Limits(1.0, 2.0), planner="intercept"))
    sim = UnicycleSim(0, 0, 0, 1.0, 2.0)
    drive_over_http(client, car, sim, 0.0, 3)
    m = client.set_mission(car, Mission(target=Target(4.0, 1.0, 0.0, 0.0)))
    assert m.target.x == 4.0
    plan, t = drive_over_http(client, car, sim, 0.15, 10)
    assert plan is not None and plan.mode == "tracking", plan
    eta = client.eta(car)
    # ~4.1 m away at 1 m/s after 0.5 s of driving.
    assert eta is not None and 2.5 < eta < 8.0, eta
    got = client.cancel(car)
    assert got.target.x == 4.0
    assert client.plan_of(car).mode == "stopped"
    assert client.eta(car) is None
    with pytest.raises(PursuitError) as e:
        client.cancel(car)
    assert e.value.status == 404
    # The stream replays this vehicle's events from the buffer: the mission set, its
    # plans, and the cancellation with a stopped plan.
    seen = []
    for ev in client.events(vehicle=car, types=["mission", "plan"], last_event_id=0, reconnect=False, read_timeout=10):
        seen.append(ev)
        if ev.event == "plan" and ev.data["mode"] == "stopped" and any(
            s.event == "mission" and s.data["status"] == "cancelled" for s in seen
        ):
            break
    kinds = [(s.event, s.data.get("status") or s.data.get("mode")) for s in seen]
    assert ("mission", "pending") in kinds and ("plan", "tracking") in kinds, kinds
    assert [s.id for s in seen] == sorted(s.id for s in seen)
    assert all(s.vehicle == car for s in seen)


def test_mission_status_etag_and_if_match(client: PursuitClient):
    car = vid("py-etag")
    client.register(car, VehicleConfig(limits=Limits(1.0, 2.0), planner="intercept"))
    sim = UnicycleSim(0, 0, 0, 1.0, 2.0)
    drive_over_http(client, car, sim, 0.0, 3)
    m1 = client.set_mission(car, Mission(target=Target(3.0, 0.5, 0.0, 0.0)))
    assert m1.status == "pending" and m1.eta is None, m1
    assert m1.etag and m1.etag == m1.raw["etag"] and m1.revision is not None
    assert [h.status for h in m1.history] == ["pending"]
    plan, t = drive_over_http(client, car, sim, 0.15, 6)
    got = client.mission(car)
    assert got.status == "intercepting", got
    # eta: the planned intercept on the vehicle's clock, ~3 m ahead at 1 m/s.
    assert got.eta is not None and t + 1.5 < got.eta < t + 8.0, (got.eta, t)
    assert got.etag == m1.etag, "status changes keep the revision"
    assert [h.status for h in got.history] == ["pending", "intercepting"]
    assert client.vehicle(car).mission.status == "intercepting"
    # Manager B writes with the tag it read; manager A's older tag is refused.
    m2 = client.set_mission(car, Mission(target=Target(2.0, -0.5, 0.0, 0.0)), if_match=got.etag)
    assert m2.etag != m1.etag and m2.revision > m1.revision
    with pytest.raises(PreconditionFailed) as e:
        client.set_mission(car, Mission(goal=Point(5.0, 5.0)), if_match=m1.etag)
    assert (e.value.status, e.value.code, e.value.field) == (412, "precondition-failed", "If-Match")
    now = client.mission(car)
    assert now.target is not None and now.target.x == 2.0 and now.etag == m2.etag
    with pytest.raises(PreconditionFailed):
        client.cancel(car, if_match=m1.etag)
    assert client.mission(car).etag == m2.etag
    c = client.cancel(car, if_match=m2.etag)
    assert c.status == "cancelled" and c.history[-1].status == "cancelled"
    assert c.etag != m2.etag
    assert client.plan_of(car).mode == "stopped"


def test_paging_iterator_sees_every_vehicle_once(client: PursuitClient):
    prefix = vid("py-page")
    ids = [f"{prefix}-{k:02d}" for k in range(25)]
    for i in ids:
        client.register(i, Limits(1.0, 2.0))
    seen = [v.id for v in client.iter_vehicles(page_size=10) if v.id.startswith(prefix)]
    assert seen == ids
    page = client.vehicle_page(limit=10)
    assert len(page.items) == 10 and page.next_cursor
    assert all(v.plan is None for v in page.items)
    # The unpaged form (the contract's array) still lists them all.
    assert [v.id for v in client.vehicles() if v.id.startswith(prefix)] == ids
    with pytest.raises(PursuitError) as e:
        client.vehicle_page(limit=0)
    assert (e.value.status, e.value.field) == (400, "limit")
    with pytest.raises(PursuitError) as e:
        client.vehicle_page(cursor="nope")
    assert (e.value.status, e.value.field) == (400, "cursor")


def test_live_events_arrive_while_streaming(client: PursuitClient, server):
    car = vid("py-live")
    client.register(car, Limits(1.0, 2.0))
    got = []
    ready = threading.Event()

    def listen():
        with server.client() as c:
            ready.set()
            for ev in c.events(vehicle=car, types=["mission"], reconnect=False, read_timeout=20):
                got.append(ev)
                return

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    ready.wait(5)
    deadline = time.monotonic() + 20
    while not got and time.monotonic() < deadline:
        client.set_mission(car, Mission(goal=Point(1.0, 1.0)))
        th.join(0.5)
    assert got and got[0].event == "mission" and got[0].data["status"] == "pending"


def test_zenoh_vehicle_intercepts_over_zenoh(client: PursuitClient, server):
    car = vid("py-z")
    client.register(car, VehicleConfig(limits=Limits(1.0, 2.0), planner="decoupled"))
    with ZenohVehicle(car, connect=[server.zenoh_endpoint]) as link:
        sim = UnicycleSim(0.0, 0.0, 0.0, 1.0, 2.0)
        client.set_mission(car, Mission(target=Target(2.0, 0.5, 0.0, 0.0)))
        dt, t = 0.05, 0.0
        modes = set()
        start = time.monotonic()
        while time.monotonic() - start < 40:
            link.observe(sim.observation(t))
            plan = link.plan
            if plan is not None:
                modes.add(plan.mode)
                if plan.mode == "intercepted":
                    break
            v, w = control_at(plan, t) if plan else (0.0, 0.0)
            sim.step(v, w, dt)
            t += dt
            time.sleep(dt)
        assert "tracking" in modes, (modes, link.problems)
        assert math.hypot(sim.x - 2.0, sim.y - 0.5) < 0.3, (sim.x, sim.y, modes)
        assert link.plan.mode == "intercepted", modes


def test_fleet_adapter_robot_api(server):
    api = RobotAPI(server.url, password=server.token)
    assert api.connected
    car = vid("py-rmf")
    api.client.register(car, VehicleConfig(limits=Limits(1.0, 2.0), planner="intercept"))
    sim = UnicycleSim(1.0, -1.0, 0.5, 1.0, 2.0)
    drive_over_http(api.client, car, sim, 0.0, 3)
    pos = api.position(car)
    assert pos == pytest.approx([sim.x, sim.y, sim.theta], abs=0.05)
    assert api.navigate(car, [3.0, 1.0, 0.0], "L1")
    plan, t = drive_over_http(api.client, car, sim, 0.15, 5)
    left = api.navigation_remaining_duration(car)
    assert 1.0 < left < 10.0, left
    assert not api.navigation_completed(car)
    # Drive until it arrives.
    for _ in range(40):
        plan, t = drive_over_http(api.client, car, sim, t, 10)
        if api.navigation_completed(car):
            break
    assert api.navigation_completed(car), (plan.mode, sim.x, sim.y, plan.trajectory[:3])
    assert math.hypot(sim.x - 3.0, sim.y - 1.0) < 0.2
    assert api.navigation_remaining_duration(car) == 0.0
    assert api.stop(car)
    assert api.client.plan_of(car).mode == "stopped"
    assert api.stop(car)  # nothing left to cancel: still stopped
    assert api.position("no-such-robot") is None
    assert api.battery_soc(car) is None
