"""Shared fixtures: the two arms and reproducible random configurations inside their limits."""

from __future__ import annotations

import numpy as np
import pytest

from hydroarm import Robot, load_robot


@pytest.fixture(scope="session", params=["hydm6", "hrm7"])
def arm(request) -> Robot:
    return load_robot(request.param)


@pytest.fixture(scope="session")
def hrm7() -> Robot:
    return load_robot("hrm7")


@pytest.fixture(scope="session")
def hydm6() -> Robot:
    return load_robot("hydm6")


def random_configs(arm: Robot, n: int, seed: int = 0) -> np.ndarray:
    """n configurations uniformly inside the joint box and every actuator stroke."""
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits.T
    out = np.empty((0, arm.dof))
    while len(out) < n:
        q = rng.uniform(lo, hi, (2 * n, arm.dof))
        out = np.vstack([out, q[arm.within_limits(q)]])
    return out[:n]
