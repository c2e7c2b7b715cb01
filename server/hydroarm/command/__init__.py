"""Who may command the arm: the control lease, typed refusals, the audit trail.

``Commander`` (in the stream process) is the one authority every command source goes
through; ``Lease`` is the exclusive, expiring grant; ``Code`` says why a command was refused;
``Event`` / ``EventLog`` are the audit trail.
"""

from .commander import Commander, ControllerLink, EstopLatch, Outcome
from .events import Event, EventLog
from .lease import Lease, LeaseInfo, digest
from .reasons import Code

__all__ = ["Code", "Commander", "ControllerLink", "EstopLatch", "Event", "EventLog", "Lease",
           "LeaseInfo", "Outcome", "digest"]
