"""The safety envelope in the running dashboard: real HTTP, the stream in its own process, the
simulated controller, and a real Zenoh subscriber recording every setpoint.

What the arm really did is judged from the published setpoints with an independent distance
computation: points sampled on the arm's own meshes (vertices and surface samples, posed with
the model's frames and cylinder poses) and on the payload's axis, against the zones' and the
ground's signed distances written out here, not the envelope's kernels.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from conftest import Stack, random_configs
from hydroarm.meshes import cylinder_meshes, cylinder_poses, link_meshes

MARGIN = 0.05  # the dashboard's default environment margin, m
LEASE = "X-Hydroarm-Lease"


# -- an independent look at the arm -------------------------------------------------------------
def zone_sdf(p: np.ndarray, zone: dict) -> np.ndarray:
    """Signed distance from points (..., 3) to a zone given as in the REST body."""
    if "sphere" in zone:
        g = zone["sphere"]
        return np.linalg.norm(p - np.asarray(g["center"]), axis=-1) - g["radius"]
    if "box" in zone:
        g = zone["box"]
        q = np.abs(p - np.asarray(g["center"])) - 0.5 * np.asarray(g["size"])
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    g = zone["cylinder"]
    d = p - np.asarray(g["center"])
    rho = np.hypot(d[..., 0], d[..., 1]) - g["radius"]
    dz = np.abs(d[..., 2]) - 0.5 * g["height"]
    return (np.hypot(np.maximum(rho, 0), np.maximum(dz, 0))
            + np.minimum(np.maximum(rho, dz), 0))


class ArmPoints:
    """Points on the arm's meshes (and the payload's axis) at configurations, world frame."""

    def __init__(self, arm, per_mesh: int = 600):
        self.arm = arm
        spec = arm.model.collision
        self.link_points = []
        for m in link_meshes(arm):
            pts, _ = trimesh.sample.sample_surface(m, per_mesh, seed=1)
            self.link_points.append(np.vstack([m.vertices, pts]))
        self.cyl_points = []
        for c in cylinder_meshes(arm):
            parts = []
            for part in ("barrel", "rod"):
                pts, _ = trimesh.sample.sample_surface(c[part], per_mesh, seed=2)
                parts.append(np.vstack([c[part].vertices, pts]))
            self.cyl_points.append(parts)
        t = np.linspace(0.0, 1.0, 50)[:, None]
        self.payload_axis = (np.asarray(spec.payload.start)
                             + t * (np.subtract(spec.payload.end, spec.payload.start)))
        self.payload_radius = spec.payload.radius
        names = [f"link_{k}" for k in range(arm.dof + 1)]
        exempt = set(spec.ground_exempt)
        self.ground_bodies = [k for k in range(1, arm.dof + 1)
                              if not any(e.startswith(names[k] + "_") for e in exempt)]

    def bodies(self, q: np.ndarray) -> list[tuple[str, np.ndarray, float]]:
        """(name, world points, radius) of every body at q; meshes have radius 0."""
        F = self.arm.frames(q)
        out = []
        for k, pts in enumerate(self.link_points):
            out.append((f"link {k}", pts @ F[k][:3, :3].T + F[k][:3, 3], 0.0))
        for (barrel, rod), pose in zip(self.cyl_points, cylinder_poses(self.arm, q),
                                       strict=True):
            for name, pts, T in (("barrel", barrel, pose["barrel_transform"]),
                                 ("rod", rod, pose["rod_transform"])):
                out.append((f"{pose['name']} {name}", pts @ T[:3, :3].T + T[:3, 3], 0.0))
        T = self.arm.fk(q)
        out.append(("payload", self.payload_axis @ T[:3, :3].T + T[:3, 3], self.payload_radius))
        return out

    def zone_clearance(self, q: np.ndarray, zones: list[dict]) -> tuple[float, str]:
        """The least distance of the arm (bodies other than the base) to the zones at q."""
        best = (np.inf, "")
        for name, pts, r in self.bodies(q)[1:]:
            for z in zones:
                d = float(zone_sdf(pts, z).min()) - r
                if d < best[0]:
                    best = (d, f"{name} to {z['name']}")
        return best

    def ground_clearance(self, q: np.ndarray, ground_z: float = 0.0) -> float:
        """The least height above the ground of the bodies the model does not exempt (the
        base stands on it, the first link turns on the base)."""
        bodies = self.bodies(q)
        heights = [float(bodies[k][1][:, 2].min()) for k in self.ground_bodies]
        heights += [float(pts[:, 2].min()) - r for _, pts, r in bodies[self.arm.dof + 1:]]
        return min(heights) - ground_z


# -- the stack ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def stack():
    s = Stack("hrm7", rate_hz=200.0)
    yield s
    s.close()


@pytest.fixture(scope="module")
def probe(stack):
    return ArmPoints(stack.arm)


def put_scene(stack: Stack, zones: list[dict], ground_z: float = 0.0, lease: str | None = None):
    return stack.http.put("/api/scene", json={"ground_z": ground_z, "zones": zones},
                          headers={LEASE: lease or stack.lease})


@pytest.fixture
def fresh(stack):
    """The stack's lease, no zones, the arm home at rest; the recorder empty. (Home within
    1e-6 rad: after some elbow moves the generator settles within its 1e-9 actuator-space
    tolerance, a few 1e-9 rad off in joint space, which ``Stack.reset`` does not accept.)"""
    stack.take_lease()
    assert put_scene(stack, []).status_code == 200
    if stack.state()["estop"]["active"]:
        assert stack.post("/api/estop/reset").status_code == 200
    r = stack.post("/api/target", json={"joints": stack.arm.home.tolist()})
    assert r.status_code == 200, r.text
    stack.wait(lambda: stack.at_rest(1e-6), 30, "the arm home")
    stack.rec.clear()
    return stack


def setpoints(stack: Stack) -> np.ndarray:
    joints, _ = stack.rec.snapshot()
    return np.array([m["position"] for m in joints])


def last_seq(stack: Stack) -> int:
    stack.wait(lambda: stack.rec.snapshot()[0], 5, "setpoints")
    return stack.rec.snapshot()[0][-1]["seq"]


def still(stack: Stack) -> bool:
    sp = stack.state()["setpoint"]
    return bool(sp) and float(np.abs(sp["joints"]["velocity"]).max()) < 1e-9


def box_at(name: str, center, size=0.3) -> dict:
    return {"name": name, "box": {"center": [float(c) for c in center], "size": [size] * 3}}


def swing(arm, joint: int = 0, amount: float = 0.8) -> np.ndarray:
    q = arm.home.copy()
    q[joint] += amount
    assert arm.within_limits(q)
    return q


# -- refusals -------------------------------------------------------------------------------------
def test_a_target_under_the_floor_is_refused_naming_the_body_and_nothing_streams(fresh, probe):
    stack, arm = fresh, fresh.arm
    qs = random_configs(arm, 3000, seed=4)
    q = qs[np.argmax(arm.fk(qs)[:, 2, 3] < -0.1)]
    assert probe.ground_clearance(q) < -0.05  # independently: the tool is under the floor
    before = stack.state()["target"]["version"]
    seq = last_seq(stack)
    r = stack.post("/api/target", json={"joints": q.tolist()})
    assert r.status_code == 409, r.text
    body = r.json()
    assert body["code"] == "collision"
    assert "with ground" in body["reason"] and "collision: " in body["reason"]
    named = body["reason"].split("collision: ")[1].split(" with ")[0]
    assert named in stack.dashboard.envelope.body_names
    time.sleep(0.3)
    assert stack.state()["target"]["version"] == before
    joints, _ = stack.rec.snapshot()
    after = np.array([m["position"] for m in joints if m["seq"] > seq])
    assert len(after) > 20 and np.abs(after - after[0]).max() == 0.0
    events = stack.http.get("/api/events", params={"kind": "target"}).json()["events"]
    assert events[0]["code"] == "collision" and not events[0]["accepted"]


def test_a_target_in_a_zone_is_refused_with_both_bodies_named(fresh, probe):
    stack, arm = fresh, fresh.arm
    q = swing(arm, 0, 0.5)
    zone = box_at("truck", arm.fk(q)[:3, 3], 0.4)
    assert put_scene(stack, [zone]).status_code == 200
    assert probe.zone_clearance(q, [zone])[0] < 0  # independently: inside the truck
    r = stack.post("/api/target", json={"joints": q.tolist()})
    assert r.status_code == 409
    assert r.json()["code"] == "collision"
    reason = r.json()["reason"]
    assert "with zone 'truck'" in reason
    assert reason.split("collision: ")[1].split(" with ")[0] in ("payload", "link_7_wrist_roll",
                                                                  "link_6_wrist_yaw",
                                                                  "link_5_wrist_pitch")
    # the same as a pose: IK finds the joints, the envelope refuses them
    pose = {"matrix": arm.fk(q).tolist()}
    r = stack.post("/api/target", json={"pose": pose})
    assert r.status_code == 409 and r.json()["code"] == "collision"
    time.sleep(0.2)
    Q = setpoints(stack)
    assert np.abs(Q - Q[0]).max() == 0.0


def test_a_path_through_a_zone_is_refused_though_both_ends_are_clear(fresh, probe):
    stack, arm = fresh, fresh.arm
    q1 = swing(arm, 0, -0.75)
    mid = arm.home.copy()
    mid[0] += -0.375
    zone = box_at("wall", arm.fk(mid)[:3, 3], 0.25)
    assert put_scene(stack, [zone]).status_code == 200
    # independently: both ends well clear, the middle of the swing inside the wall
    assert probe.zone_clearance(arm.home, [zone])[0] > 0.2
    assert probe.zone_clearance(q1, [zone])[0] > 0.2
    assert probe.zone_clearance(mid, [zone])[0] < 0
    r = stack.post("/api/target", json={"joints": q1.tolist()})
    assert r.status_code == 409, r.text
    assert r.json()["code"] == "path_collision"
    assert "with zone 'wall'" in r.json()["reason"] and "on the way" in r.json()["reason"]
    time.sleep(0.2)
    Q = setpoints(stack)
    assert np.abs(Q - Q[0]).max() == 0.0
    # without the wall the same target flies
    assert put_scene(stack, []).status_code == 200
    assert stack.post("/api/target", json={"joints": q1.tolist()}).status_code == 200
    stack.wait(lambda: stack.at_rest(1e-6), 30, "the swing")


#: A configuration of hrm7 whose pose has a long self-motion (the elbow swings ~0.3 m from
#: here to ELBOW_END), found by a search over random configurations.
ELBOW_START = [-0.7128179167474984, 0.028793614631851483, 0.0273817551706923,
               2.103891172391925, -0.45008293352998474, -0.49359721603309314,
               1.2438602010690447]
ELBOW_END = 1.3623330458413412


def test_an_elbow_move_through_a_zone_is_refused(fresh, probe):
    """The self-motion's samples are checked, not only its end: a small lamp where the elbow
    passes mid-way, clear of both ends, refuses the move."""
    from hydroarm.envelope import Scene
    from hydroarm.motion import self_motion_samples

    stack, arm = fresh, fresh.arm
    q = np.array(ELBOW_START)
    assert stack.post("/api/target", json={"joints": q.tolist()}).status_code == 200
    stack.wait(lambda: stack.at_rest(1e-6), 30, "the start of the elbow move")
    T = arm.fk(q)
    path = self_motion_samples(arm, T, q, ELBOW_END)
    env = stack.dashboard.envelope
    zone = None
    for k in range(len(path) // 3, 2 * len(path) // 3, 8):  # a point the elbow passes
        for p in probe.bodies(path[k])[3][1][::7]:  # link 3, the upper arm
            z = {"name": "lamp", "sphere": {"center": p.tolist(), "radius": 0.02}}
            e = env.with_scene(Scene.from_dict({"zones": [z]}))
            if not e.violates(path[0]) and not e.violates(path[-1]):
                zone = z
                break
        if zone is not None:
            break
    assert zone is not None
    # independently: the upper arm really passes through the lamp; both ends are clear of it
    assert min(probe.zone_clearance(p, [zone])[0] for p in path) < 0
    assert probe.zone_clearance(path[0], [zone])[0] > MARGIN
    assert probe.zone_clearance(path[-1], [zone])[0] > MARGIN
    assert put_scene(stack, [zone]).status_code == 200
    r = stack.post("/api/elbow", json={"elbow": ELBOW_END})
    assert r.status_code == 409, r.text
    assert r.json()["code"] == "path_collision" and "zone 'lamp'" in r.json()["reason"]
    assert put_scene(stack, []).status_code == 200
    assert stack.post("/api/elbow", json={"elbow": ELBOW_END}).status_code == 200
    stack.wait(lambda: stack.at_rest(1e-6), 60, "the elbow")


# -- a session ------------------------------------------------------------------------------------
def session_zones(arm, probe, rng) -> list[dict]:
    """Zones of every shape where the arm can go, none within a margin of the arm at home."""
    qs = random_configs(arm, 300, seed=7)
    tools = arm.fk(qs)[:, :3, 3]
    tools = tools[tools[:, 2] > 0.4]
    zones: list[dict] = []
    kinds = ["box", "sphere", "cylinder"] * 3
    while len(zones) < len(kinds):
        c = tools[rng.integers(len(tools))] + rng.normal(0, 0.1, 3)
        kind = kinds[len(zones)]
        name = f"{kind}{len(zones)}"
        if kind == "box":
            z = {"name": name, "box": {"center": c.tolist(),
                                       "size": rng.uniform(0.2, 0.5, 3).tolist()}}
        elif kind == "sphere":
            z = {"name": name, "sphere": {"center": c.tolist(),
                                          "radius": float(rng.uniform(0.1, 0.25))}}
        else:
            z = {"name": name, "cylinder": {"center": c.tolist(),
                                            "radius": float(rng.uniform(0.1, 0.2)),
                                            "height": float(rng.uniform(0.3, 0.8))}}
        if probe.zone_clearance(arm.home, [z])[0] > 0.3:
            zones.append(z)
    return zones


def test_a_session_of_random_targets_never_brings_the_arm_within_the_margin(fresh, probe):
    """Joint and pose targets, reachable and not, sent every 0.25 s without waiting for the
    arm (so it is retargeted while it moves, along paths no check saw as a straight line):
    no published setpoint has any part of the arm within the margin of a zone or the ground."""
    stack, arm = fresh, fresh.arm
    rng = np.random.default_rng(8)
    zones = session_zones(arm, probe, rng)
    assert put_scene(stack, zones).status_code == 200
    outcomes: dict[str, int] = {}
    qs = random_configs(arm, 60, seed=9)
    for i, q in enumerate(qs):
        if i % 3 == 2:  # a pose: sometimes out of reach
            T = arm.fk(q)
            T[:3, 3] *= rng.choice([1.0, 1.0, 1.6])
            r = stack.post("/api/target", json={"pose": {"matrix": T.tolist()}})
        else:
            r = stack.post("/api/target", json={"joints": q.tolist()})
        code = r.json()["code"]
        outcomes[code] = outcomes.get(code, 0) + 1
        time.sleep(0.25 if code == "ok" else 0.02)
    try:
        stack.wait(lambda: still(stack), 60, "the arm to settle")
    except AssertionError:
        st = stack.state()
        raise AssertionError(f"not still: mode {st['mode']}, target {st['target']}, setpoint "
                             f"{st['setpoint']}, clearance {st['clearance']}") from None
    time.sleep(0.1)
    Q = setpoints(stack)
    assert outcomes.get("ok", 0) >= 8, outcomes
    assert outcomes.get("collision", 0) + outcomes.get("path_collision", 0) >= 5, outcomes
    assert outcomes.get("out_of_reach", 0) >= 1, outcomes
    assert len(Q) > 500
    moved = np.abs(np.diff(Q, axis=0)).max(axis=1) > 1e-9
    assert moved.sum() > 200
    worst_zone, worst_ground = (np.inf, ""), np.inf
    for q in Q[np.flatnonzero(moved) + 1]:
        worst_zone = min(worst_zone, probe.zone_clearance(q, zones))
        worst_ground = min(worst_ground, probe.ground_clearance(q))
    assert worst_zone[0] >= MARGIN - 1e-6, worst_zone
    assert worst_ground >= MARGIN - 1e-6, worst_ground
    clearance = stack.state()["clearance"]
    assert clearance["slowed_ticks"] > 0  # the guard had work to do


# -- a scene the arm already violates -------------------------------------------------------------
def test_backing_out_of_a_violated_scene_works(fresh, probe):
    stack, arm = fresh, fresh.arm
    q0 = arm.home
    side = swing(arm, 0, 0.12)  # the tool a little round the base axis
    zone = {"name": "crate", "sphere": {"center": arm.fk(side)[:3, 3].tolist(),
                                        "radius": 0.2}}
    r = put_scene(stack, [zone])
    assert r.status_code == 200
    assert "only motions that increase the clearance are allowed" in r.json()["message"]
    start = probe.zone_clearance(q0, [zone])[0]
    assert start < MARGIN
    st = stack.state()["clearance"]
    assert st["within_margin"] and st["body_b"] == "zone 'crate'"
    deeper = swing(arm, 0, 0.1)
    r = stack.post("/api/target", json={"joints": deeper.tolist()})
    assert r.status_code == 409 and r.json()["code"] in ("deepens_violation", "collision")
    assert "zone 'crate'" in r.json()["reason"]
    away = swing(arm, 0, -0.6)
    r = stack.post("/api/target", json={"joints": away.tolist()})
    assert r.status_code == 200, r.text
    stack.wait(lambda: stack.at_rest(1e-6), 30, "backing out")
    Q = setpoints(stack)
    d = np.array([probe.zone_clearance(q, [zone])[0] for q in Q[::4]])
    # the envelope keeps each violated capsule pair from getting closer; the meshes inside
    # the capsules follow to within a millimetre
    assert d.min() >= d[0] - 1e-3, (d[0], d.min())
    assert d[-1] > MARGIN, d[-1]
    assert not stack.state()["clearance"]["within_margin"]


# -- the speed law in the stream ------------------------------------------------------------------
def move_and_record(stack: Stack, q: np.ndarray, joint: int = 0) -> np.ndarray:
    """(position, velocity) of one joint on every moving tick of a move to q."""
    stack.rec.clear()
    r = stack.post("/api/target", json={"joints": q.tolist()})
    assert r.status_code == 200, r.text
    stack.wait(lambda: stack.at_rest(1e-6), 30, "the move")
    time.sleep(0.05)
    joints, _ = stack.rec.snapshot()
    pv = np.array([(m["position"][joint], m["velocity"][joint]) for m in joints])
    return pv[np.abs(pv[:, 1]) > 1e-9]


def test_speed_scaling_slows_toward_a_zone_and_never_away(fresh, probe):
    """The same swing with and without a zone just past its end: toward the zone the arm is
    slower at the same place for much of the way (and never faster), takes longer, and still
    arrives; away from it, the speeds are those of the swing without a zone, tick for tick."""
    stack, arm = fresh, fresh.arm
    q1 = swing(arm, 0, 0.45)
    beyond = arm.home.copy()
    beyond[0] += 0.45 + 0.22
    zone = {"name": "pallet", "sphere": {"center": arm.fk(beyond)[:3, 3].tolist(),
                                         "radius": 0.15}}
    end_clear = probe.zone_clearance(q1, [zone])[0]
    assert MARGIN + 0.02 < end_clear < 0.35, end_clear
    free_to = move_and_record(stack, q1)
    free_back = move_and_record(stack, arm.home)
    assert put_scene(stack, [zone]).status_code == 200
    guarded_to = move_and_record(stack, q1)
    guarded_back = move_and_record(stack, arm.home)
    j = 0
    # toward: at each position of the swinging joint, never faster, often much slower
    pos_free, v_free = free_to[:, 0], np.abs(free_to[:, 1])
    pos, v = guarded_to[:, 0], np.abs(guarded_to[:, 1])
    v_free_here = np.interp(pos, pos_free, v_free)
    assert np.all(v <= v_free_here + 1e-3)
    assert np.mean(v < 0.8 * v_free_here) > 0.25
    assert len(guarded_to) >= len(free_to) + 10  # 50 ms longer at least
    assert abs(pos[-1] - q1[j]) < 1e-6  # and arrived
    # away: never slowed
    assert abs(len(free_back) - len(guarded_back)) <= 2
    n = min(len(free_back), len(guarded_back))
    assert np.abs(guarded_back[:n, 1] - free_back[:n, 1]).max() < 1e-6
    assert stack.state()["clearance"]["slowed_ticks"] > 0


# -- the scene over REST --------------------------------------------------------------------------
def test_scene_needs_the_lease_and_bad_geometry_is_422_naming_the_field(fresh):
    stack = fresh
    zones = [box_at("truck", [2.0, 0.0, 0.6], 0.5)]
    r = stack.http.put("/api/scene", json={"zones": zones})
    assert r.status_code == 409 and r.json()["code"] == "no_lease"
    r = put_scene(stack, zones, lease="not-the-lease")
    assert r.status_code == 409 and r.json()["code"] == "stale_lease"
    assert stack.http.get("/api/scene").json()["zones"] == []
    bad = [
        ({"zones": [{"name": "a", "box": {"center": [0, 0, 1], "size": [0.5, -0.5, 0.5]}}]},
         ["zones", 0, "box", "size", 1]),
        ({"zones": [{"name": "a", "sphere": {"center": [0, 0, 1], "radius": 0}}]},
         ["zones", 0, "sphere", "radius"]),
        ({"zones": [{"name": "a", "cone": {"center": [0, 0, 1]}}]}, ["zones", 0, "cone"]),
        ({"ground_z": "low"}, ["ground_z"]),
    ]
    for body, field in bad:
        r = stack.http.put("/api/scene", json=body, headers={LEASE: stack.lease})
        assert r.status_code == 422, r.text
        locs = [d["loc"][1:] for d in r.json()["detail"]]
        assert any(loc[:len(field)] == field for loc in locs), (field, locs)
    r = stack.http.put("/api/scene", content=b'{"zones": [{"name": "a", "sphere": '
                       b'{"center": [0, 0, NaN], "radius": 1}}]}',
                       headers={LEASE: stack.lease, "content-type": "application/json"})
    assert r.status_code == 422
    r = put_scene(stack, zones, ground_z=-0.2)
    assert r.status_code == 200 and r.json()["version"] >= 1
    assert stack.http.get("/api/scene").json() == {"ground_z": -0.2, "zones": zones}
    # the audit trail reaches the front over Zenoh, a moment after the PUT's answer
    def scene_events() -> list[dict]:
        return stack.http.get("/api/events", params={"kind": "scene"}).json()["events"]

    stack.wait(lambda: bool(scene_events()) and scene_events()[0]["accepted"], 5,
               "the accepted scene's event")
    events = scene_events()
    assert events[0]["accepted"] and events[0]["detail"]["zones"] == ["truck"]
    assert any(not e["accepted"] and e["code"] == "no_lease" for e in events)


def test_state_reports_the_nearest_pair(fresh, probe):
    stack, arm = fresh, fresh.arm
    tool = arm.fk(arm.home)[:3, 3]
    zone = {"name": "lamp", "sphere": {"center": (tool + np.array([0.0, 0.0, 0.5])).tolist(),
                                       "radius": 0.1}}
    assert put_scene(stack, [zone]).status_code == 200
    stack.wait(lambda: stack.state()["clearance"]["scene_version"] == stack.http.get(
        "/api/events", params={"kind": "scene"}).json()["events"][0]["detail"]["scene_version"],
        5, "the status of the new scene")
    c = stack.http.get("/api/state").json()["clearance"]
    assert c["body_b"] == "zone 'lamp'" and c["margin"] == MARGIN
    independent = probe.zone_clearance(arm.home, [zone])[0]
    # the envelope's capsules hold the meshes: never further than the meshes, a little nearer
    assert independent - 0.1 <= c["distance"] <= independent + 1e-9
    assert c["self"]["margin"] < MARGIN and c["self"]["distance"] > 0
    assert c["speed_scale"] == 1.0 and c["limiting"] is None


# -- the console in a real browser ----------------------------------------------------------------
def zone_pixels(png: bytes) -> int:
    """Pixels of the translucent violet zones over the light background."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((b > 180) & (b - g > 15) & (b - r > 5) & (r > 120) & (g > 100)))


def test_the_console_draws_zones_edits_them_and_explains_refusals(browser):
    from test_console_browser import open_console, set_slider, take_control

    stack = Stack("hrm7", rate_hz=100.0, console=True, take_lease=False)
    ctx = None
    try:
        arm = stack.arm
        ctx, pg, frame = open_console(browser, stack)
        frame.get_by_text("Nearest:").first.wait_for(timeout=30_000)
        view = pg.locator("#viewer")
        time.sleep(4.0)  # the first frames with software WebGL
        before = zone_pixels(view.screenshot())
        # a zone from a script (REST): the console draws it
        stack.take_lease("script")
        q = swing(arm, 0, 0.5)
        truck = box_at("truck", arm.fk(q)[:3, 3], 0.5)
        assert put_scene(stack, [truck]).status_code == 200
        assert stack.http.delete("/api/control", headers={LEASE: stack.lease}).status_code == 200
        deadline = time.monotonic() + 30
        drawn = before
        while time.monotonic() < deadline and drawn < before + 3000:
            time.sleep(1.0)
            drawn = zone_pixels(view.screenshot())
        assert drawn > before + 3000, (before, drawn)
        # the operator jogs into it: refused, and the console says why in words
        take_control(frame)
        frame.get_by_role("button", name="Joints").click()
        set_slider(frame, "q1 shoulder_yaw", float(np.degrees(q[0])))
        frame.get_by_text("Jog refused").first.wait_for(timeout=10_000)
        frame.get_by_text("would reach zone").first.wait_for(timeout=10_000)
        explained = frame.get_by_text("would reach zone").first.inner_text()
        assert "truck" in explained and "pick a target clear of" in explained
        assert abs(stack.dashboard.target_joints()[0] - arm.home[0]) < 1e-5  # not flown
        # the operator adds a box at the tool, then deletes it: both reach the stream's scene
        frame.get_by_role("button", name="Add a box at the tool").click()
        stack.wait(lambda: [z["name"] for z in stack.http.get("/api/scene").json()["zones"]]
                   == ["truck", "box1"], 10, "the new box in the stream's scene")
        scene = stack.http.get("/api/scene").json()
        q_now = stack.state()["setpoint"]["joints"]["position"]
        assert np.allclose(scene["zones"][1]["box"]["center"], arm.fk(q_now)[:3, 3],
                           atol=1e-6)
        frame.get_by_text("INSIDE THE MARGIN").first.wait_for(timeout=10_000)
        stack.wait(lambda: stack.console.zones._selected == "box1", 5, "box1 selected")
        moved = stack.console.zones.move_zone(
            next(iter(stack.console.operators._tab_of_client)), "box1",
            arm.fk(arm.home)[:3, 3] + np.array([0.0, 0.0, 0.8]))
        assert moved
        center = stack.http.get("/api/scene").json()["zones"][1]["box"]["center"]
        assert abs(center[2] - (arm.fk(arm.home)[2, 3] + 0.8)) < 1e-9
        frame.get_by_role("button", name="Delete the zone").click()
        stack.wait(lambda: [z["name"] for z in stack.http.get("/api/scene").json()["zones"]]
                   == ["truck"], 10, "box1 deleted")
        events = stack.http.get("/api/events", params={"kind": "scene"}).json()["events"]
        assert events[0]["source"].startswith("console tab") and events[0]["accepted"]
    finally:
        if ctx is not None:
            ctx.close()
        stack.close()


# -- hydroarm serve --scene -----------------------------------------------------------------------
def test_serve_takes_a_scene_file_and_a_margin(tmp_path):
    from conftest import TOKEN, free_port
    from test_cli_serve import spawn, stop, wait_online

    bad = tmp_path / "bad.toml"
    bad.write_text('[[zones]]\nname = "truck"\nbox = { center = [1, 0, 0.5], size = [1, -2, 1] }\n')
    proc = spawn("serve", "--no-console", "--scene", str(bad), "--port", str(free_port()),
                 "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "zones[0].box.size[1]: must be > 0" in out, out
    good = tmp_path / "site.toml"
    good.write_text('ground_z = -0.1\n\n[[zones]]\nname = "truck"\n'
                    'box = { center = [1.6, 0.0, 0.6], size = [1.2, 2.4, 1.2] }\n\n'
                    '[[zones]]\nname = "operator"\n'
                    'cylinder = { center = [0.0, -1.5, 0.9], radius = 0.4, height = 1.8 }\n')
    http = free_port()
    proc = spawn("serve", "--no-console", "--scene", str(good), "--envelope-margin", "0.08",
                 "--port", str(http), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    try:
        url = f"http://127.0.0.1:{http}"
        wait_online(url, 120)
        auth = {"Authorization": f"Bearer {TOKEN}"}
        scene = httpx_get(f"{url}/api/scene", auth)
        assert scene == {"ground_z": -0.1, "zones": [
            {"name": "truck", "box": {"center": [1.6, 0.0, 0.6], "size": [1.2, 2.4, 1.2]}},
            {"name": "operator", "cylinder": {"center": [0.0, -1.5, 0.9], "radius": 0.4,
                                             "height": 1.8}}]}
        clearance = httpx_get(f"{url}/api/state", auth)["clearance"]
        assert clearance["env_margin"] == 0.08 and clearance["zones"] == 2
        assert clearance["ground_z"] == -0.1
    finally:
        out = stop(proc)
    assert "envelope ready: 2 zones, margin 0.080 m" in out


def httpx_get(url: str, headers: dict) -> dict:
    import httpx

    r = httpx.get(url, headers=headers, timeout=10)
    assert r.status_code == 200, r.text
    return r.json()
