"""Arm meshes: valid geometry, cylinders whose pins are exactly the actuator lengths, rods that
slide out with the stroke, the RPY wrist's points, and meshes that follow the arm."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import random_configs
from hydroarm import load_robot, meshes
from hydroarm.actuation import LinkageCylinder


def check_mesh(m: trimesh.Trimesh) -> None:
    assert isinstance(m, trimesh.Trimesh)
    assert len(m.faces) > 0 and len(m.vertices) > 0
    assert np.all(np.isfinite(m.vertices))
    assert m.is_watertight
    assert m.visual.face_colors.shape == (len(m.faces), 4)


def test_link_meshes_are_valid(arm):
    links = meshes.link_meshes(arm)
    assert len(links) == arm.dof + 1
    for m in links:
        check_mesh(m)
        assert len(m.faces) < 2000  # low poly
        assert np.ptp(m.vertices, axis=0).max() < 2.0


def test_cylinder_meshes_are_valid(arm):
    cyl = meshes.cylinder_meshes(arm)
    poses = meshes.cylinder_poses(arm, arm.home)
    assert [c["name"] for c in cyl] == [p["name"] for p in poses]
    for c, p in zip(cyl, poses, strict=True):
        check_mesh(c["barrel"])
        check_mesh(c["rod"])
        # Barrel from the base pin forward, rod back from the rod pin, along local z.
        assert c["barrel"].bounds[1, 2] == pytest.approx(p["barrel_length"])
        assert c["rod"].bounds[0, 2] < -p["rod_exposure"]


def test_every_cylinder_actuator_has_a_pose(arm):
    poses = meshes.cylinder_poses(arm, arm.home)
    expected = [i for i, k in enumerate(arm.actuator_kinds)
                if k in ("linkage_cylinder", "rpy_wrist")]
    assert [p["actuator_index"] for p in poses] == expected
    for p in poses:
        assert p["name"] == arm.actuator_names[p["actuator_index"]]
        assert p["kind"] == arm.actuator_kinds[p["actuator_index"]]
        assert p["joint"] == arm.actuator_joints[p["actuator_index"]]


def test_pin_distance_is_the_actuator_length(arm):
    linkages = {a.name: a for a in arm.model.actuators if isinstance(a, LinkageCylinder)}
    for q in random_configs(arm, 300, seed=40):
        x = arm.actuators(q)
        for p in meshes.cylinder_poses(arm, q):
            L = np.linalg.norm(p["rod_pin"] - p["base_pin"])
            assert abs(L - p["retracted_length"] - x[p["actuator_index"]]) < 1e-9
            assert abs(p["stroke"] - x[p["actuator_index"]]) < 1e-9
            assert abs(p["length"] - L) < 1e-12
            if p["name"] in linkages:
                cyl = linkages[p["name"]]
                assert abs(L - cyl.length(q[cyl.joint])) < 1e-9


def test_pins_are_fixed_in_their_bodies(arm):
    """Each pin keeps its place in its body's frame, whatever the configuration."""
    local = None
    for q in random_configs(arm, 50, seed=41):
        F = arm.frames(q)
        now = []
        for p in meshes.cylinder_poses(arm, q):
            for body, pin in ((p["base_body"], p["base_pin"]), (p["rod_body"], p["rod_pin"])):
                inv = np.linalg.inv(F[body])
                now.append(inv[:3, :3] @ pin + inv[:3, 3])
        if local is None:
            local = now
        assert np.allclose(now, local, atol=1e-12)


def test_transforms_hang_barrel_and_rod_on_the_pins(arm):
    for q in random_configs(arm, 50, seed=42):
        for p in meshes.cylinder_poses(arm, q):
            Tb, Tr = p["barrel_transform"], p["rod_transform"]
            for T in (Tb, Tr):
                assert T.shape == (4, 4)
                assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
                assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
            axis = (p["rod_pin"] - p["base_pin"]) / p["length"]
            assert np.allclose(Tb[:3, 3], p["base_pin"]) and np.allclose(Tr[:3, 3], p["rod_pin"])
            assert np.allclose(Tb[:3, 2], axis) and np.allclose(Tr[:3, :3], Tb[:3, :3])
            assert np.isclose(p["rod_exposure"], p["length"] - p["barrel_length"])


def sweep(arm, p, n=60):
    """Configurations moving only the joint(s) of cylinder p across its stroke."""
    q0 = arm.home.copy()
    w = arm.wrist()
    if p["kind"] == "linkage_cylinder":
        lo, hi = arm.joint_limits[p["joint"]]
        Q = np.tile(q0, (n, 1))
        Q[:, p["joint"]] = np.linspace(lo, hi, n)
        return Q
    Q = np.tile(q0, (n, 1))
    if p["joint"] == w.pitch_joint:
        lo, hi = w.pitch_range()
        Q[:, w.pitch_joint] = np.linspace(lo, hi, n)
    else:
        lo, hi = w.yaw_range(q0[w.pitch_joint])
        Q[:, w.yaw_joint] = np.linspace(lo, hi, n)
    return Q[arm.within_limits(Q)]


def test_rod_slides_out_with_the_stroke(arm):
    cyl = {c["name"]: c for c in meshes.cylinder_meshes(arm)}
    for p0 in meshes.cylinder_poses(arm, arm.home):
        rod_length = -cyl[p0["name"]]["rod"].bounds[0, 2]
        rows = []
        for q in sweep(arm, p0):
            p = next(c for c in meshes.cylinder_poses(arm, q) if c["name"] == p0["name"])
            rows.append((p["stroke"], p["rod_exposure"], p["length"] - rod_length))
        stroke, exposure, rod_back = np.array(sorted(rows)).T
        assert stroke[-1] - stroke[0] > 0.5 * p0["stroke_max"]  # the sweep covers the stroke
        assert np.all(np.diff(exposure) > 0)  # more stroke, more rod showing
        assert np.allclose(exposure - stroke, exposure[0] - stroke[0])
        assert exposure.min() > 0
        # The rod's back end stays inside the barrel over the whole stroke.
        assert np.all(rod_back > 0) and np.all(rod_back < p0["barrel_length"])


def test_hrm7_wrist_pins_are_the_mechanism_points(hrm7):
    w = hrm7.wrist()
    for q in random_configs(hrm7, 200, seed=43):
        F = hrm7.frames(q)
        th, ps = q[4], q[5]
        W = F[4]  # frame {O-XYZ}: DH frame 4, whose origin is the wrist centre
        assert np.allclose(W[:3, 3], F[5][:3, 3]) and np.allclose(W[:3, 3], F[7][:3, 3])
        A = np.array([w.x_A, w.y_A, w.z_A])
        B = np.array([w.b * np.sin(th), -w.b * np.cos(th), w.z_B])
        C = np.array([w.x_C, 0.0, w.z_C])
        D = w.d * np.array([np.sin(ps) * np.cos(th), np.sin(ps) * np.sin(th), np.cos(ps)])
        pts = {k: W[:3, :3] @ v + W[:3, 3] for k, v in zip("ABCD", (A, B, C, D), strict=True)}
        for k, v in meshes.wrist_points(hrm7, q).items():
            assert np.allclose(v, pts[k], atol=1e-12)
        pitch, yaw = meshes.cylinder_poses(hrm7, q)[2:]
        assert pitch["name"] == w.names[0] and yaw["name"] == w.names[1]
        assert np.allclose(pitch["base_pin"], pts["A"], atol=1e-12)
        assert np.allclose(pitch["rod_pin"], pts["B"], atol=1e-12)
        assert np.allclose(yaw["base_pin"], pts["C"], atol=1e-12)
        assert np.allclose(yaw["rod_pin"], pts["D"], atol=1e-12)
        # A, C on the forearm (body 4), B on the pitch body (5), D on the yaw body (6).
        assert (pitch["base_body"], pitch["rod_body"], yaw["base_body"], yaw["rod_body"]) == (
            4, 5, 4, 6)
        # D lies on the wrist plate: perpendicular to the roll axis, d from the centre.
        d = pts["D"] - W[:3, 3]
        assert abs(np.dot(d, F[6][:3, 2])) < 1e-12 and np.isclose(np.linalg.norm(d), w.d)


def test_hydm6_has_no_wrist_points(hydm6):
    with pytest.raises(ValueError):
        meshes.wrist_points(hydm6, hydm6.home)


def test_meshes_follow_the_arm(arm):
    links = meshes.link_meshes(arm)
    for q in np.vstack([arm.home, random_configs(arm, 20, seed=44)]):
        F = arm.frames(q)
        placed = [m.copy().apply_transform(F[k]) for k, m in enumerate(links)]
        for k, m in enumerate(placed):  # every body is drawn around its frame's origin
            lo, hi = m.bounds
            assert np.all(F[k][:3, 3] >= lo - 0.01) and np.all(F[k][:3, 3] <= hi + 0.01)
        lo, hi = placed[-1].bounds
        tool = arm.fk(q)[:3, 3]
        assert np.all(tool >= lo - 0.02) and np.all(tool <= hi + 0.02)
        # Cylinder pins sit on their bodies' meshes (the lugs end on them).
        for p in meshes.cylinder_poses(arm, q):
            for body, pin in ((p["base_body"], p["base_pin"]), (p["rod_body"], p["rod_pin"])):
                assert np.linalg.norm(placed[body].vertices - pin, axis=1).min() < 0.06


def test_posed_meshes(arm):
    out = meshes.posed_meshes(arm, arm.home)
    assert len(out) == arm.dof + 1 + 2 * len(meshes.cylinder_poses(arm, arm.home))
    for m in out:
        assert np.all(np.isfinite(m.vertices))


def test_write_meshes(tmp_path):
    written = meshes.write_meshes(tmp_path)
    assert (tmp_path / "README.md").read_text().count("python -m hydroarm.meshes") == 1
    glbs = [p for p in written if p.suffix == ".glb"]
    assert {p.parent.name for p in glbs} == {"hrm7", "hydm6"}
    assert sum(p.stat().st_size for p in written) < 2_000_000
    link = trimesh.load(tmp_path / "hrm7" / "link_4_elbow_pitch.glb", force="mesh")
    assert len(link.faces) == len(meshes.link_meshes(load_robot("hrm7"))[4].faces)
