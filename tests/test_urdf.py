"""URDF export, checked with a URDF library we do not write (yourdfpy) against hydroarm's own FK."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import trimesh
import yourdfpy

from conftest import random_configs
from hydroarm import load_robot
from hydroarm.meshes import link_meshes
from hydroarm.urdf import link_name, matrix_from_rpy, rpy_from_matrix, urdf_xml, write_urdf


@pytest.fixture(scope="module", params=["hydm6", "hrm7"])
def exported(request, tmp_path_factory):
    arm = load_robot(request.param)
    path = write_urdf(arm, tmp_path_factory.mktemp(arm.id))
    return arm, path, yourdfpy.URDF.load(str(path), load_meshes=True)


def test_tool0_matches_fk_over_1000_configurations(exported):
    arm, _, robot = exported
    Q = random_configs(arm, 1000, seed=3)
    expected = arm.fk(Q)
    worst = 0.0
    for q, T in zip(Q, expected, strict=True):
        robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        worst = max(worst, float(np.abs(robot.get_transform("tool0", "base_link") - T).max()))
    assert worst < 1e-9, worst


def test_continuous_joints_wrap_like_the_model(exported):
    """Continuous joints have no limits in URDF; FK beyond +-pi still agrees."""
    arm, _, robot = exported
    q = arm.home.copy()
    q[arm.continuous] += 5.0
    robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    assert np.allclose(robot.get_transform("tool0", "base_link"), arm.fk(q), atol=1e-9)


def test_joint_names_types_and_limits_match_the_model(exported):
    arm, _, robot = exported
    assert robot.actuated_joint_names == list(arm.joint_names)
    for j, name in enumerate(arm.joint_names):
        joint = robot.joint_map[name]
        assert joint.parent == link_name(arm, j) and joint.child == link_name(arm, j + 1)
        assert joint.type == ("continuous" if arm.continuous[j] else "revolute")
        assert joint.limit.velocity == pytest.approx(arm.max_velocity[j], abs=0)
        assert joint.limit.effort > 0
        if not arm.continuous[j]:
            assert joint.limit.lower == arm.joint_limits[j, 0]
            assert joint.limit.upper == arm.joint_limits[j, 1]
    assert robot.joint_map["tool0_fixed"].type == "fixed"
    assert robot.base_link == "base_link"


def test_hydm6_wrist_roll_is_continuous():
    arm = load_robot("hydm6")
    root = ET.fromstring(urdf_xml(arm))
    types = {j.get("name"): j.get("type") for j in root.iter("joint")}
    assert types["wrist_roll"] == "continuous"
    assert sum(t == "continuous" for t in types.values()) == int(arm.continuous.sum()) == 1


def test_the_file_says_what_it_leaves_out(exported):
    arm, path, _ = exported
    text = path.read_text()
    assert "CLOSED CHAINS ARE NOT IN THIS FILE" in text
    for name in arm.actuator_names:
        if "cylinder" in name:
            assert name in text
    assert "PLACEHOLDERS" in text
    assert text.count("placeholder: no mass data") == arm.dof + 1  # one per link with a body


def test_referenced_meshes_exist_and_sit_where_the_console_draws_them(exported):
    arm, path, robot = exported
    assert robot.validate_filenames()
    q = random_configs(arm, 1, seed=5)[0]
    robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    F = arm.frames(q)
    for k, console_mesh in enumerate(link_meshes(arm)):
        link = robot.link_map[link_name(arm, k)]
        parts = []
        for vis in link.visuals:
            file = path.parent / vis.geometry.mesh.filename
            assert file.is_file() and file.suffix == ".stl"
            parts.append(trimesh.load(file, file_type="stl", force="mesh"))
        T = robot.get_transform(link_name(arm, k), "base_link")
        ours = trimesh.util.concatenate(parts).apply_transform(T)
        theirs = console_mesh.copy().apply_transform(F[k])
        # Same faces (STL stores float32), same place.
        assert len(ours.faces) == len(theirs.faces)
        assert np.allclose(ours.bounds, theirs.bounds, atol=1e-5)
        assert ours.area == pytest.approx(theirs.area, rel=1e-5)


def _inside(points: np.ndarray, col) -> np.ndarray:
    T = col.origin if col.origin is not None else np.eye(4)
    local = (points - T[:3, 3]) @ T[:3, :3]
    g = col.geometry
    if g.box is not None:
        return np.all(np.abs(local) <= np.asarray(g.box.size) / 2 + 1e-6, axis=1)
    c = g.cylinder
    return ((np.hypot(local[:, 0], local[:, 1]) <= c.radius + 1e-6)
            & (np.abs(local[:, 2]) <= c.length / 2 + 1e-6))


def test_collision_shapes_cover_each_link(exported):
    """Every vertex of a link's visual mesh lies in one of its boxes or cylinders."""
    arm, path, robot = exported
    kinds = set()
    for k in range(arm.dof + 1):
        link = robot.link_map[link_name(arm, k)]
        assert link.collisions, link.name
        pts = np.vstack([trimesh.load(path.parent / v.geometry.mesh.filename, file_type="stl",
                                      force="mesh").vertices for v in link.visuals])
        covered = np.zeros(len(pts), bool)
        for col in link.collisions:
            covered |= _inside(pts, col)
            kinds.add("box" if col.geometry.box is not None else "cylinder")
        assert covered.all(), (link.name, pts[~covered][:3])
    assert kinds == {"box", "cylinder"}


def test_rpy_round_trips_including_gimbal_lock():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (2000, 3))
    angles[:200, 1] = np.pi / 2
    angles[200:400, 1] = -np.pi / 2
    for r, p, y in angles:
        R = matrix_from_rpy(r, p, y)
        assert np.abs(matrix_from_rpy(*rpy_from_matrix(R)) - R).max() < 1e-12
    # yourdfpy's reading of rpy agrees with ours
    T = yourdfpy.URDF._parse_origin(ET.fromstring('<origin xyz="0 0 0" rpy="0.3 -1.2 2.5"/>'))
    assert np.allclose(T, matrix_from_rpy(0.3, -1.2, 2.5), atol=1e-15)


def test_any_model_file(tmp_path):
    """A model file outside the package: its URDF follows its own DH rows and tool."""
    src = load_robot("hydm6").model.path.read_text()
    src = src.replace('id = "hydm6"', 'id = "custom6"').replace(
        "translation = [0.0, 0.0, 0.0]", "translation = [0.01, -0.02, 0.15]")
    model = tmp_path / "custom6.toml"
    model.write_text(src)
    arm = load_robot(model)
    path = write_urdf(arm, tmp_path / "out", mesh_uri_prefix="package://custom6_description/m/")
    assert path.name == "custom6.urdf"
    text = path.read_text()
    assert "package://custom6_description/m/custom6/link_0_base_" in text
    prefix = "package://custom6_description/m/"
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, filename_handler=lambda f: str(
        path.parent / "meshes" / f.removeprefix(prefix)))
    assert robot.validate_filenames()
    for q in random_configs(arm, 50, seed=9):
        robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        assert np.abs(robot.get_transform("tool0", "base_link") - arm.fk(q)).max() < 1e-9


def test_cli_writes_the_files(tmp_path):
    out = tmp_path / "desc"
    run = subprocess.run([sys.executable, "-m", "hydroarm.cli", "urdf", "--robot", "hrm7",
                          "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    path = out / "hrm7.urdf"
    assert run.stdout.strip() == str(path)
    assert path.read_text() == urdf_xml(load_robot("hrm7"))
    robot = yourdfpy.URDF.load(str(path), load_meshes=False)
    assert robot.validate_filenames()
    assert len(list((out / "meshes" / "hrm7").glob("*.stl"))) == sum(
        len(link.visuals) for link in robot.robot.links)
