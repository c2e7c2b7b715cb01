"""Motion: pure, fixed-tick setpoint generation (no I/O, no threads).

* ``generator``: jerk-limited tracking of a joint target in actuator space.
* ``elbow``: the redundant arm's elbow along the self-motion manifold, tool held.
* ``servo``: rate control, the tool (or the joints) following a commanded velocity.
* ``tracker``: the three as one explicit state machine, what the stream steps every tick.
"""

from .elbow import ElbowMove, self_motion_samples
from .generator import (
    ESTOP,
    HOLD,
    TRACK,
    VELOCITY_HEADROOM,
    Margins,
    MotionGenerator,
    Setpoint,
    actuator_bounds,
)
from .servo import RATE, RateCommand, ServoMove, ServoSettings
from .tracker import Tracker

__all__ = ["ESTOP", "HOLD", "RATE", "TRACK", "VELOCITY_HEADROOM", "ElbowMove", "Margins",
           "MotionGenerator", "RateCommand", "ServoMove", "ServoSettings", "Setpoint", "Tracker",
           "actuator_bounds", "self_motion_samples"]
