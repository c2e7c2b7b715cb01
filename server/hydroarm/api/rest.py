"""REST API (FastAPI). Radians and metres everywhere; OpenAPI at /openapi.json, docs at /docs.

Malformed or non-finite input answers 422 with a message saying what is wrong; a command
that is refused (no lease, stale lease, out of reach, e-stop latched, controller offline...)
answers 409 ``{"accepted": false, "code": ..., "reason": ..., "holder": ...}``. Neither ever
reaches the setpoint stream. Moving and releasing the e-stop need the control lease (header
``X-Hydroarm-Lease``); ``POST /api/estop`` needs nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import threading
import time
from typing import Any

import numpy as np
from fastapi import FastAPI, Header, Query, Request
from fastapi.responses import JSONResponse, RedirectResponse, Response, StreamingResponse

from ..command import Code, Outcome
from ..dashboard import Dashboard
from ..envelope.schema import SceneBody
from ..kinematics.rotations import PoseError
from .auth import AccessGuard, AccessPolicy
from .models import (
    ControlBody,
    ElbowBody,
    EstopBody,
    HoldBody,
    IkBatchBody,
    IkBody,
    JointsBody,
    TargetBody,
    joints_array,
    pose_dict,
    robot_dict,
)

log = logging.getLogger("hydroarm.api")

LEASE_HEADER = "X-Hydroarm-Lease"
#: Request bodies larger than this are refused (413) before they are read into memory:
#: 100,000 poses as matrices are ~35 MB of JSON.
MAX_BODY_BYTES = 64 * 1024 * 1024
#: A batch whose estimated solve time exceeds this is refused (413) rather than started.
BATCH_BUDGET_S = 30.0
#: Pushed state: at most this often (the page and the console chart need no more).
PUSH_HZ = 10.0

REFUSED = {409: {"description": "refused: `code` says why, `reason` in words, `holder` who "
                                "holds the lease"}}


def source_of(request: Request) -> str:
    """Who asked: the client's address (and the name it took the lease under, if it said)."""
    client = request.client
    return f"rest {client.host}:{client.port}" if client else "rest ?"


def answer(out: Outcome, **extra) -> JSONResponse | dict:
    """200 with the outcome, or 409 with the refusal."""
    if not out.accepted:
        return JSONResponse(status_code=409, content={
            "accepted": False, "code": out.code.value, "reason": out.message,
            "holder": out.holder})
    return {"accepted": True, "code": out.code.value, "reason": None, **extra}


@functools.lru_cache(maxsize=8)
def _urdf_text(arm, mesh_uri_prefix: str) -> str:
    from ..urdf import urdf_xml  # trimesh: imported on the first request only

    return urdf_xml(arm, mesh_uri_prefix)


def create_app(dashboard: Dashboard, console: Any = None, *, policy: AccessPolicy | None = None,
               ) -> FastAPI:
    """The FastAPI app over one running dashboard (and optionally the 3D console).

    With a ``policy`` every request passes the token, Host and Origin checks of
    ``hydroarm.api.auth``; without one (tests of the API alone) nothing is checked.
    """
    arm = dashboard.arm
    from .. import __version__

    app = FastAPI(title="hydroarm", version=__version__,
                  description="REST API of the hydroarm teleoperation dashboard. Radians and "
                              "metres everywhere. Authenticate with `Authorization: Bearer "
                              "<token>`; commands that move the arm need the control lease "
                              f"(`POST /api/control`, then header `{LEASE_HEADER}`).")

    @app.exception_handler(PoseError)
    async def _pose_error(_: Request, exc: PoseError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @app.exception_handler(ValueError)
    async def _value_error(_: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    # -- reading -----------------------------------------------------------------------------
    @app.get("/healthz")
    def healthz() -> dict:
        snap = dashboard.snapshot()
        sp = snap.get("setpoint")
        return {"status": "ok" if dashboard.stream_alive else "stream down", "robot": arm.id,
                "controller_online": snap["controller_online"],
                "estop": snap["estop"]["active"], "seq": sp["seq"] if sp else 0}

    @app.get("/api/robot")
    def robot() -> dict:
        return robot_dict(arm)

    @app.get("/api/robot/urdf", response_class=Response,
             responses={200: {"content": {"text/xml": {}}}})
    def robot_urdf(mesh_uri_prefix: str = Query(
            "meshes/", max_length=500,
            description="what mesh file names start with (as `hydroarm urdf "
                        "--mesh-uri-prefix`)")) -> Response:
        """The URDF of the serial chain, the text `hydroarm urdf` writes."""
        return Response(_urdf_text(arm, mesh_uri_prefix), media_type="text/xml")

    @app.post("/api/fk")
    def fk(body: JointsBody) -> dict:
        q = joints_array(arm, body.joints)
        out = {"pose": pose_dict(arm.fk(q)), "actuators": arm.actuators(q).tolist(),
               "within_limits": bool(arm.within_limits(q))}
        if arm.redundant:
            out["elbow"] = float(arm.elbow(q))
        return out

    @app.post("/api/ik")
    def ik(body: IkBody) -> dict:
        if body.elbow is not None and not arm.redundant:
            raise ValueError(f"{arm.id} has no elbow parameter: 'elbow' must be null")
        T = body.pose.to_matrix()
        seed = None if body.seed is None else joints_array(arm, body.seed)
        sols, branches = arm.ik_branches(T, body.elbow)
        if seed is not None and len(sols):
            order = np.argsort(arm.distance(sols, seed))
            sols, branches = sols[order], branches[order]
        solutions = []
        for q, b in zip(sols, branches, strict=True):
            s = {"joints": q.tolist(), "actuators": arm.actuators(q).tolist(), "branch": int(b)}
            if arm.redundant:
                s["elbow"] = float(arm.elbow(q))
            solutions.append(s)
        reason = None
        if not solutions:
            reason = Code.OUT_OF_REACH.text
            if arm.redundant and body.elbow is not None:
                reason += " at this elbow height"
        out: dict[str, Any] = {"reachable": bool(solutions), "solutions": solutions,
                               "reason": reason}
        if arm.redundant and body.elbow_range:
            out["elbow_range"] = [list(iv) for iv in arm.elbow_range(T)]
        return out

    batches = threading.BoundedSemaphore(1)  # one batch at a time: each can take seconds
    cost = _batch_cost(arm)

    @app.post("/api/ik/batch", responses={
        413: {"description": "too much for one call (body size, or estimated solve time)"},
        429: {"description": "another batch is being solved: retry after it"}})
    def ik_batch(body: IkBatchBody):
        """Many poses at once, solved in chunks (bounded memory), one call at a time."""
        if body.elbows is not None and not arm.redundant:
            raise ValueError(f"{arm.id} has no elbow parameter: 'elbows' must be null")
        n = len(body.matrices if body.matrices is not None else body.positions)
        estimate = n * cost[body.elbows is not None]
        if estimate > BATCH_BUDGET_S:
            most = int(BATCH_BUDGET_S / cost[body.elbows is not None])
            return JSONResponse(status_code=413, content={"detail": (
                f"{n} poses would take about {estimate:.0f} s here (limit "
                f"{BATCH_BUDGET_S:g} s): send at most {most} per call"
                + ("" if body.elbows is not None or not arm.redundant else
                   ", or give elbows (much faster)"))})
        if not batches.acquire(blocking=False):
            return JSONResponse(status_code=429, headers={"Retry-After": "1"}, content={
                "detail": "another /api/ik/batch call is being solved: retry after it"})
        try:
            Ts = body.to_matrices()
            sols, idx = arm.ik_batch(Ts, body.elbows)
            reachable = np.zeros(len(Ts), dtype=bool)
            reachable[idx] = True
            content = {"count": len(Ts), "reachable": reachable.tolist(),
                       "pose_index": idx.tolist(), "joints": sols.tolist(),
                       "actuators": arm.actuators(sols).tolist() if len(sols) else []}
        finally:
            batches.release()
        return JSONResponse(content)  # already plain lists: skip FastAPI's re-encoding

    @app.get("/api/state")
    def state() -> dict:
        return dashboard.snapshot()

    @app.get("/api/state/stream", response_class=StreamingResponse,
             responses={200: {"content": {"text/event-stream": {}},
                              "description": "server-sent events: one `state` event (the "
                                             "body of GET /api/state) on every change, at "
                                             f"most {PUSH_HZ:g} a second"}})
    async def state_stream(request: Request) -> StreamingResponse:
        return StreamingResponse(_pushed_states(request, dashboard),
                                 media_type="text/event-stream",
                                 headers={"cache-control": "no-store",
                                          "x-accel-buffering": "no"})

    @app.get("/api/events")
    def events(limit: int = Query(100, ge=1, le=1000),
               kind: str | None = Query(None, max_length=40,
                                        description="only kinds starting with this")) -> dict:
        """The audit trail, most recent first (bounded)."""
        return {"events": dashboard.events.recent(limit, kind), "total": dashboard.events.total}

    # -- the control lease -------------------------------------------------------------------
    @app.post("/api/control", responses=REFUSED)
    def take_control(request: Request, body: ControlBody | None = None):
        body = body or ControlBody()
        source = source_of(request)
        holder = body.holder.strip() if body.holder and body.holder.strip() else source
        out = dashboard.take_control(holder, source, body.force)
        if not out.accepted:
            return answer(out)
        return {"lease": out.lease, "holder": out.holder, "ttl_s": out.ttl_s}

    @app.get("/api/control")
    def control() -> dict:
        """Who holds the lease (never its value), and for how long it stays without a renewal."""
        return dashboard.control()

    @app.delete("/api/control", responses=REFUSED)
    def release_control(request: Request,
                        lease: str | None = Header(None, alias=LEASE_HEADER)):
        return answer(dashboard.release(lease, source_of(request)), released=True)

    @app.post("/api/control/renew", responses=REFUSED)
    def renew_control(request: Request,
                      lease: str | None = Header(None, alias=LEASE_HEADER)):
        out = dashboard.renew(lease, source_of(request))
        return answer(out, holder=out.holder, ttl_s=out.ttl_s)

    # -- commands ----------------------------------------------------------------------------
    @app.post("/api/target", responses=REFUSED)
    def target(request: Request, body: TargetBody,
               lease: str | None = Header(None, alias=LEASE_HEADER)):
        source = source_of(request)
        if body.elbow is not None and not arm.redundant:
            raise ValueError(f"{arm.id} has no elbow parameter: 'elbow' must be null")
        if body.joints is not None:
            out = dashboard.set_target_joints(joints_array(arm, body.joints), lease, source)
        else:
            out = dashboard.set_target_pose(body.pose.to_matrix(), body.elbow, lease, source)
        return answer(out, joints=list(out.joints) if out.joints else None, elbow=out.elbow)

    @app.post("/api/elbow", responses=REFUSED)
    def elbow(request: Request, body: ElbowBody,
              lease: str | None = Header(None, alias=LEASE_HEADER)):
        """hrm7: move the elbow to z4 with the tool held still at its current target pose.
        Sent again while the elbow moves (a dragged slider), it continues from where it is."""
        if not arm.redundant:
            raise ValueError(f"{arm.id} has no elbow parameter")
        out = dashboard.set_elbow(body.elbow, lease, source_of(request))
        return answer(out, joints=list(out.joints) if out.joints else None, elbow=out.elbow)

    @app.post("/api/rate/{kind}", responses=REFUSED)
    def rate(request: Request, kind: str, body: dict[str, Any],
             lease: str | None = Header(None, alias=LEASE_HEADER)):
        """A rate command, ``kind`` "twist" or "joint_rates": the JSON of the Zenoh key
        ``command/<kind>`` (its schema is shipped), the lease in the header (or its ``lease``
        field). Hold-to-run: send it ~50 times a second; more than the dead-man timeout
        (default 100 ms) without one stops the arm, jerk-limited."""
        if kind not in ("twist", "joint_rates"):
            return JSONResponse({"detail": "kind is twist or joint_rates"}, status_code=404)
        out = dashboard.rate(kind, body, lease or body.get("lease"), source_of(request))
        return answer(out)

    @app.post("/api/hold")
    def hold(request: Request, body: HoldBody | None = None):
        """A smooth, jerk-limited stop where the arm is (no lease needed: it only stops)."""
        return answer(dashboard.hold((body or HoldBody()).reason, source_of(request)))

    @app.post("/api/estop")
    def estop(request: Request, body: EstopBody | None = None):
        """Latch the e-stop. Open to anyone who can reach the service: no token, no lease."""
        out = dashboard.estop(body.reason if body else "operator", source_of(request))
        if out.accepted:
            dashboard.wait_status(0.5)
        # Published on Zenoh even when the stream did not answer: still a 200, said plainly.
        return {"accepted": True, "estop": dashboard.snapshot()["estop"],
                "stream_latched": out.accepted, "reason": None if out.accepted else out.message}

    @app.post("/api/estop/reset", responses=REFUSED)
    def estop_reset(request: Request, lease: str | None = Header(None, alias=LEASE_HEADER)):
        out = dashboard.reset_estop(lease, source_of(request))
        if not out.accepted and out.code is Code.NOT_ESTOPPED:
            return {"accepted": True, "released": False, "estop": dashboard.snapshot()["estop"],
                    "reason": out.message}
        if not out.accepted:
            return answer(out)
        snap = dashboard.wait_status(1.0) or {}
        return {"accepted": True, "released": True, "estop": snap.get("estop"), "reason": None}

    # -- the scene: ground and keep-out zones ------------------------------------------------
    @app.get("/api/scene", response_model=SceneBody, response_model_exclude_none=True)
    def get_scene():
        """The ground height and keep-out zones every target and every tick is checked
        against (base frame, metres)."""
        scene = dashboard.scene()
        if scene is None:
            return JSONResponse(status_code=404, content={
                "detail": "this dashboard runs without a safety envelope"})
        return scene

    @app.put("/api/scene", responses=REFUSED)
    def put_scene(request: Request, body: SceneBody,
                  lease: str | None = Header(None, alias=LEASE_HEADER)):
        """Replace the scene (needs the lease). Bad geometry answers 422 naming the field. A
        scene the arm already violates is accepted; then only motions that increase the
        clearance are allowed (the operator can back out)."""
        out = dashboard.set_scene(body.to_scene(), lease, source_of(request))
        if not out.accepted:
            return answer(out)
        return {"accepted": True, "code": out.code.value, "reason": None,
                "message": out.message, "version": out.version, "scene": out.data}

    if console is not None:
        console.mount(app)
    else:
        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/docs")

    app.add_middleware(BodyLimit, max_bytes=MAX_BODY_BYTES)
    if policy is not None:
        app.add_middleware(AccessGuard, policy=policy,
                           on_refuse=lambda kind, source, code, detail: dashboard.refuse(
                               kind, source, code, detail))
    return app


def _batch_cost(arm) -> dict[bool, float]:
    """Seconds per pose of ``ik_batch`` on this machine, without and with elbows (measured
    on a small batch when the app starts; a generous estimate: 2x the measurement)."""
    rng = np.random.default_rng(0)
    lo, hi = arm.joint_limits.T
    q = rng.uniform(lo, hi, (256, arm.dof))
    q = q[arm.within_limits(q)][:64]
    T = arm.fk(q)
    out = {}
    for with_elbows in (False, True):
        z = arm.elbow(q) if with_elbows and arm.redundant else None
        t0 = time.perf_counter()
        arm.ik_batch(T, z)
        out[with_elbows] = 2.0 * (time.perf_counter() - t0) / len(q) + 2e-6  # + JSON, lists
    return out


class BodyLimit:
    """ASGI middleware: refuse (413) a request body over ``max_bytes``, declared or streamed,
    before it is all in memory."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            return await self._too_large(send)
        seen = 0

        async def counted():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _BodyTooLargeError
            return msg

        try:
            return await self.app(scope, counted, send)
        except _BodyTooLargeError:
            return await self._too_large(send)

    async def _too_large(self, send) -> None:
        body = json.dumps({"detail": f"request body over {self.max_bytes // 2**20} MB: split "
                                     "it (at most 100,000 poses per batch)"}).encode()
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/json"), (b"content-length",
                                                      str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class _BodyTooLargeError(Exception):
    pass


async def _pushed_states(request: Request, dashboard: Dashboard):
    """Server-sent events: the state on every status change, at most PUSH_HZ a second."""
    loop = asyncio.get_running_loop()
    changed = asyncio.Event()

    def on_status(_status: dict) -> None:
        loop.call_soon_threadsafe(changed.set)

    dashboard.listeners.append(on_status)
    try:
        while not await request.is_disconnected():
            yield f"event: state\ndata: {json.dumps(dashboard.snapshot())}\n\n"
            changed.clear()
            await asyncio.sleep(1.0 / PUSH_HZ)
            with contextlib.suppress(TimeoutError):  # a heartbeat every 5 s at least
                await asyncio.wait_for(changed.wait(), timeout=5.0)
    finally:
        dashboard.listeners.remove(on_status)
