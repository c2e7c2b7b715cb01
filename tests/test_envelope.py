"""The safety envelope: collision geometry, scene, clearance kernel, speed law, path check.

Distances are checked against computations written here in plain numpy (dense points along
the capsule axes against the primitives' own formulas), against coal and python-fcl, and the
fitted capsules against the meshes' own vertices.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from pydantic import ValidationError

from hydroarm import load_robot
from hydroarm.envelope import Envelope, Scene, SceneError, full_speed, sample_segment
from hydroarm.envelope.fit import collision_toml, fit_collision, random_configurations
from hydroarm.envelope.kernel import BIG
from hydroarm.envelope.schema import SceneBody
from hydroarm.meshes import cylinder_meshes, link_meshes, posed_meshes
from hydroarm.model import ModelError, read_model

ARMS = ("hrm7", "hydm6")


@pytest.fixture(scope="module", params=ARMS)
def arm(request):
    return load_robot(request.param)


@pytest.fixture(scope="module")
def env(arm):
    return Envelope(arm)


def _scene(*zones, ground_z: float = 0.0) -> Scene:
    return Scene.from_dict({"ground_z": ground_z, "zones": list(zones)})


# -- independent references ------------------------------------------------------------------
def _axis_points(A: np.ndarray, E: np.ndarray, n: int = 4001) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return A + t * (E - A)


def _point_to_zone(p: np.ndarray, zone) -> np.ndarray:
    """Signed distance from points (n, 3) to a zone, written out per shape (no kernel code)."""
    c = np.asarray(zone.center)
    if zone.shape == "sphere":
        return np.linalg.norm(p - c, axis=1) - zone.radius
    if zone.shape == "box":
        q = np.abs(p - c) - 0.5 * np.asarray(zone.size)
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    rho = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - zone.radius
    dz = np.abs(p[:, 2] - c[2]) - 0.5 * zone.height
    outside = np.hypot(np.maximum(rho, 0), np.maximum(dz, 0))
    return outside + np.minimum(np.maximum(rho, dz), 0)


def _inside_capsules(points: np.ndarray, A: np.ndarray, E: np.ndarray, r: np.ndarray,
                     tol: float = 1e-9) -> np.ndarray:
    """Which points (n, 3) lie inside at least one capsule (A, E (k, 3), r (k,))."""
    d = E - A
    L2 = np.maximum((d * d).sum(axis=1), 1e-300)
    t = np.clip(((points[:, None] - A[None]) * d[None]).sum(axis=2) / L2, 0, 1)
    closest = A[None] + t[..., None] * d[None]
    dist = np.linalg.norm(points[:, None] - closest, axis=2)
    return np.any(dist <= r[None] + tol, axis=1)


# -- collision geometry -----------------------------------------------------------------------
def test_every_mesh_vertex_is_inside_its_bodys_capsules(arm, env):
    names = env.body_names
    qs = np.vstack([arm.home, random_configurations(arm, 6, seed=3)])
    n_links = arm.dof + 1
    cyl_names = [c["name"] for c in cylinder_meshes(arm)]
    for q in qs:
        A, E = env.capsules(q)
        meshes = posed_meshes(arm, q)
        for k, mesh in enumerate(meshes):
            v = np.asarray(mesh.vertices)
            if k == 0:  # the base: its fixed parts
                inside = np.zeros(len(v), dtype=bool)
                for part in env.spec.base:
                    inside |= _point_to_zone(v, part) <= 1e-9
                assert inside.all(), "base vertices outside its fixed parts"
                continue
            if k < n_links:
                body = k
            else:
                cyl = cyl_names[(k - n_links) // 2]
                body = names.index(f"{cyl}_{'barrel' if (k - n_links) % 2 == 0 else 'rod'}")
            caps = np.flatnonzero(env.capsule_body == body)
            inside = _inside_capsules(v, A[caps], E[caps], env.radius[caps])
            assert inside.all(), f"{names[body]}: {np.sum(~inside)} vertices outside"


def test_fit_is_conservative_on_surface_samples_too(arm, env):
    """Not only vertices: points sampled on the link surfaces are inside (pieces are convex)."""
    meshes = link_meshes(arm)
    rng = np.random.default_rng(0)
    q = arm.home
    A, E = env.capsules(q)
    F = arm.frames(q)
    for k in range(1, arm.dof + 1):
        tri = meshes[k].vertices[meshes[k].faces]
        w = rng.dirichlet(np.ones(3), size=len(tri))
        pts = np.einsum("fk,fkj->fj", w, tri)
        pts = pts @ F[k, :3, :3].T + F[k, :3, 3]
        caps = np.flatnonzero(env.capsule_body == k)
        assert _inside_capsules(pts, A[caps], E[caps], env.radius[caps]).all()


def test_model_tables_are_what_the_fit_prints(arm):
    """The [collision] tables in the model file are reproducible from the meshes."""
    printed = tomllib.loads(collision_toml(arm, fit_collision(arm, report=True)))["collision"]
    stored = tomllib.loads(arm.model.path.read_text())["collision"]
    assert printed == stored


def test_home_configurations_are_clear_of_the_default_ground(env, arm):
    c = env.clearance(arm.home)
    assert c.distance > 0
    assert not env.violates(arm.home)
    ground = env.distances(arm.home[None], influence=np.inf)[0, :env.n_capsules]
    assert ground[ground < BIG / 2].min() > 0.05  # every counted body at least the margin up


def test_tool_below_the_floor_is_detected():
    arm = load_robot("hrm7")
    env = Envelope(arm)
    qs = random_configurations(arm, 2000, seed=4)
    q = qs[np.argmax(arm.fk(qs)[:, 2, 3] < -0.1)]  # a joint target with the tool 10 cm under
    assert arm.fk(q)[2, 3] < -0.1
    c = env.clearance(q)
    assert c.distance < 0 and c.body_b == "ground"
    assert env.violates(q)
    hit = env.check_path(sample_segment(arm, arm.home, q, 0.02))
    assert hit is not None and hit.reason.startswith(f"collision: {hit.body_a} with ground")


def test_bad_collision_tables_name_the_field(tmp_path):
    text = read_model("hrm7").path.read_text()
    bad = text.replace("[[collision.link]]\nlink = 1", "[[collision.link]]\nlink = 99", 1)
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    with pytest.raises(ModelError, match=r"collision\.link\[0\]\.link"):
        read_model(path)
    bad = text.replace('actuator = "shoulder_cylinder"', 'actuator = "nope"', 1)
    path.write_text(bad)
    with pytest.raises(ModelError, match=r"collision\.cylinder\[0\]\.actuator"):
        read_model(path)
    bad = text.replace('["link_0_base", "link_1_shoulder_yaw"]', '["link_0_base", "x"]', 1)
    path.write_text(bad)
    with pytest.raises(ModelError, match=r"collision\.allowed_pairs\[0\]\[1\]"):
        read_model(path)


# -- scene ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("body", "field"), [
    ({"zones": [{"name": "a", "box": {"center": [0, 0, 0], "size": [1, 1, 1]}},
                {"name": "b", "sphere": {"center": [0, 0, 0], "radius": 1}},
                {"name": "c", "box": {"center": [0, 0, 0], "size": [1, -0.5, 1]}}]},
     "zones[2].box.size[1]"),
    ({"zones": [{"name": "a", "sphere": {"center": [0, 0, float("nan")], "radius": 1}}]},
     "zones[0].sphere.center[2]"),
    ({"zones": [{"name": "a", "cylinder": {"center": [0, 0, 0], "radius": 1,
                                           "height": float("inf")}}]},
     "zones[0].cylinder.height"),
    ({"zones": [{"name": "a", "cone": {"center": [0, 0, 0]}}]}, "zones[0].cone"),
    ({"zones": [{"name": "a", "sphere": {"center": [0, 0, 0], "radius": 0}}]},
     "zones[0].sphere.radius"),
    ({"zones": [{"name": "t", "sphere": {"center": [0, 0, 0], "radius": 1}},
                {"name": "t", "sphere": {"center": [1, 0, 0], "radius": 1}}]},
     "zones[1].name"),
    ({"ground_z": "low"}, "ground_z"),
    ({"zones": [{"name": "a"}]}, "zones[0]"),
])
def test_scene_errors_name_the_field(body, field):
    with pytest.raises(SceneError) as err:
        Scene.from_dict(body)
    assert err.value.field == field
    assert str(err.value).startswith(field + ":")


def test_rest_body_errors_name_the_field():
    with pytest.raises(ValidationError) as err:
        SceneBody.model_validate({"zones": [{"name": "c", "box": {"center": [0, 0, 0],
                                                                  "size": [1, -1, 1]}}]})
    assert err.value.errors()[0]["loc"] == ("zones", 0, "box", "size", 1)
    with pytest.raises(ValidationError) as err:
        SceneBody.model_validate({"zones": [{"name": "c", "cone": {}}]})
    assert err.value.errors()[0]["loc"] == ("zones", 0, "cone")
    body = {"ground_z": -0.1, "zones": [
        {"name": "truck", "box": {"center": [1.5, 0.0, 0.6], "size": [1.0, 2.0, 1.2]}},
        {"name": "post", "cylinder": {"center": [0.0, -1.0, 1.0], "radius": 0.1,
                                      "height": 2.0}}]}
    scene = SceneBody.model_validate(body).to_scene()
    assert scene == Scene.from_dict(body)
    assert SceneBody.from_scene(scene).model_dump(exclude_none=True) == body


def test_scene_file_round_trip(tmp_path):
    scene = _scene({"name": "truck", "box": {"center": [1.5, 0, 0.6], "size": [1, 2, 1.2]}},
                   {"name": "lamp \"L\"", "sphere": {"center": [0, 1, 2], "radius": 0.2}},
                   {"name": "post", "cylinder": {"center": [0, -1, 1], "radius": 0.1,
                                                 "height": 2}}, ground_z=-0.05)
    path = tmp_path / "site.toml"
    path.write_text(scene.to_toml())
    assert Scene.from_toml(path) == scene
    path.write_text("zones = 3")
    with pytest.raises(SceneError, match=r"^zones: must be a list"):
        Scene.from_toml(path)


# -- the kernel against independent computations -----------------------------------------------
def _zones_near(env, arm, rng, n=9):
    """Zones of every shape placed near the arm's capsules at some configurations."""
    qs = random_configurations(arm, 50, seed=11)
    A, E = env.capsules(qs)
    pts = np.concatenate([A, E], axis=1).reshape(-1, 3)
    zones = []
    for i in range(n):
        c = (pts[rng.integers(len(pts))] + rng.normal(0, 0.15, 3)).tolist()
        kind = ("box", "sphere", "cylinder")[i % 3]
        if kind == "box":
            zones.append({"name": f"z{i}", "box": {"center": c,
                                                   "size": rng.uniform(0.1, 0.6, 3).tolist()}})
        elif kind == "sphere":
            zones.append({"name": f"z{i}", "sphere": {"center": c,
                                                      "radius": float(rng.uniform(0.05, 0.3))}})
        else:
            zones.append({"name": f"z{i}", "cylinder": {
                "center": c, "radius": float(rng.uniform(0.05, 0.3)),
                "height": float(rng.uniform(0.1, 1.0))}})
    return _scene(*zones, ground_z=0.1), qs


def test_zone_and_ground_distances_match_dense_sampling(env, arm):
    """Every capsule-zone and capsule-ground distance against dense axis points (4001 per
    capsule, so the reference is within L/8000 of exact): boxes and spheres exactly,
    vertical cylinders as a lower bound within 7.6 % of the axis distance."""
    scene, qs = _zones_near(env, arm, np.random.default_rng(5))
    e = env.with_scene(scene)
    C, S = e.n_capsules, len(e._self_i)
    checked = {"box": 0, "sphere": 0, "cylinder": 0, "ground": 0}
    for q in qs[:12]:
        d = e.distances(q[None], influence=np.inf)[0]
        A, E = e.capsules(q)
        for c in range(C):
            pts = _axis_points(A[c], E[c])
            r = e.radius[c]
            tol = np.linalg.norm(E[c] - A[c]) / 8000 + 1e-9
            if d[c] < BIG / 2:  # ground
                ref = pts[:, 2].min() - scene.ground_z - r
                assert abs(d[c] - ref) < 1e-9
                checked["ground"] += 1
            for k, zone in enumerate(scene.zones):
                z = e.zone_names.index(zone.label)
                got = d[C + S + c * len(e.zone_names) + z]
                axis = _point_to_zone(pts, zone).min()
                if zone.shape == "cylinder":
                    assert got <= axis - r + 1e-9, (zone, got, axis - r)
                    if axis > 0:
                        assert got + r >= math.cos(math.radians(22.5)) * axis - tol
                    else:  # inside: the bound is exact
                        assert abs(got - (axis - r)) <= tol
                else:
                    assert axis - r - tol <= got <= axis - r + 1e-9, (zone, got, axis - r)
                checked[zone.shape] += 1
                del k
    assert min(checked.values()) > 50, checked


def test_clearance_is_the_least_pair_even_when_penetrating(env, arm):
    """``clearance`` prunes by bounds; it must return the least of all pairs computed
    exactly, in scenes where the arm is clear and where it is inside zones."""
    scene, qs = _zones_near(env, arm, np.random.default_rng(31), n=12)
    e = env.with_scene(scene)
    penetrating = 0
    for q in qs[:20]:
        every = e.distances(q[None], influence=np.inf)[0]
        c = e.clearance(q)
        assert c.distance == pytest.approx(every.min(), abs=1e-12)
        assert every[c.pair] == pytest.approx(c.distance, abs=1e-12)
        least, _ = e.clearances(q[None])
        assert least[0] == pytest.approx(every.min(), abs=1e-12)
        penetrating += c.distance < 0
    assert penetrating >= 3


def test_self_distances_match_dense_sampling(env, arm):
    qs = random_configurations(arm, 3, seed=2)
    for q in qs:
        d = env.distances(q[None], influence=np.inf)[0]
        A, E = env.capsules(q)
        C = env.n_capsules
        for k, (i, j) in enumerate(zip(env._self_i, env._self_j, strict=True)):
            pi, pj = _axis_points(A[i], E[i], 301), _axis_points(A[j], E[j], 301)
            ref = np.linalg.norm(pi[:, None] - pj[None], axis=2).min()
            ref -= env.radius[i] + env.radius[j]
            tol = (np.linalg.norm(E[i] - A[i]) + np.linalg.norm(E[j] - A[j])) / 600 + 1e-9
            assert ref - tol <= d[C + k] <= ref + 1e-9


@pytest.mark.parametrize("library", ["coal", "fcl"])
def test_collision_libraries_agree_with_numpy(env, arm, library):
    pytest.importorskip("coal" if library == "coal" else "fcl")
    from hydroarm.envelope.reference import LibraryClearance

    scene, qs = _zones_near(env, arm, np.random.default_rng(9))
    e = env.with_scene(scene)
    lib = LibraryClearance(e, library)
    C, S, Z = e.n_capsules, len(e._self_i), len(e.zone_names)
    is_cyl = np.zeros(len(e.pair_names), dtype=bool)
    for c in range(C):
        is_cyl[C + S + c * Z + e._n_box:C + S + (c + 1) * Z] = True
    tol = 1e-6 if library == "coal" else 2e-3  # python-fcl's GJK stops earlier
    for q in qs[:6]:
        ours = e.distances(q[None], influence=np.inf)[0]
        theirs = lib.pair_distances(q)
        counted = ours < BIG / 2
        assert np.array_equal(counted, theirs < BIG / 2)
        plain = counted & ~is_cyl & (theirs > 1e-3)  # both libraries agree on separated pairs
        assert np.abs(ours[plain] - theirs[plain]).max() < tol
        cyl = counted & is_cyl & (theirs > 1e-3)
        assert np.all(ours[cyl] <= theirs[cyl] + tol)
        clear, theirs_clear = e.clearance(q).distance, lib.clearance(q)
        if clear > 1e-3:  # separated: numpy's least pair is the library's (or lower, cylinders)
            assert theirs_clear >= clear - tol
        else:  # in contact: both say so (depths are defined differently when penetrating)
            assert theirs_clear < 1e-3


# -- paths ------------------------------------------------------------------------------------
def _box_in_the_way(env, arm):
    """Two clear configurations and a box that the straight move between them crosses."""
    q0 = arm.home.copy()
    q1 = q0.copy()
    q1[0] = arm.joint_limits[0, 0] * 0.8 if arm.joint_limits[0, 0] < -0.5 else -0.6
    path = sample_segment(arm, q0, q1, 0.01)
    mid = path[len(path) // 2]
    tool = arm.fk(mid)[:3, 3]
    box = {"name": "truck", "box": {"center": tool.tolist(), "size": [0.25, 0.25, 0.25]}}
    return q0, q1, env.with_scene(_scene(box))


def test_a_path_through_a_zone_is_refused_though_both_ends_are_clear(env, arm):
    q0, q1, e = _box_in_the_way(env, arm)
    assert not e.violates(q0) and not e.violates(q1)
    hit = e.check_path(sample_segment(arm, q0, q1, 0.02))
    assert hit is not None
    assert hit.body_b == "zone 'truck'"
    assert hit.reason.startswith(f"collision: {hit.body_a} with zone 'truck'")
    assert not e.is_allowed_motion(q0, q1)
    # Only the two clear ends as samples: the rule between samples still sees the box.
    ends = np.stack([q0, q1])
    assert e.check_path(ends, swept=False) is None
    assert e.check_path(ends) is not None


def test_backing_out_of_a_violated_scene_is_allowed(env, arm):
    q0 = arm.home
    tool = arm.fk(q0)[:3, 3]
    e = env.with_scene(_scene({"name": "crate", "sphere": {"center": tool.tolist(),
                                                           "radius": 0.1}}))
    assert e.violates(q0)
    a = e.assess(q0, np.zeros(arm.dof))
    assert a.violated and a.body_b == "zone 'crate'"
    # Every joint direction. Speed: full speed while every pair inside its margin moves out,
    # zero as soon as one moves in. Path: refused exactly when a pair inside its margin gets
    # deeper than it starts, or a clear pair enters its margin, at some sample.
    m = e.pair_margins()
    d0 = e.distances(q0[None], influence=1.0)[0]
    inside = d0 < m
    outcomes = {"out": 0, "in": 0, "path ok": 0, "path refused": 0}
    for j in range(arm.dof):
        for sign in (1.0, -1.0):
            q1 = q0.copy()
            q1[j] += sign * 0.05
            if not arm.within_limits(q1):
                continue
            qd = np.zeros(arm.dof)
            qd[j] = sign * arm.max_velocity[j]
            d_eps = e.distances((q0 + 1e-5 * qd / arm.max_velocity[j])[None], influence=1.0)[0]
            scale = e.speed_scale(q0, qd)
            if np.all(d_eps[inside] > d0[inside]):
                outcomes["out"] += 1
                assert scale > 0.0
            elif np.any(d_eps[inside] < d0[inside] - 1e-9):
                outcomes["in"] += 1
                assert scale == 0.0
            path = sample_segment(arm, q0, q1, 0.005)
            D = e.distances(path, influence=1.0)
            keeps = (np.all(D[:, inside] >= d0[inside] - 1e-6)
                     and np.all(D[:, ~inside] >= m[~inside] - 1e-6))
            assert (e.check_path(path, swept=False) is None) == keeps
            outcomes["path ok" if keeps else "path refused"] += 1
    assert all(outcomes.values()), outcomes


# -- the speed law ------------------------------------------------------------------------------
def test_speed_scale_slows_toward_a_zone_and_never_away(env, arm):
    """Driving joint 0 toward a wall: the scale falls as the gap closes, reaching 0 at the
    margin; driving away it stays 1 the whole way."""
    q0 = arm.home
    q1 = q0.copy()
    q1[0] = 0.95 * arm.joint_limits[0, 0]  # a long swing of the first joint
    path = sample_segment(arm, q0, q1, 0.005)
    tool = arm.fk(path[int(0.8 * len(path))])[:3, 3]
    e = env.with_scene(_scene({"name": "wall", "sphere": {"center": tool.tolist(),
                                                          "radius": 0.2}}))
    toward = np.zeros(arm.dof)
    toward[0] = -arm.max_velocity[0]
    scales, gaps = [], []
    for q in path[: int(0.8 * len(path))]:
        a = e.assess(q, toward)
        scales.append(a.scale)
        gaps.append(a.distance - a.margin)
        if a.scale < 1.0:
            assert a.body_b == "zone 'wall'" and a.closing_speed > 0
    scales, gaps = np.array(scales), np.array(gaps)
    assert scales[0] == 1.0 and scales.min() == 0.0
    slowing = np.flatnonzero(scales < 1.0)
    assert np.all(np.diff(scales[slowing[0]:]) <= 1e-9), "slows monotonically approaching"
    assert np.all(gaps[scales == 0.0] <= 1e-6), "stops only at the margin"
    away = -toward  # outside the margin, moving away is never slowed
    for q, gap in zip(path, gaps, strict=False):
        if gap > 0:
            assert e.speed_scale(q, away) == 1.0


def test_speed_law_matches_its_formula(env, arm):
    """The scale is (d - m) / (tau v) for the binding pair, v its closing speed."""
    q0, q1, _ = _box_in_the_way(env, arm)
    path = sample_segment(arm, q0, q1, 0.005)
    tool = arm.fk(path[len(path) // 2])[:3, 3]
    e = env.with_scene(_scene({"name": "wall", "sphere": {"center": tool.tolist(),
                                                          "radius": 0.2}}))
    qd = full_speed(path[1] - path[0], arm.max_velocity)
    for q in path[: len(path) // 2: 5]:
        a = e.assess(q, qd)
        if 0.0 < a.scale < 1.0:
            assert a.closing_speed > 0
            expected = (a.distance - a.margin) / (e.time_constant * a.closing_speed)
            assert a.scale == pytest.approx(expected, rel=1e-9)


def test_at_rest_nothing_is_slowed(env, arm):
    a = env.assess(arm.home, np.zeros(arm.dof))
    assert a.scale == 1.0 and not a.violated


def test_with_payload_grows_the_tool_envelope(env, arm):
    big = env.with_payload(0.4)
    q = arm.home
    tool = arm.fk(q)[:3, 3]
    z = {"name": "bin", "sphere": {"center": (tool + np.array([0.0, 0.0, 0.5])).tolist(),
                                   "radius": 0.1}}
    small_e, big_e = env.with_scene(_scene(z)), big.with_scene(_scene(z))
    k = small_e.pair_names.index(("payload", "zone 'bin'"))
    d_small = small_e.distances(q[None], influence=np.inf)[0, k]
    d_big = big_e.distances(q[None], influence=np.inf)[0, k]
    assert d_small - d_big == pytest.approx(0.4 - env.spec.payload.radius, abs=1e-9)
    with pytest.raises(ValueError):
        env.with_payload(-1.0)


def test_per_tick_branch_and_bound_equals_brute_force(env, arm):
    """``assess`` prunes zone pairs by bounds; its scale must never exceed the law evaluated on
    every pair the per-tick check keeps, computed exactly at both finite-difference points,
    and equals it unless its round limit made it fall back to a bound."""
    from hydroarm.envelope import closing_scale
    from hydroarm.envelope.kernel import FD_STEP

    scene, qs = _zones_near(env, arm, np.random.default_rng(21), n=10)
    e = env.with_scene(scene)
    C, S = e.n_capsules, len(e._self_i)
    keep = np.ones(len(e.pair_names), dtype=bool)
    keep[C:C + S] = False
    keep[C + e._tick_self] = True
    keep[C + S:] = (e._zone_tick_big == 0).reshape(-1)
    m, tau = e.pair_margins(), e.time_constant
    rng = np.random.default_rng(22)
    slowed = equal = 0
    for q in qs[:25]:
        v = full_speed(rng.normal(size=arm.dof), arm.max_velocity)
        h = FD_STEP / np.max(np.abs(v))
        D = e.distances(np.stack([q, q + h * v]), influence=np.inf)
        brute = closing_scale(D[0], (D[1] - D[0]) / h, m, tau)[keep].min()
        scale = e.assess(q, v).scale
        assert scale <= brute + 1e-9
        equal += abs(scale - brute) <= 1e-9
        slowed += brute < 1.0
    assert slowed >= 5  # the scene is close enough for the law to bind
    assert equal >= 22


def test_environment_only_assessment_leaves_out_the_arms_own_pairs(env, arm):
    """``self_pairs=False`` is the same law over ground and scene zones only."""
    scene, qs = _zones_near(env, arm, np.random.default_rng(41), n=10)
    e = env.with_scene(scene)
    rng = np.random.default_rng(42)
    for q in qs[:10]:
        v = full_speed(rng.normal(size=arm.dof), arm.max_velocity)
        full, env_only = e.assess(q, v), e.assess(q, v, self_pairs=False)
        assert env_only.scale >= full.scale - 1e-12
        assert env_only.body_b == "ground" or env_only.body_b.startswith("zone ")
        if full.body_b == "ground" or full.body_b.startswith("zone "):
            assert env_only.scale == pytest.approx(full.scale, abs=1e-12)


# -- the compiled kernels against the numpy ones ----------------------------------------------
def test_compiled_per_tick_check_equals_the_law_on_every_pair(env, arm):
    """The compiled ``assess`` computes every zone pair that may bind exactly: its scale is the
    law evaluated on every pair the per-tick check keeps (brute force, numpy), never above the
    numpy kernel's, and it names the same kind of pair."""
    from hydroarm.envelope import closing_scale
    from hydroarm.envelope.kernel import FD_STEP

    assert env.compiled
    scene, qs = _zones_near(env, arm, np.random.default_rng(61), n=10)
    e = env.with_scene(scene)
    e_np = e.with_compiled(False)
    C, S = e.n_capsules, len(e._self_i)
    keep = np.ones(len(e.pair_names), dtype=bool)
    keep[C:C + S] = False
    keep[C + e._tick_self] = True
    keep[C + S:] = (e._zone_tick_big == 0).reshape(-1)
    m, tau = e.pair_margins(), e.time_constant
    rng = np.random.default_rng(62)
    slowed = 0
    for q in qs[:40]:
        v = full_speed(rng.normal(size=arm.dof), arm.max_velocity)
        h = FD_STEP / np.max(np.abs(v))
        D = e_np.distances(np.stack([q, q + h * v]), influence=np.inf)
        law = closing_scale(D[0], (D[1] - D[0]) / h, m, tau)
        brute = law[keep].min()
        a, b = e.assess(q, v), e_np.assess(q, v)
        assert a.scale == pytest.approx(brute, abs=1e-9)
        assert a.scale >= b.scale - 1e-9
        assert a.violated == bool(np.any((D[0] - m)[keep] < 0))
        if a.scale < 1.0:  # a body may have several capsules: one of its pairs binds
            rows = [k for k, p in enumerate(e.pair_names) if p == (a.body_a, a.body_b)]
            assert np.min(np.abs(law[rows] - a.scale)) < 1e-9
        slowed += brute < 1.0
    assert slowed >= 5


def test_compiled_distances_and_paths_equal_numpy(env, arm):
    scene, qs = _zones_near(env, arm, np.random.default_rng(71), n=10)
    e = env.with_scene(scene)
    e_np = e.with_compiled(False)
    D, D_np = e.distances(qs, influence=np.inf), e_np.distances(qs, influence=np.inf)
    counted = D_np < 0.5 * BIG
    assert np.array_equal(counted, D < 0.5 * BIG)
    assert np.abs(D - D_np)[counted].max() < 1e-12
    for q in qs[:20]:
        a, b = e.clearance(q), e_np.clearance(q)
        assert a.distance == pytest.approx(b.distance, abs=1e-12) and a.pair == b.pair
        assert e.violates(q) == e_np.violates(q)
    same = 0
    for i in range(20):
        path = sample_segment(arm, qs[i], qs[i + 1], 0.02)
        a, b = e.check_path(path), e_np.check_path(path)
        assert (a is None) == (b is None)
        if a is not None:
            assert a.index == b.index and a.already_violated == b.already_violated
            same += (a.body_a, a.body_b) == (b.body_a, b.body_b)  # ties may name another
        else:
            same += 1
    assert same >= 18
