"""hydroarm: teleoperation dashboard and setpoint source for hydraulic manipulators."""

from .kinematics.rotations import PoseError
from .model import ModelError
from .robot import Choice, Robot, load_robot

__all__ = ["Choice", "ModelError", "PoseError", "Robot", "load_robot"]
__version__ = "0.1.0"
