"""The control lease: who may move the arm. Pure: time is passed in, nothing is read.

One holder at a time. Taking it while held is refused unless forced (a take-over, which the
caller logs); it lapses when the holder goes quiet for ``ttl_s`` (every accepted command and
every renewal refresh it). The lease value is a random bearer secret: whoever presents it
commands, so it is never logged or published — events name the holder instead.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass

from .reasons import Code


def digest(lease: str) -> str:
    """A short, non-secret fingerprint of a lease value (to compare without sharing it)."""
    return hashlib.sha256(lease.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class LeaseInfo:
    """What may be said about the lease in public: who, since when, for how long."""

    holder: str | None
    serial: int  # increments on every take, take-over, release and lapse
    ttl_s: float
    expires_in_s: float | None  # None when nobody holds it
    digest: str | None  # fingerprint of the current value, for the front's fast pre-check

    def to_dict(self) -> dict:
        return {"holder": self.holder, "serial": self.serial, "ttl_s": self.ttl_s,
                "expires_in_s": self.expires_in_s}


class Lease:
    """One exclusive, expiring grant of command authority."""

    def __init__(self, ttl_s: float = 5.0):
        if not ttl_s > 0:
            raise ValueError(f"lease ttl must be positive, got {ttl_s}")
        self.ttl_s = float(ttl_s)
        self._value: str | None = None
        self._holder: str | None = None
        self._expires = 0.0
        self.serial = 0

    @property
    def holder(self) -> str | None:
        return self._holder

    def info(self, now: float) -> LeaseInfo:
        held = self._value is not None
        return LeaseInfo(self._holder, self.serial, self.ttl_s,
                         max(0.0, self._expires - now) if held else None,
                         digest(self._value) if held else None)

    def take(self, holder: str, now: float, force: bool = False) -> tuple[Code, str | None,
                                                                           str | None]:
        """(code, new lease value, previous holder if taken over)."""
        self.expire(now)
        previous = self._holder
        if self._value is not None and not force:
            return Code.LEASE_HELD, None, previous
        self._value = secrets.token_urlsafe(24)
        self._holder = holder
        self._expires = now + self.ttl_s
        self.serial += 1
        return Code.OK, self._value, previous

    def check(self, lease: str | None, now: float) -> Code:
        """OK if ``lease`` is the current, unexpired one (and renew it); else why not."""
        self.expire(now)
        if not lease:
            return Code.NO_LEASE
        if self._value is None or not hmac.compare_digest(lease.encode(), self._value.encode()):
            return Code.STALE_LEASE
        self._expires = now + self.ttl_s
        return Code.OK

    def release(self, lease: str | None, now: float) -> Code:
        code = self.check(lease, now)
        if code is Code.OK:
            self._clear()
        return code

    def expire(self, now: float) -> bool:
        """Drop the lease if its holder went quiet; True if it lapsed just now."""
        if self._value is not None and now >= self._expires:
            self._clear()
            return True
        return False

    def _clear(self) -> None:
        self._value = None
        self._holder = None
        self.serial += 1
