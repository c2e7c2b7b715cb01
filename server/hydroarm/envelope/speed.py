"""The speed law near obstacles, and sampling a straight actuator-space move for path checks.

The law (per pair of bodies, then the least over pairs). With d the pair's signed distance,
m its margin, v = -d(d)/dt its closing speed at the *unscaled* velocity (v > 0: the bodies
approach) and tau a time constant (default: the arm's braking time, max over joints of
v_max/a_max + a_max/j_max), the speed is scaled by

    s = 1                                   if v <= 0   (moving apart or sideways: never slowed)
    s = clip((d - m) / (tau * v), 0, 1)     if v > 0

so the scaled closing speed s v never exceeds (d - m) / tau: the gap to the margin closes at
most exponentially with time constant tau, and the arm reaches the margin only in the limit.
Far away (d - m >= tau v) nothing changes; at the margin (or inside it: a scene the arm
already violates) any approach is stopped while backing out runs at full speed. This is the
"velocity damper" of Faverjon and Tournassoud (1987) written as a speed scale; moveit/moveit2
issue 409 asked Servo for exactly this (slow down only when moving toward the obstacle).

Using it in a jerk-limited generator: compute s every tick from the velocity the generator
would command without it (the current direction of motion at full speed, or the direction to
the target from rest) and multiply the velocity limits by s; the generator then brakes within
its own acceleration and jerk limits. tau >= the braking time keeps the required deceleration
within those limits.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot import Robot

DEFAULT_MARGIN = 0.05  # m, arm to ground and keep-out zones
DEFAULT_SELF_MARGIN = 0.01  # m, between the arm's own bodies


def closing_scale(distance: np.ndarray, rate: np.ndarray, margin: np.ndarray | float,
                  time_constant: float) -> np.ndarray:
    """The law above per pair: distance (m), rate = d(distance)/dt (m/s), margin (m)."""
    room = np.maximum(distance - margin, 0.0)
    closing = rate * (-time_constant)  # tau * v
    s = room / np.maximum(closing, 1e-12)
    s = np.where(closing > 1e-12, s, 1.0)
    return np.minimum(s, 1.0)


def full_speed(qdot: np.ndarray, max_velocity: np.ndarray) -> np.ndarray:
    """qdot stretched (or shrunk) along its direction until one joint is at its speed limit:
    the unscaled velocity to hand to the law when only the direction of motion is known."""
    qdot = np.asarray(qdot, dtype=float)
    ratio = float(np.max(np.abs(qdot) / np.asarray(max_velocity, dtype=float)))
    return qdot / ratio if ratio > 0 else qdot


def sample_segment(arm: Robot, q_from: np.ndarray, q_to: np.ndarray, max_step: float = 0.02
                   ) -> np.ndarray:
    """Configurations (N, dof) along the straight actuator-space line from q_from to q_to.

    That line is what the motion generator follows from rest (it plans in actuator space);
    samples are spaced so no joint moves more than ``max_step`` rad between two. Continuous
    joints take the short way round, as the generator does.
    """
    if not max_step > 0:
        raise ValueError(f"max_step must be positive, got {max_step}")
    q0 = np.asarray(q_from, dtype=float)
    q1 = np.asarray(q_to, dtype=float).copy()
    cont = np.asarray(arm.continuous, dtype=bool)
    q1[cont] = q0[cont] + (q1[cont] - q0[cont] + math.pi) % (2 * math.pi) - math.pi
    x0, x1 = arm.actuators(q0), arm.actuators(q1)
    n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / max_step))
    for _ in range(8):
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        qs = arm.joints_from_actuators(x0 + s * (x1 - x0))
        if not np.all(np.isfinite(qs)):
            raise ValueError("the actuator-space line leaves the actuators' reach")
        gap = float(np.max(np.abs(np.diff(qs, axis=0)))) if n else 0.0
        if gap <= max_step * (1 + 1e-9) or n >= 100_000:
            break
        n = math.ceil(n * gap / max_step) + 1
    qs[0], qs[-1] = q0, q1
    return qs
