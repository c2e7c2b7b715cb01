"""hydroarm: teleoperation dashboard and setpoint source for hydraulic manipulators.

The names below are imported on first use, so that a process that needs only a small part
of the package (the setpoint stream process, which sets its scheduling before numpy and Zenoh
start their threads) does not pay for, or start, the rest.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

__all__ = ["Choice", "ModelError", "PoseError", "Robot", "load_robot"]
try:  # one version, pyproject.toml's, as installed
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("hydroarm")
except PackageNotFoundError:  # pragma: no cover (running from a bare source tree)
    __version__ = "0+unknown"

_LAZY = {"Choice": "robot", "Robot": "robot", "load_robot": "robot", "ModelError": "model",
         "PoseError": "kinematics.rotations"}

if TYPE_CHECKING:
    from .kinematics.rotations import PoseError
    from .model import ModelError
    from .robot import Choice, Robot, load_robot


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hydroarm' has no attribute {name!r}")
