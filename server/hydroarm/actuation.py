"""Joint <-> hydraulic actuator maps, and their Jacobians (lever arms) for velocity limits.

Three kinds, all pure and vectorised over leading axes of the joint array ``q (..., dof)``:

* ``RotaryActuator``: a helical rotary actuator, vane, or a motor through a reducer
  (actuator angle = ratio * joint angle).
* ``LinkageCylinder``: a linear cylinder between a pin on the proximal link and a pin on the
  distal link, both at fixed radii from the joint axis (law of cosines).
* ``RpyWristCylinders``: the two parallel cylinders of the 1RPRRR-1SPU roll-pitch-yaw wrist
  of Cheng et al. 2021 (Eqs. 5-15): pitch cylinder AB moves pitch only, yaw cylinder CD moves yaw
  with a pitch-dependent range.

Cylinder positions are strokes in metres measured from fully retracted; rotary positions are
actuator angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def solve_cos_sin(A: np.ndarray, B: np.ndarray, K: np.ndarray, slope_sign: float) -> np.ndarray:
    """Solve ``A cos x + B sin x = K`` on the branch where d(lhs)/dx has sign ``slope_sign``.

    NaN where |K| > hypot(A, B) (no solution). Used for the wrist's Eqs. (9) and (10).
    """
    R = np.hypot(A, B)
    with np.errstate(invalid="ignore"):
        return np.arctan2(B, A) - slope_sign * np.arccos(K / R)


@dataclass(frozen=True)
class RotaryActuator:
    """A rotary actuator on one joint, actuator angle = ratio * joint angle."""

    name: str
    joint: int
    ratio: float
    max_speed: float  # actuator rad/s
    limits: tuple[float, float]  # actuator rad
    continuous: bool = False
    kind: str = "rotary"

    @property
    def joints(self) -> tuple[int, ...]:
        return (self.joint,)

    @property
    def names(self) -> tuple[str, ...]:
        return (self.name,)

    def positions(self, q: np.ndarray) -> np.ndarray:
        return (self.ratio * np.asarray(q)[..., self.joint])[..., None]

    def joint_values(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x) / self.ratio

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return np.full((*np.shape(q)[:-1], 1, 1), self.ratio)


@dataclass(frozen=True)
class LinkageCylinder:
    """A cylinder that turns one joint through a triangle linkage.

    ``r_base`` and ``r_link`` are the distances (m) of the two cylinder pins from the joint
    axis; ``phi0`` (rad) is the angle between those two radii when the joint angle is zero, so
    the triangle's angle at the joint is ``phi = q + phi0``. The pin-to-pin length is
    ``L = sqrt(r_base^2 + r_link^2 - 2 r_base r_link cos(phi))`` and the stroke is
    ``L - retracted_length``. phi must stay inside (0, pi): at 0 and pi (the dead points) the
    cylinder has no lever arm.
    """

    name: str
    joint: int
    r_base: float
    r_link: float
    phi0: float
    retracted_length: float
    stroke: float
    max_speed: float  # m/s
    kind: str = "linkage_cylinder"

    @property
    def joints(self) -> tuple[int, ...]:
        return (self.joint,)

    @property
    def names(self) -> tuple[str, ...]:
        return (self.name,)

    @property
    def limits(self) -> tuple[float, float]:
        return (0.0, self.stroke)

    def length(self, joint_angle: np.ndarray) -> np.ndarray:
        phi = np.asarray(joint_angle) + self.phi0
        r1, r2 = self.r_base, self.r_link
        return np.sqrt(r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * np.cos(phi))

    def positions(self, q: np.ndarray) -> np.ndarray:
        return (self.length(np.asarray(q)[..., self.joint]) - self.retracted_length)[..., None]

    def joint_values(self, x: np.ndarray) -> np.ndarray:
        L = np.asarray(x) + self.retracted_length
        r1, r2 = self.r_base, self.r_link
        cos_phi = (r1 * r1 + r2 * r2 - L * L) / (2.0 * r1 * r2)
        with np.errstate(invalid="ignore"):
            return np.arccos(cos_phi) - self.phi0

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The lever arm dL/dq = r_base r_link sin(phi) / L, shape (..., 1, 1)."""
        qj = np.asarray(q)[..., self.joint]
        lever = self.r_base * self.r_link * np.sin(qj + self.phi0) / self.length(qj)
        return lever[..., None, None]


@dataclass(frozen=True)
class RpyWristCylinders:
    """The pitch and yaw cylinders of the 1RPRRR-1SPU wrist (Cheng et al. 2021, Sec. 2.3).

    Frame {O-XYZ} is at the wrist centre with Z along the pitch axis; pitch theta turns about Z,
    yaw psi about the cross shaft. Point positions, Sec. 2.2:
    ``B = (b sin th, -b cos th, z_B)``, ``D = d (sin ps cos th, sin ps sin th, cos ps)``,
    A = (x_A, y_A, z_A) and C = (x_C, 0, z_C) fixed. Strokes: ``x_p = |AB| - l0p``,
    ``x_y = |CD| - l0y`` (Eqs. 7, 8). This frame equals DH frame 4 of hrm7 (moved to the wrist
    centre) with theta = q5 and psi = q6, which the round-trip tests check.
    """

    names: tuple[str, str]
    pitch_joint: int
    yaw_joint: int
    x_A: float
    y_A: float
    z_A: float
    z_B: float
    x_C: float
    z_C: float
    b: float
    d: float
    l0p: float
    l0y: float
    stroke_pitch: float
    stroke_yaw: float
    max_speed_pitch: float
    max_speed_yaw: float
    kind: str = "rpy_wrist"

    @property
    def joints(self) -> tuple[int, ...]:
        return (self.pitch_joint, self.yaw_joint)

    @property
    def limits(self) -> np.ndarray:
        return np.array([[0.0, self.stroke_pitch], [0.0, self.stroke_yaw]])

    @property
    def max_speed(self) -> np.ndarray:
        return np.array([self.max_speed_pitch, self.max_speed_yaw])

    # -- lengths --------------------------------------------------------------------------
    def pitch_length(self, theta: np.ndarray) -> np.ndarray:
        """|AB| (Eq. 7)."""
        th = np.asarray(theta)
        dz = self.z_B - self.z_A
        return np.sqrt((self.b * np.sin(th) - self.x_A) ** 2
                       + (self.b * np.cos(th) + self.y_A) ** 2 + dz * dz)

    def yaw_length(self, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """|CD| (Eq. 8)."""
        th, ps = np.asarray(theta), np.asarray(psi)
        d = self.d
        return np.sqrt((d * np.sin(ps) * np.cos(th) - self.x_C) ** 2
                       + (d * np.sin(ps) * np.sin(th)) ** 2 + (d * np.cos(ps) - self.z_C) ** 2)

    def positions(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q)
        th, ps = q[..., self.pitch_joint], q[..., self.yaw_joint]
        return np.stack([self.pitch_length(th) - self.l0p,
                         self.yaw_length(th, ps) - self.l0y], axis=-1)

    def strokes_ok(self, theta: float, psi: float, slack: float) -> bool:
        """Both strokes inside [0, stroke] (with slack) for one pitch and yaw, in plain floats."""
        st, ct, sp, cp = math.sin(theta), math.cos(theta), math.sin(psi), math.cos(psi)
        dz = self.z_B - self.z_A
        xp = math.sqrt((self.b * st - self.x_A) ** 2 + (self.b * ct + self.y_A) ** 2
                       + dz * dz) - self.l0p
        d = self.d
        xy = math.sqrt((d * sp * ct - self.x_C) ** 2 + (d * sp * st) ** 2
                       + (d * cp - self.z_C) ** 2) - self.l0y
        return (-slack <= xp <= self.stroke_pitch + slack
                and -slack <= xy <= self.stroke_yaw + slack)

    # -- inverse: strokes to angles (Eqs. 9, 10) ------------------------------------------
    def pitch_from_stroke(self, x_p: np.ndarray) -> np.ndarray:
        """Pitch from the pitch-cylinder stroke, Eq. (9): y_A cos th - x_A sin th = K."""
        L = np.asarray(x_p) + self.l0p
        K = (L * L - (self.z_B - self.z_A) ** 2 - self.b ** 2 - self.x_A ** 2 - self.y_A ** 2) \
            / (2.0 * self.b)
        # The mechanism's branch is the one through theta = 0, where dK/dtheta = -x_A.
        return solve_cos_sin(self.y_A, -self.x_A, K, np.sign(-self.x_A))

    def yaw_from_stroke(self, theta: np.ndarray, x_y: np.ndarray) -> np.ndarray:
        """Yaw from the yaw stroke at a pitch, Eq. (10): z_C cos ps + x_C cos th sin ps = K."""
        L = np.asarray(x_y) + self.l0y
        K = -(L * L - self.x_C ** 2 - self.z_C ** 2 - self.d ** 2) / (2.0 * self.d)
        A = np.full_like(np.asarray(theta, dtype=float), self.z_C)
        return solve_cos_sin(A, self.x_C * np.cos(theta), K, np.sign(self.x_C))

    def joint_values(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        th = self.pitch_from_stroke(x[..., 0])
        return np.stack([th, self.yaw_from_stroke(th, x[..., 1])], axis=-1)

    # -- velocities: d(strokes)/d(theta, psi) ----------------------------------------------
    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """d(x_p, x_y)/d(theta, psi), shape (..., 2, 2): Eq. (11) solved, ``Jx^-1 G``.

        From Eq. (9): dL_p/dth = b G11 / L_p with G11 = -y_A sin th - x_A cos th; from Eq. (10):
        dL_y = -(d / L_y) (G21 dth + G22 dps). The paper's Eq. (12) prints J_x2 = (l0y + x_y)/b
        with a plus sign; differentiating Eq. (10) gives -(l0y + x_y)/d (b = d in the prototype).
        """
        q = np.asarray(q)
        th, ps = q[..., self.pitch_joint], q[..., self.yaw_joint]
        g = self.singularity_terms(th, ps)
        Lp, Ly = self.pitch_length(th), self.yaw_length(th, ps)
        J = np.zeros((*th.shape, 2, 2))
        J[..., 0, 0] = self.b * g[..., 0] / Lp
        J[..., 1, 0] = -self.d * g[..., 1] / Ly
        J[..., 1, 1] = -self.d * g[..., 2] / Ly
        return J

    def singularity_terms(self, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """(G11, G21, G22) of Eq. (13); the mechanism is singular where G11 or G22 is zero."""
        th, ps = np.asarray(theta), np.asarray(psi)
        G11 = -self.y_A * np.sin(th) - self.x_A * np.cos(th)
        G21 = -self.x_C * np.sin(ps) * np.sin(th)
        G22 = -self.z_C * np.sin(ps) + self.x_C * np.cos(ps) * np.cos(th)
        return np.stack(np.broadcast_arrays(G11, G21, G22), axis=-1)

    # -- ranges and singular angles ---------------------------------------------------------
    def pitch_range(self) -> tuple[float, float]:
        """Pitch interval the pitch stroke allows (the paper: [-42.09, 42.05] deg)."""
        ends = self.pitch_from_stroke(np.array([0.0, self.stroke_pitch]))
        return (float(np.min(ends)), float(np.max(ends)))

    def yaw_range(self, theta: np.ndarray) -> np.ndarray:
        """Yaw interval at each pitch that the yaw stroke allows: (..., 2) (the paper's Fig. 8)."""
        th = np.asarray(theta, dtype=float)
        lo = self.yaw_from_stroke(th, np.zeros_like(th))
        hi = self.yaw_from_stroke(th, np.full_like(th, self.stroke_yaw))
        return np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=-1)

    def singular_pitch(self) -> np.ndarray:
        """Pitch angles where G11 = 0 (Eq. 14): tan th = -x_A / y_A, both roots in (-pi, pi]."""
        t = np.arctan2(-self.x_A, self.y_A)
        return np.sort(np.array([t, t - np.pi if t > 0 else t + np.pi]))

    def singular_yaw(self, theta: np.ndarray) -> np.ndarray:
        """Yaw angles where G22 = 0 at each pitch (Eq. 15): tan ps = x_C cos th / z_C; (..., 2)."""
        t = np.arctan2(self.x_C * np.cos(theta), self.z_C)
        other = np.where(t > 0, t - np.pi, t + np.pi)
        return np.sort(np.stack([t, other], axis=-1), axis=-1)
