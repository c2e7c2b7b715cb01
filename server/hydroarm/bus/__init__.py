"""The Zenoh side: key expressions, JSON message codecs, session configuration.

Keys, all under ``hydroarm/<robot>/``:

* ``setpoint/joints``, ``setpoint/actuators``: every motion tick, same ``seq`` and ``stamp_ns``.
* ``state``: the controller's measured joints and actuators.
* ``estop``: e-stop raised or released (latched state, published on change and once a second).
* ``command/twist``, ``command/joint_rates``: rate commands (a joystick's tool twist or joint
  rates, with the lease; hold-to-run), ~50 Hz while enabled.
* ``alive/dashboard/<start>-<name>``, ``alive/controller``: liveliness tokens.

Payloads are JSON objects described by the JSON Schema files in ``hydroarm/schemas/``.
"""

from .codecs import (
    SCHEMA_VERSION,
    actuator_units,
    decode,
    encode_estop,
    encode_joint_rates,
    encode_setpoint,
    encode_state,
    encode_twist,
    now_ns,
    schema,
    setpoint_template,
)
from .keys import PREFIX, key
from .session import open_session, publisher, session_config

__all__ = ["PREFIX", "SCHEMA_VERSION", "actuator_units", "decode", "encode_estop",
           "encode_joint_rates", "encode_setpoint", "encode_state", "encode_twist", "key",
           "now_ns", "open_session", "publisher", "schema", "session_config", "setpoint_template"]
