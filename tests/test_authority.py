"""One command authority, tested like an attacker would: no token, a foreign Host or Origin,
a stale or stolen lease, a lapsed lease, a rogue Zenoh peer. Real HTTP, real Zenoh, the
stream in its own process; what reaches the arm is read from the setpoints a Zenoh
subscriber receives.
"""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import numpy as np
import pytest
import websockets
import zenoh

from conftest import Stack, free_port
from hydroarm import bus

MOVING = [("POST", "/api/target", {"joints": None}), ("POST", "/api/elbow", {"elbow": 0.8}),
          ("POST", "/api/estop/reset", None)]


@pytest.fixture(scope="module")
def stack():
    s = Stack("hrm7", rate_hz=100.0, console=True)
    yield s
    s.close()


@pytest.fixture
def fresh(stack):
    """Each test starts with the stack's lease, the e-stop clear and the arm home at rest."""
    stack.reset()
    return stack


def anon(stack: Stack, **headers) -> httpx.Client:
    """A client without the token (a page or a script on this machine that wasn't given it)."""
    return httpx.Client(base_url=stack.url, timeout=10, trust_env=False, headers=headers)


def moved(stack: Stack, since: int) -> bool:
    """Did any setpoint after seq ``since`` move (more than rounding, 1e-12 rad) from the one
    at ``since``? (A hold recomputes a resting setpoint: ~1e-31 rad differences.)"""
    joints, _ = stack.rec.snapshot()
    after = [m["position"] for m in joints if m["seq"] >= since]
    diff = max((np.abs(np.subtract(p, after[0])).max() for p in after[1:]), default=0.0)
    return bool(diff > 1e-12)


def last_seq(stack: Stack) -> int:
    stack.wait(lambda: stack.rec.snapshot()[0], 2, "setpoints")
    return stack.rec.snapshot()[0][-1]["seq"]


def far_joints(stack: Stack) -> list[float]:
    q = stack.arm.home.copy()
    q[0] += 0.5
    return q.tolist()


# -- the token ------------------------------------------------------------------------------
def test_every_api_route_needs_the_token_but_estop_and_health(stack):
    spec = stack.http.get("/openapi.json").json()
    routes = [(m.upper(), path) for path, ops in spec["paths"].items() for m in ops]
    assert len(routes) > 15
    with anon(stack) as c:
        for method, path in routes:
            url = path.replace("{tab}", "a" * 16).replace("{action}", "take")
            r = c.request(method, url, json={})
            if (method, path) in {("POST", "/api/estop"), ("GET", "/healthz")}:
                assert r.status_code != 401, (method, path)
            elif path.startswith("/api/"):
                assert r.status_code == 401, (method, path, r.status_code)
                assert r.json()["code"] == "unauthorized"
                assert r.headers["www-authenticate"] == "Bearer"
        # a wrong token is no token
        r = c.get("/api/state", headers={"Authorization": "Bearer not-the-token"})
        assert r.status_code == 401
        r = c.get("/api/state", headers={"Cookie": f"hydroarm_token_{stack.port}=wrong"})
        assert r.status_code == 401


def test_the_printed_url_sets_an_httponly_strict_cookie(stack):
    with anon(stack) as c:
        r = c.get("/")
        assert r.status_code == 401 and "Token needed" in r.text and "E-STOP" in r.text
        r = c.get("/", params={"token": "wrong"})
        assert r.status_code == 401
        r = c.get("/", params={"token": stack.token}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        cookie = r.headers["set-cookie"]
        assert f"hydroarm_token_{stack.port}={stack.token}" in cookie
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
        # the cookie is the token: the page and the API open with it
        assert c.get("/api/state").status_code == 200
        page = c.get("/")
        assert page.status_code == 200 and 'id="viewer"' in page.text


# -- Host and Origin --------------------------------------------------------------------------
@pytest.mark.parametrize("method, path", [("GET", "/api/state"), ("POST", "/api/estop"),
                                          ("GET", "/healthz"), ("GET", "/")])
def test_a_foreign_host_is_refused(fresh, method, path):
    """A DNS-rebinding page talks to 127.0.0.1 but its requests carry its own host name."""
    stack = fresh
    r = stack.http.request(method, path, headers={"Host": "evil.example.com:8000"})
    assert r.status_code == 400 and r.json()["code"] == "foreign_host"
    assert not stack.dashboard.estop_active


def test_allowed_hosts_are_the_bound_address_localhost_and_loopback(stack):
    for host in (f"127.0.0.1:{stack.port}", f"localhost:{stack.port}", "LOCALHOST",
                 f"[::1]:{stack.port}"):
        assert stack.http.get("/api/state", headers={"Host": host}).status_code == 200, host


def test_a_foreign_origin_cannot_command(fresh):
    stack = fresh
    evil = {"Origin": "http://evil.example.com"}
    seq = last_seq(stack)
    r = stack.post("/api/target", json={"joints": far_joints(stack)}, headers=evil)
    assert r.status_code == 403 and r.json()["code"] == "foreign_origin"
    r = stack.http.delete("/api/control", headers={**evil, "X-Hydroarm-Lease": stack.lease})
    assert r.status_code == 403
    r = stack.http.post("/api/control", json={"force": True}, headers=evil)
    assert r.status_code == 403
    # the same requests from the console's own origin pass
    own = {"Origin": stack.url}
    assert stack.post("/api/control/renew", headers=own).status_code == 200
    time.sleep(0.3)
    assert not moved(stack, seq)
    assert stack.state()["lease"]["holder"] == "tests"
    # stopping is open to every origin
    r = stack.http.post("/api/estop", headers=evil, json={"reason": "from another page"})
    assert r.status_code == 200 and stack.dashboard.estop_active


def test_a_foreign_origin_websocket_is_refused(stack):
    async def attempt(origin: str) -> int | None:
        url = f"ws://127.0.0.1:{stack.port}/viser/tab/{'a' * 16}"
        try:
            async with websockets.connect(url, origin=origin, subprotocols=["viser-v1.1.1"],
                                          additional_headers={"Authorization":
                                                              f"Bearer {stack.token}"}) as ws:
                await ws.recv()
        except websockets.InvalidStatus as exc:
            return exc.response.status_code
        return None

    assert asyncio.run(attempt("http://evil.example.com")) == 403


# -- the lease ---------------------------------------------------------------------------------
def test_lease_contention_names_the_holder_and_takeover_is_logged(fresh):
    stack = fresh
    r = stack.http.post("/api/control", json={"holder": "script B"})
    assert r.status_code == 409 and r.json()["code"] == "lease_held"
    assert r.json()["holder"] == "tests"
    assert stack.http.get("/api/control").json()["holder"] == "tests"
    # B forces it: A's lease goes stale at once, A is refused with B named
    r = stack.http.post("/api/control", json={"holder": "script B", "force": True})
    assert r.status_code == 200
    lease_b = r.json()["lease"]
    assert r.json()["holder"] == "script B" and lease_b != stack.lease
    seq = last_seq(stack)
    r = stack.post("/api/target", json={"joints": far_joints(stack)})
    assert r.status_code == 409 and r.json()["code"] == "stale_lease"
    assert r.json()["holder"] == "script B"
    time.sleep(0.3)
    assert not moved(stack, seq)
    r = stack.post("/api/target", json={"joints": far_joints(stack)}, lease=lease_b)
    assert r.status_code == 200
    events = stack.http.get("/api/events", params={"kind": "lease"}).json()["events"]
    takeover = next(e for e in events if e["kind"] == "lease.takeover")
    assert "script B" in takeover["message"] and "tests" in takeover["message"]
    # B releases: the arm holds and nobody holds the lease
    r = stack.http.delete("/api/control", headers={"X-Hydroarm-Lease": lease_b})
    assert r.status_code == 200 and stack.http.get("/api/control").json()["holder"] is None
    stack.wait(lambda: stack.state()["mode"] == "hold", 2, "a hold on release")


@pytest.mark.parametrize("lease", [None, "", "forged-lease-value", "STALE"])
def test_commands_without_the_current_lease_reach_nothing(fresh, lease):
    stack = fresh
    if lease == "STALE":
        lease = stack.lease
        stack.take_lease("someone else", force=True)
    before = stack.state()["target"]["joints"]
    seq = last_seq(stack)
    for method, path, body in MOVING:
        if body and "joints" in body:
            body = {"joints": far_joints(stack)}
        headers = {"X-Hydroarm-Lease": lease} if lease is not None else {}
        r = stack.http.request(method, path, json=body, headers=headers)
        assert r.status_code == 409, (path, r.text)
        assert r.json()["code"] in ("no_lease", "stale_lease")
        assert r.json()["holder"] == stack.state()["lease"]["holder"]
    time.sleep(0.3)
    assert not moved(stack, seq)
    assert np.allclose(stack.state()["target"]["joints"], before, atol=1e-12, rtol=0)


def test_the_lease_value_is_never_published(fresh):
    stack = fresh
    stack.post("/api/target", json={"joints": far_joints(stack)})
    events = json.dumps(stack.http.get("/api/events", params={"limit": 1000}).json())
    state = json.dumps(stack.state()) + stack.http.get("/api/control").text
    assert stack.lease not in events and stack.lease not in state
    assert stack.token not in events


def test_a_lapsed_lease_holds_the_arm():
    stack = Stack("hrm7", rate_hz=100.0, lease_ttl_s=0.8)
    try:
        q = stack.arm.home.copy()
        q[0] += 0.7  # a long move: ~1.5 s at the joint's speed limit
        r = stack.post("/api/target", json={"joints": q.tolist()})
        assert r.status_code == 200
        # the holder goes quiet: within ttl the lease lapses and the arm holds short of q
        stack.wait(lambda: stack.http.get("/api/control").json()["holder"] is None, 3,
                   "the lease to lapse")
        stack.wait(lambda: stack.at_rest(), 5, "the arm to stop")
        snap = stack.state()
        assert snap["mode"] == "hold"
        assert abs(snap["setpoint"]["joints"]["position"][0] - q[0]) > 0.1
        r = stack.post("/api/target", json={"joints": q.tolist()})
        assert r.status_code == 409 and r.json()["code"] == "stale_lease"
        lapses = stack.http.get("/api/events", params={"kind": "lease.lapse"}).json()["events"]
        assert lapses and "tests" in lapses[0]["message"]
        # renewing keeps it: 2 s (2.5 ttl) of renewals every 0.25 s, no lapse
        stack.take_lease()
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            assert stack.post("/api/control/renew").status_code == 200
            time.sleep(0.25)
        assert stack.http.get("/api/control").json()["holder"] == "tests"
    finally:
        stack.close()


# -- stopping is open to everyone, releasing is not ---------------------------------------------
def test_anyone_may_stop_only_the_holder_may_release(fresh):
    stack = fresh
    stack.post("/api/target", json={"joints": far_joints(stack)})
    with anon(stack) as c:
        r = c.post("/api/estop", json={"reason": "passer-by"})
        assert r.status_code == 200 and r.json()["estop"]["active"]
        assert c.post("/api/estop/reset").status_code == 401
    r = stack.post("/api/estop/reset", lease=None)
    assert r.status_code == 409 and r.json()["code"] == "no_lease"
    assert stack.dashboard.estop_active
    r = stack.post("/api/estop/reset")
    assert r.status_code == 200 and r.json()["released"]
    presses = stack.http.get("/api/events", params={"kind": "estop"}).json()["events"]
    kinds = [(e["kind"], e["accepted"]) for e in presses[:3]]
    assert ("estop.reset", True) in kinds and ("estop.reset", False) in kinds
    assert any(e["kind"] == "estop" and e["message"] == "passer-by" for e in presses)


def test_a_rogue_zenoh_peer_can_stop_but_not_release(fresh):
    stack = fresh
    s = zenoh.open(bus.session_config(listen=[], connect=[stack.endpoint]))
    try:
        pub = s.declare_publisher(bus.key("hrm7", "estop"))
        time.sleep(0.3)
        pub.put(bus.encode_estop(robot="hrm7", active=True, reason="rogue", source="rogue"))
        stack.wait(lambda: stack.dashboard.estop_active, 2, "the rogue e-stop to latch")
        # it tries to release it, even pretending to be the dashboard: nothing
        for source in ("rogue", stack.dashboard.name):
            pub.put(bus.encode_estop(robot="hrm7", active=False, reason="go", source=source))
        time.sleep(0.5)
        assert stack.dashboard.estop_active
        ev = stack.http.get("/api/events", params={"kind": "estop"}).json()["events"][0]
        assert ev["source"] == "zenoh rogue" and ev["message"] == "rogue"
    finally:
        s.close()


def test_direct_connections_to_the_3d_view_are_closed_before_any_data(stack):
    """viser's own port is on loopback; a page (or anything) connecting to it directly, with
    any Origin, is closed before a single scene message is sent."""
    if True:
        async def attempt(origin: str | None) -> list:
            got = []
            try:
                async with websockets.connect(
                        f"ws://127.0.0.1:{stack.console.port}", origin=origin,
                        subprotocols=["viser-v1.1.1"], open_timeout=5) as ws:
                    got.append(await asyncio.wait_for(ws.recv(), 3))  # one is too many
            except (websockets.ConnectionClosed, TimeoutError):
                pass
            return got

        for origin in ("http://evil.example.com", stack.url, None):
            assert asyncio.run(attempt(origin)) == [], origin
        assert stack.console.stats["refused_connections"] >= 3


def test_a_second_dashboard_port_gets_its_own_cookie():
    """Cookies are per host, not per port: each dashboard's cookie has its port in its name."""
    from hydroarm.api.auth import AccessPolicy

    a, b = AccessPolicy("t1", 8000), AccessPolicy("t2", 8001)
    assert a.cookie != b.cookie
    assert a.token_ok(None, f"{a.cookie}=t1; {b.cookie}=t2")
    assert not a.token_ok(None, f"{b.cookie}=t1")
    assert free_port() > 0
