"""The 3D scene: the commanded arm (solid), the controller's measured arm (a translucent
ghost), the tool frame and the gizmo with its status marker. Drawing only: no commands.

Every method here runs on viser's event loop (the console hands all scene work to it: viser's
message buffer is not safe to write from other threads).
"""

from __future__ import annotations

import numpy as np
import trimesh
import viser

from .. import meshes as meshlib
from ..kinematics.rotations import matrix_to_quat
from ..robot import Robot

GHOST_COLOR = (90, 170, 255)
GHOST_OPACITY = 0.35
OK_COLOR = (60, 200, 90)
REFUSED_COLOR = (220, 40, 40)
#: Redraw an arm when a joint moved more than this (rad): below it nothing visible changes,
#: and the ghost (which drifts with the simulated leakage) is not resent every frame.
REDRAW_RAD = 1e-4


def pose_of(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz, position) of a 4x4 pose, as viser takes them."""
    return matrix_to_quat(T[:3, :3]), T[:3, 3]


class _DrawnArm:
    """Link and cylinder meshes of one arm, placed by configuration."""

    def __init__(self, scene, arm: Robot, prefix: str, links, cylinders, ghost: bool):
        self.arm = arm
        self.shown: np.ndarray | None = None
        if ghost:
            def add(name, m):
                return scene.add_mesh_simple(name, m.vertices, m.faces, color=GHOST_COLOR,
                                             opacity=GHOST_OPACITY)
        else:
            def add(name, m):
                return scene.add_mesh_trimesh(name, m)
        self.links = [add(f"{prefix}/link{k}", m) for k, m in enumerate(links)]
        self.cylinders = [(add(f"{prefix}/cyl{i}/barrel", c["barrel"]),
                           add(f"{prefix}/cyl{i}/rod", c["rod"]))
                          for i, c in enumerate(cylinders)]

    def place(self, q: np.ndarray, force: bool = False) -> np.ndarray | None:
        """Move the meshes to q; returns the arm's frames, or None if nothing visible changed."""
        if not force and self.shown is not None and np.abs(q - self.shown).max() < REDRAW_RAD:
            return None
        F = self.arm.frames(q)
        for k, h in enumerate(self.links):
            h.wxyz, h.position = pose_of(F[k])
        for (barrel, rod), p in zip(self.cylinders, meshlib.cylinder_poses(self.arm, q),
                                    strict=True):
            barrel.wxyz, barrel.position = pose_of(p["barrel_transform"])
            rod.wxyz, rod.position = pose_of(p["rod_transform"])
        self.shown = np.array(q, dtype=float)
        return F


class ArmScene:
    """The scene of one console: grid, commanded arm, ghost, tool frame, gizmo and marker."""

    def __init__(self, server: viser.ViserServer, arm: Robot, q0: np.ndarray,
                 meshes: tuple[list[trimesh.Trimesh], list[dict]]):
        s = server.scene
        self.arm = arm
        s.set_up_direction("+z")
        s.add_grid("/grid", width=4.0, height=4.0, cell_size=0.25, position=(0, 0, 0))
        links, cylinders = meshes
        self.commanded = _DrawnArm(s, arm, "/cmd", links, cylinders, ghost=False)
        self.measured = _DrawnArm(s, arm, "/ghost", links, cylinders, ghost=True)
        wxyz, pos = pose_of(arm.fk(q0))
        self.gizmo = s.add_transform_controls("/gizmo", scale=0.3, line_width=3.0,
                                              depth_test=False, wxyz=wxyz, position=pos)
        self.marker = s.add_icosphere("/gizmo_status", radius=0.035, color=OK_COLOR,
                                      position=pos)
        self.tool_frame = s.add_frame("/cmd/tool", axes_length=0.12, axes_radius=0.006)
        self.show_commanded(q0, force=True)
        self.measured.place(q0, force=True)

    def show_commanded(self, q: np.ndarray, force: bool = False) -> None:
        F = self.commanded.place(q, force)
        if F is not None:
            self.tool_frame.wxyz, self.tool_frame.position = pose_of(F[-1])

    def show_measured(self, q: np.ndarray) -> None:
        self.measured.place(q)

    def snap_gizmo(self, q_target: np.ndarray) -> None:
        """The gizmo back on the tool pose of q_target, the marker green."""
        T = self.arm.fk(q_target)
        self.gizmo.wxyz, self.gizmo.position = pose_of(T)
        self.marker.position = T[:3, 3]
        self.marker.color = OK_COLOR

    def gizmo_off_target(self, q_target: np.ndarray, tol: float = 1e-4) -> bool:
        T = self.arm.fk(q_target)
        return bool(np.abs(T[:3, 3] - np.asarray(self.gizmo.position)).max() > tol)

    def mark(self, position: np.ndarray, accepted: bool) -> None:
        self.marker.position = position
        self.marker.color = OK_COLOR if accepted else REFUSED_COLOR
