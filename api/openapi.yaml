openapi: 3.1.0
info:
  title: pursuit planning service
  version: 0.1.0
  license:
    name: Apache-2.0
    identifier: Apache-2.0
  description: |
    Planning for wheeled pursuit vehicles: one-shot optimal intercept and path planning,
    and per-vehicle receding-horizon replanning from observations. SI units (m, s, rad),
    world frame, θ counter-clockwise from +x. All bodies are JSON (`application/json`;
    any `*/*+json` is accepted, other content types get `415`).

    **Errors** are RFC 9457 `application/problem+json` (`Problem`) with a stable `code`:

    | status | code | when |
    |---|---|---|
    | 400 | `malformed-json` | the body is not JSON |
    | 400 | `bad-request` | the body could not be read |
    | 401 | `unauthorized` | auth is on and the bearer token is missing or wrong (`WWW-Authenticate: Bearer`) |
    | 404 | `not-found` | unknown vehicle, vehicle without mission, or unknown path |
    | 405 | `method-not-allowed` | the path exists but not with this method |
    | 413 | `payload-too-large` | body larger than `max_body_bytes` |
    | 415 | `unsupported-media-type` | `Content-Type` is not JSON |
    | 422 | `invalid-field` | a value is missing, of the wrong type or out of range (NaN, negative limits, too many obstacles, horizon too long, unknown planner, bad id); `field` names it (`limits.v_max`, `obstacles[2].radius`, `options.capture_radius`) |
    | 503 | `overloaded` | every solver slot is busy (load shedding), or an observation was superseded by newer ones; `Retry-After` |
    | 503 | `shutting-down`, `storage-unavailable`, `unavailable` | the service is stopping / its database cannot be written / the vehicle's actor stopped; `Retry-After` |
    | 504 | `deadline-exceeded` | the solve did not finish within `solve_deadline` |
    | 500 | `internal` | a bug in the service (never caused by what a client sent) |

    **Limits** (flag / environment / config-file key, default): body size
    `--max-body-bytes` / `PURSUIT_MAX_BODY_BYTES` / `limits.max_body_bytes`, 1048576
    bytes; obstacles per request, mission or observation `--max-obstacles`, 256 (also the
    hard maximum); `horizon` and `options.horizon` `--max-horizon`, 600 s; per-request
    solve deadline `--solve-deadline`, 10 s; concurrent solves `--max-concurrent-solves`,
    the CPU count (more are shed with 503); `Retry-After` `--retry-after`, 1 s. Solves run
    on a blocking thread pool, so `/livez` answers while every core is solving.

    **Auth**: with one or more tokens configured (`--auth-token`, `PURSUIT_AUTH_TOKEN`
    comma-separated, or `auth_tokens` in the config file) every `/v1` call needs
    `Authorization: Bearer <token>`; `/livez`, `/readyz`, `/metrics` and `/openapi.json`
    stay open.

    **Receding horizon**: each registered vehicle has an actor holding its
    configuration, mission, observer estimate, last plan (warm start), mode and link
    state. Every observation updates the estimate; the vehicle is replanned once per
    update period (`update_period`, default the measured period of its camera fixes,
    0.1 s until measured) from the current estimate, with the shrinking horizon: the
    time left to the intercept the previous plan predicted is passed as
    `options.horizon` (the intercept planner's fixed terminal time) unless the
    vehicle's options set one; when that horizon has become infeasible the vehicle is
    re-planned at once with a free horizon. Target and obstacles (from the mission, or
    the latest observation carrying them) are re-based to the plan's `t0`.
    Observations arriving faster than replanning coalesce: at most one solve per vehicle
    is in flight and the next starts from the latest estimate. Link loss (the Zenoh
    liveliness token gone, or no observation for `link_timeout`, default 0.5 s)
    publishes a `stopped` plan (brake to rest at `a_max`, at once without it); the first
    plan after the vehicle comes back is a cold start (observer reset, no warm start).
    Registrations and missions are written to the database (redb, `--db`) before the
    request is answered and survive a restart; estimates and plans are rebuilt from new
    observations.
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - bearerAuth: []
tags:
  - name: planning
  - name: vehicles
  - name: operations
paths:
  /v1/intercept-time:
    post:
      tags: [planning]
      operationId: interceptTime
      summary: Optimal intercept of a moving target (free or fixed terminal time)
      security: &v1security
        - {}
        - bearerAuth: []
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/InterceptRequest' }
            example:
              pursuer: { x: 0, y: 0, theta: 0 }
              limits: { v_max: 1, omega_max: 2 }
              target: { x: 3, y: 1, vx: 0, vy: 0.2 }
      responses:
        '200':
          description: The intercept (infeasible or unbounded problems are data, `feasible` false with a `reason`).
          content:
            application/json:
              schema: { $ref: '#/components/schemas/InterceptResponse' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '413': { $ref: '#/components/responses/PayloadTooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMediaType' }
        '422': { $ref: '#/components/responses/Invalid' }
        '503': { $ref: '#/components/responses/Unavailable' }
        '504': { $ref: '#/components/responses/DeadlineExceeded' }
  /v1/plan:
    post:
      tags: [planning]
      operationId: plan
      summary: Plan a trajectory with one of the planners
      security: *v1security
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/PlanRequest' }
            example:
              pursuer: { x: 0, y: 0, theta: 0 }
              limits: { v_max: 1, omega_max: 2 }
              goal: { x: 3, y: 1 }
              obstacles: [{ shape: circle, x: 1.5, y: 0.5, radius: 0.2 }]
              planner: potential
              options: { method: lm }
      responses:
        '200':
          description: The plan; solver outcomes (infeasible, local minimum, not converged) are reported in `status`.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/PlanResponse' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '413': { $ref: '#/components/responses/PayloadTooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMediaType' }
        '422': { $ref: '#/components/responses/Invalid' }
        '503': { $ref: '#/components/responses/Unavailable' }
        '504': { $ref: '#/components/responses/DeadlineExceeded' }
  /v1/vehicles:
    get:
      tags: [vehicles]
      operationId: listVehicles
      summary: Every registered vehicle, sorted by id
      security: *v1security
      responses:
        '200':
          description: The vehicles.
          content:
            application/json:
              schema:
                type: array
                items: { $ref: '#/components/schemas/Vehicle' }
        '401': { $ref: '#/components/responses/Unauthorized' }
  /v1/vehicles/{id}:
    parameters:
      - $ref: '#/components/parameters/VehicleId'
    put:
      tags: [vehicles]
      operationId: putVehicle
      summary: Register or replace a vehicle (persisted before the answer)
      description: Replacing a vehicle keeps its mission; the next plan is a cold start (a new observer when its configuration changed).
      security: *v1security
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/VehicleConfigRequest' }
            example:
              limits: { v_max: 1, omega_max: 2, a_max: 2 }
              planner: pure-pursuit
      responses:
        '200':
          description: Replaced.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Vehicle' }
        '201':
          description: Created.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Vehicle' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '413': { $ref: '#/components/responses/PayloadTooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMediaType' }
        '422': { $ref: '#/components/responses/Invalid' }
        '503': { $ref: '#/components/responses/Unavailable' }
    get:
      tags: [vehicles]
      operationId: getVehicle
      summary: One vehicle
      security: *v1security
      responses:
        '200':
          description: The vehicle.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Vehicle' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
    delete:
      tags: [vehicles]
      operationId: deleteVehicle
      summary: Remove a vehicle and its mission
      description: Removed from the database first; a final `stopped` plan is published (Zenoh) when its link was up. Answers the vehicle as it was.
      security: *v1security
      responses:
        '200':
          description: The removed vehicle.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Vehicle' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /v1/vehicles/{id}/mission:
    parameters:
      - $ref: '#/components/parameters/VehicleId'
    put:
      tags: [vehicles]
      operationId: putMission
      summary: Set the vehicle's mission (persisted before the answer); the next plan is a cold start
      security: *v1security
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/Mission' }
            example:
              target: { x: 4, y: 2, vx: -0.1, vy: 0.2 }
              obstacles: [{ shape: circle, x: 2, y: 1, radius: 0.3 }]
      responses:
        '200':
          description: The mission.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Mission' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
        '413': { $ref: '#/components/responses/PayloadTooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMediaType' }
        '422': { $ref: '#/components/responses/Invalid' }
        '503': { $ref: '#/components/responses/Unavailable' }
    get:
      tags: [vehicles]
      operationId: getMission
      summary: The vehicle's mission
      security: *v1security
      responses:
        '200':
          description: The mission.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Mission' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
  /v1/vehicles/{id}/observations:
    parameters:
      - $ref: '#/components/parameters/VehicleId'
    post:
      tags: [vehicles]
      operationId: observe
      summary: Feed one observation; answers the new estimate and the current plan
      description: |
        Updates the vehicle's observer. When the observation makes a replan due (once
        per update period) the answer waits for that plan (bounded by the solve
        deadline) and carries it; otherwise it carries the current plan (omitted
        before the first). Over Zenoh an unknown vehicle is registered with the
        default configuration; over HTTP it is `404`.
      security: *v1security
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/Observation' }
            example:
              t: 0.1
              odometry: { v: 0.2, omega: 0 }
              pose: { x: 0.02, y: 0, theta: 0 }
      responses:
        '200':
          description: The estimate and plan.
          content:
            application/json:
              schema:
                type: object
                required: [estimate]
                properties:
                  estimate: { $ref: '#/components/schemas/Estimate' }
                  plan: { $ref: '#/components/schemas/Plan' }
        '400': { $ref: '#/components/responses/BadRequest' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
        '413': { $ref: '#/components/responses/PayloadTooLarge' }
        '415': { $ref: '#/components/responses/UnsupportedMediaType' }
        '422': { $ref: '#/components/responses/Invalid' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /v1/vehicles/{id}/plan:
    parameters:
      - $ref: '#/components/parameters/VehicleId'
    get:
      tags: [vehicles]
      operationId: getPlan
      summary: The vehicle's current plan (`seq` 0, `stopped`, empty before the first)
      security: *v1security
      responses:
        '200':
          description: The plan.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Plan' }
        '401': { $ref: '#/components/responses/Unauthorized' }
        '404': { $ref: '#/components/responses/NotFound' }
  /livez:
    get:
      tags: [operations]
      operationId: livez
      summary: Liveness (always open, answers while every core is solving)
      security: []
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: { const: alive }
  /readyz:
    get:
      tags: [operations]
      operationId: readyz
      summary: Readiness (database open, not shutting down)
      security: []
      responses:
        '200':
          description: Ready.
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: { const: ready }
        '503': { $ref: '#/components/responses/Unavailable' }
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics
      description: |
        `pursuit_http_requests_total{route,method,status}`,
        `pursuit_http_request_duration_seconds{route,method}` (histogram),
        `pursuit_solve_duration_seconds{planner,source}` (histogram; `source` is
        `request` or `replan`, `planner` is `intercept-time` for that endpoint),
        `pursuit_solves_total{planner,source,outcome}`, `pursuit_vehicles{mode}`,
        `pursuit_replans_total{mode}`, `pursuit_deadline_misses_total{source}`,
        `pursuit_link_losses_total{cause}` (`liveliness`, `timeout`),
        `pursuit_observations_total{outcome}` (`accepted`, `rejected`, `dropped`),
        `pursuit_store_skipped_entries`.
      security: []
      responses:
        '200':
          description: Prometheus text exposition format 0.0.4.
          content:
            text/plain:
              schema: { type: string }
  /openapi.json:
    get:
      tags: [operations]
      operationId: openapi
      summary: This document, as JSON
      security: []
      responses:
        '200':
          description: The OpenAPI document.
          content:
            application/json:
              schema: { type: object }
components:
  securitySchemes:
    bearerAuth:
      type: http
      scheme: bearer
      description: Required on `/v1` when the server has auth tokens configured.
  parameters:
    VehicleId:
      name: id
      in: path
      required: true
      description: Vehicle id, 1–64 characters of `A–Z a–z 0–9 _ - .` (also its Zenoh key chunk).
      schema:
        type: string
        pattern: '^[A-Za-z0-9_.-]{1,64}$'
  responses:
    BadRequest:
      description: '`malformed-json` (or `bad-request`).'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    Unauthorized:
      description: '`unauthorized`.'
      headers:
        WWW-Authenticate:
          schema: { type: string }
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    NotFound:
      description: '`not-found`.'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    PayloadTooLarge:
      description: '`payload-too-large`.'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    UnsupportedMediaType:
      description: '`unsupported-media-type`.'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    Invalid:
      description: '`invalid-field`, with `field`.'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    Unavailable:
      description: '`overloaded`, `shutting-down`, `storage-unavailable`, `unavailable`, `not-ready`.'
      headers:
        Retry-After:
          description: Seconds (`--retry-after`, default 1).
          schema: { type: integer }
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    DeadlineExceeded:
      description: '`deadline-exceeded`: the solve did not finish within `solve_deadline`.'
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
  schemas:
    Problem:
      type: object
      required: [type, title, status, detail, code]
      properties:
        type: { type: string, description: '`https://pursuit.dev/problems/{code}`' }
        title: { type: string }
        status: { type: integer }
        detail: { type: string }
        code:
          type: string
          enum: [malformed-json, bad-request, unauthorized, not-found, method-not-allowed,
                 payload-too-large, unsupported-media-type, invalid-field, overloaded,
                 shutting-down, storage-unavailable, unavailable, not-ready,
                 deadline-exceeded, internal]
        field: { type: string, description: Dotted path of the offending field (422). }
    State:
      type: object
      required: [x, y, theta]
      properties:
        x: { type: number, description: m }
        y: { type: number, description: m }
        theta: { type: number, description: 'rad, CCW from +x' }
        v: { type: number, default: 0, description: m/s }
        omega: { type: number, default: 0, description: rad/s }
    Limits:
      type: object
      required: [v_max, omega_max]
      properties:
        v_max: { type: number, exclusiveMinimum: 0, description: m/s }
        omega_max: { type: number, exclusiveMinimum: 0, description: rad/s }
        a_max: { type: number, exclusiveMinimum: 0, description: m/s² }
        alpha_max: { type: number, exclusiveMinimum: 0, description: rad/s² }
    Target:
      type: object
      required: [x, y, vx, vy]
      description: Motion from t = 0 (constant velocity, or constant speed and turn rate).
      properties:
        x: { type: number }
        y: { type: number }
        vx: { type: number }
        vy: { type: number }
        turn_rate: { type: number, default: 0, description: 'rad/s, CCW positive' }
    Point:
      type: object
      required: [x, y]
      properties:
        x: { type: number }
        y: { type: number }
    Obstacle:
      type: object
      required: [shape]
      description: 'A circle (`x`, `y`, `radius`) or a polygon (`vertices`), optionally moving at (`vx`, `vy`), with a safety `buffer` (default 0.1 m) added to its representative circle.'
      properties:
        shape: { enum: [circle, polygon] }
        id: { type: string }
        x: { type: number }
        y: { type: number }
        radius: { type: number, exclusiveMinimum: 0 }
        vertices:
          type: array
          minItems: 3
          maxItems: 64
          items:
            type: array
            prefixItems: [{ type: number }, { type: number }]
            minItems: 2
            maxItems: 2
        vx: { type: number, default: 0 }
        vy: { type: number, default: 0 }
        buffer: { type: number, minimum: 0 }
    Obstacles:
      type: array
      maxItems: 256
      items: { $ref: '#/components/schemas/Obstacle' }
    Weights:
      type: object
      description: 'All ≥ 0. Defaults wt = 1 (time), wd = 1 (tracking), wv = 1 (control effort / speed barrier), wb = 0.3 (obstacle / steering barrier).'
      properties:
        wt: { type: number, minimum: 0 }
        wd: { type: number, minimum: 0 }
        wv: { type: number, minimum: 0 }
        wb: { type: number, minimum: 0 }
    Options:
      type: object
      description: 'Planner options; common ones: `capture_radius` (m, default 0.05), `method` (potential: gd, newton, levenberg, lm), `horizon` (s, at most `max_horizon`). Unknown options are ignored.'
      additionalProperties: true
    TrajectoryPoint:
      type: object
      required: [t, x, y, theta, v, omega]
      description: 'State at `t` (s from the plan start) and the control (v, ω) held until the next point (zero-order hold; the next point is the exact unicycle integration).'
      properties:
        t: { type: number }
        x: { type: number }
        y: { type: number }
        theta: { type: number }
        v: { type: number }
        omega: { type: number }
        mode: { enum: [tracking, avoiding, blending] }
    Trajectory:
      type: array
      items: { $ref: '#/components/schemas/TrajectoryPoint' }
    InterceptRequest:
      type: object
      required: [pursuer, limits, target]
      properties:
        pursuer: { $ref: '#/components/schemas/State' }
        limits: { $ref: '#/components/schemas/Limits' }
        target: { $ref: '#/components/schemas/Target' }
        weights: { $ref: '#/components/schemas/Weights' }
        horizon: { type: number, minimum: 0, maximum: 600, description: 'Fixed terminal time (s); absent: free terminal time.' }
        options: { $ref: '#/components/schemas/Options' }
    InterceptResponse:
      type: object
      required: [feasible, t_intercept, intercept_point, lower_bound, cost, trajectory, solver, well_posed]
      properties:
        feasible: { type: boolean }
        t_intercept: { type: [number, 'null'] }
        intercept_point:
          oneOf:
            - { $ref: '#/components/schemas/Point' }
            - { type: 'null' }
        lower_bound: { type: [number, 'null'], description: 'Earliest possible intercept at v_max (s).' }
        cost:
          type: object
          properties:
            total: { type: number }
            time: { type: number }
            tracking: { type: number }
            effort: { type: number }
        trajectory: { $ref: '#/components/schemas/Trajectory' }
        solver: { type: object }
        well_posed: { type: object }
        reason: { type: string }
    PlanRequest:
      type: object
      required: [pursuer, limits, planner]
      properties:
        pursuer: { $ref: '#/components/schemas/State' }
        limits: { $ref: '#/components/schemas/Limits' }
        target: { $ref: '#/components/schemas/Target' }
        goal: { $ref: '#/components/schemas/Point' }
        obstacles: { $ref: '#/components/schemas/Obstacles' }
        planner: { $ref: '#/components/schemas/Planner' }
        weights: { $ref: '#/components/schemas/Weights' }
        options: { $ref: '#/components/schemas/Options' }
    Planner:
      enum: [potential, intercept, decoupled, barrier, pure-pursuit, ppn, tpn]
    Metrics:
      type: object
      properties:
        t_intercept: { type: [number, 'null'] }
        final_error: { type: number }
        path_length: { type: number }
        min_clearance: { type: [number, 'null'], description: To the true obstacle boundary. }
        peak_velocity: { type: number }
        collisions: { type: integer }
        control_effort: { type: number }
        iterations: { type: integer }
        turning: { type: number }
        rms_acceleration: { type: number }
        rms_angular_rate: { type: number }
        duration: { type: number }
      additionalProperties: true
    PlanResponse:
      type: object
      required: [planner, status, trajectory, metrics, solver]
      properties:
        planner: { $ref: '#/components/schemas/Planner' }
        status: { type: string }
        trajectory: { $ref: '#/components/schemas/Trajectory' }
        metrics: { $ref: '#/components/schemas/Metrics' }
        solver: { type: object }
    VehicleConfigRequest:
      type: object
      required: [limits]
      properties:
        limits: { $ref: '#/components/schemas/Limits' }
        planner: { $ref: '#/components/schemas/Planner', description: 'Default `--default-planner` (decoupled).' }
        weights: { $ref: '#/components/schemas/Weights' }
        options: { $ref: '#/components/schemas/Options' }
        observer: { type: object, description: 'Observer configuration (geometry, noise, slip model, gate, …); defaults when absent.' }
        update_period: { type: number, minimum: 0.001, maximum: 60, description: 'Replan period (s); default `--update-period`, else the measured camera period.' }
        link_timeout: { type: number, minimum: 0.01, maximum: 3600, description: 'Default `--link-timeout` (0.5 s).' }
    VehicleConfig:
      type: object
      description: The resolved configuration.
      required: [limits, planner, options, observer, link_timeout]
      properties:
        limits: { $ref: '#/components/schemas/Limits' }
        planner: { $ref: '#/components/schemas/Planner' }
        weights: { $ref: '#/components/schemas/Weights' }
        options: { $ref: '#/components/schemas/Options' }
        observer: { type: object }
        update_period: { type: number }
        link_timeout: { type: number }
    Mission:
      type: object
      description: Exactly one of `target` / `goal`.
      properties:
        target: { $ref: '#/components/schemas/Target' }
        goal: { $ref: '#/components/schemas/Point' }
        obstacles: { $ref: '#/components/schemas/Obstacles' }
        t: { type: number, description: "Vehicle-clock time (s) at which the target's and obstacles' positions hold; default: the vehicle's latest observation time when the mission arrives." }
    Vehicle:
      type: object
      required: [id, config, mode, link, update_period]
      properties:
        id: { type: string }
        config: { $ref: '#/components/schemas/VehicleConfig' }
        mission: { $ref: '#/components/schemas/Mission' }
        mode: { $ref: '#/components/schemas/Mode' }
        link: { enum: [unknown, up, lost] }
        update_period: { type: number, description: Replan period in use (s). }
        estimate: { $ref: '#/components/schemas/Estimate' }
        plan: { $ref: '#/components/schemas/Plan' }
        last_failure: { type: string, description: 'Why the last replan failed (deadline, overload, rejected scene).' }
        replans: { type: integer, description: Replans answered since the vehicle was registered. }
        warm_replans: { type: integer, description: "Of them, those the vehicle's replanner warm-started from its previous plan (every one after a cold start: registration, new mission or configuration, link loss)." }
    Mode:
      enum: [tracking, avoiding, intercepted, stopped, infeasible]
    Observation:
      type: object
      required: [t]
      description: 'Target and obstacles, when present, replace the mission''s (their positions hold at `t`).'
      properties:
        t: { type: number, description: Vehicle clock (s). }
        wheels:
          type: object
          required: [left, right]
          properties:
            left: { type: number, description: rad/s }
            right: { type: number, description: rad/s }
        odometry:
          type: object
          required: [v, omega]
          properties:
            v: { type: number }
            omega: { type: number }
        imu:
          type: object
          required: [ax, ay, wz]
          properties:
            ax: { type: number }
            ay: { type: number }
            wz: { type: number }
        pose:
          type: object
          required: [x, y, theta]
          properties:
            x: { type: number }
            y: { type: number }
            theta: { type: number }
            t: { type: number, description: Capture time of a late camera fix. }
        target: { $ref: '#/components/schemas/Target' }
        obstacles: { $ref: '#/components/schemas/Obstacles' }
    Estimate:
      type: object
      required: [t, x, y, theta, v, omega, slip_ratio, slip_angle, covariance]
      properties:
        t: { type: number }
        x: { type: number }
        y: { type: number }
        theta: { type: number }
        v: { type: number }
        omega: { type: number }
        slip_ratio: { type: number }
        slip_angle: { type: number }
        covariance:
          type: array
          items: { type: number }
          description: 'Row-major 7×7 covariance of [x, y, θ, v, ω, slip_ratio, slip_angle].'
    Plan:
      type: object
      required: [vehicle, seq, t0, valid_until, mode, trajectory]
      properties:
        vehicle: { type: string }
        seq: { type: integer, minimum: 0, description: Increases with every plan of the vehicle. }
        t0: { type: number, description: 'Vehicle-clock start (s) = the estimate the plan was made from.' }
        valid_until: { type: number, description: 'Vehicle-clock time (s) after which the plan must not be followed: t0 + min(duration, link_timeout + update_period).' }
        mode: { $ref: '#/components/schemas/Mode' }
        trajectory: { $ref: '#/components/schemas/Trajectory' }
