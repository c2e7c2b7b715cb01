"""Why a command was refused: one enum, so clients and tests match codes, not substrings.

Each code carries an English sentence (``Code.text``); a refusal may add details after it
(the lease holder, the reachable elbow interval). REST answers ``{"code": ..., "reason": ...}``.
"""

from __future__ import annotations

from enum import StrEnum


class Code(StrEnum):
    """Outcome codes of commands. ``OK`` is the only one that means accepted."""

    OK = "ok"
    # authority
    NO_LEASE = "no_lease"
    STALE_LEASE = "stale_lease"
    LEASE_HELD = "lease_held"
    # state of the arm and its controller
    ESTOP_LATCHED = "estop_latched"
    CONTROLLER_OFFLINE = "controller_offline"
    STREAM_DOWN = "stream_down"
    STANDBY = "standby"
    BUSY = "busy"
    # what was asked
    OUT_OF_REACH = "out_of_reach"
    BRANCH_CHANGE = "branch_change"
    OUTSIDE_LIMITS = "outside_limits"
    ELBOW_UNREACHABLE = "elbow_unreachable"
    NOT_REDUNDANT = "not_redundant"
    BAD_INPUT = "bad_input"
    NOT_ESTOPPED = "not_estopped"
    # the safety envelope (ground, keep-out zones, the arm's own bodies)
    COLLISION = "collision"
    PATH_COLLISION = "path_collision"
    DEEPENS_VIOLATION = "deepens_violation"
    # access (REST and the console's websocket)
    UNAUTHORIZED = "unauthorized"
    FOREIGN_ORIGIN = "foreign_origin"
    FOREIGN_HOST = "foreign_host"
    NOT_OPERATOR = "not_operator"

    @property
    def text(self) -> str:
        return _TEXT[self]


_TEXT = {
    Code.OK: "accepted",
    Code.NO_LEASE: "no control lease: take control first (POST /api/control)",
    Code.STALE_LEASE: "this control lease is no longer valid (lapsed, released or taken over)",
    Code.LEASE_HELD: "another client holds the control lease",
    Code.ESTOP_LATCHED: "e-stop is latched: reset it first",
    Code.CONTROLLER_OFFLINE: "controller offline: holding",
    Code.STREAM_DOWN: "the setpoint stream is not running: nothing can be commanded",
    Code.STANDBY: "another dashboard drives this robot: this one is in standby",
    Code.BUSY: "the arm is still moving toward its last target: wait until it settles",
    Code.OUT_OF_REACH: "out of reach: no solution inside the joint and actuator limits",
    Code.BRANCH_CHANGE: "needs a branch change (the arm would flip configuration): refused",
    Code.OUTSIDE_LIMITS: "joints outside the joint or actuator limits",
    Code.ELBOW_UNREACHABLE: "elbow height can't be reached with the tool held",
    Code.NOT_REDUNDANT: "this arm has no elbow parameter",
    Code.BAD_INPUT: "malformed command",
    Code.NOT_ESTOPPED: "the e-stop is not latched",
    Code.COLLISION: "the target collides: refused",
    Code.PATH_COLLISION: "the motion to the target passes through a collision: refused",
    Code.DEEPENS_VIOLATION: "the arm is inside a safety margin: only motions that increase "
                            "the clearance are allowed",
    Code.UNAUTHORIZED: "a token is needed: 'Authorization: Bearer <token>' or the console's "
                       "cookie (open the URL hydroarm serve printed)",
    Code.FOREIGN_ORIGIN: "refused: the request comes from another web site (Origin)",
    Code.FOREIGN_HOST: "refused: unknown Host (use the bound address, localhost, or start the "
                       "server with --allowed-host)",
    Code.NOT_OPERATOR: "take control first: this console client is not the operator",
}
