"""Which console tab is the operator: the control lease, held by the console for one tab.

A tab is one browser page of the console (the page makes a random id and opens the 3D view
under it, so the proxy can tell the server which viser client belongs to which page). The
console holds the lease on the operator tab's behalf — the browser never sees it — renews it
while that tab has a client connected, and gives it up (the arm holds) when the tab goes away.
Every command from the tab goes to the ``Dashboard`` with that lease, through the same calls as
REST.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

from ..command import Code, Outcome, digest
from ..dashboard import Dashboard

log = logging.getLogger("hydroarm.console")


@dataclass
class _Grant:
    tab: str
    lease: str
    holder: str

    @property
    def digest(self) -> str:
        return digest(self.lease)


class Operators:
    """Tabs, their viser clients, and the lease of the operator tab."""

    def __init__(self, dashboard: Dashboard):
        self.dashboard = dashboard
        self._lock = threading.Lock()
        self._tab_of_client: dict[int, str] = {}
        self._grant: _Grant | None = None

    # -- clients and tabs ---------------------------------------------------------------------
    def connected(self, client_id: int, tab: str) -> None:
        with self._lock:
            self._tab_of_client[client_id] = tab

    def disconnected(self, client_id: int) -> bool:
        """Forget a client; True if it was the operator tab's last one (the caller holds)."""
        with self._lock:
            tab = self._tab_of_client.pop(client_id, None)
            last = tab is not None and tab not in self._tab_of_client.values()
            grant = self._grant if last and self._grant and self._grant.tab == tab else None
            if grant is not None:
                self._grant = None
        if grant is not None:
            self.dashboard.release(grant.lease, f"console {_short(tab)}")
            self.dashboard.hold("the operator's browser disconnected", f"console {_short(tab)}")
            return True
        return False

    def tab_of(self, client_id: int | None) -> str | None:
        with self._lock:
            return self._tab_of_client.get(client_id) if client_id is not None else None

    def clients(self) -> dict[int, str]:
        with self._lock:
            return dict(self._tab_of_client)

    # -- the lease ---------------------------------------------------------------------------
    @property
    def operator_tab(self) -> str | None:
        with self._lock:
            return self._grant.tab if self._grant else None

    def is_operator(self, tab: str | None) -> bool:
        return tab is not None and tab == self.operator_tab

    def lease_of(self, tab: str | None) -> str | None:
        """The lease if ``tab`` is the operator, else None (its commands will be refused)."""
        with self._lock:
            g = self._grant
            return g.lease if g is not None and tab is not None and g.tab == tab else None

    def take(self, tab: str, client_id: int | None, force: bool = False) -> Outcome:
        holder = f"console {_short(tab)}" + (f" (client #{client_id})" if client_id is not None
                                             else "")
        with self._lock:
            if self._grant is not None and self._grant.tab == tab:
                return Outcome(Code.OK, "you are the operator", self._grant.holder)
        out = self.dashboard.take_control(holder, f"console {_short(tab)}", force)
        if out.accepted:
            with self._lock:
                self._grant = _Grant(tab, out.lease, holder)
        return out

    def release(self, tab: str) -> Outcome:
        with self._lock:
            g = self._grant if self._grant is not None and self._grant.tab == tab else None
            if g is not None:
                self._grant = None
        if g is None:
            return Outcome.refused(Code.NOT_OPERATOR)
        return self.dashboard.release(g.lease, f"console {_short(tab)}")

    def renew(self) -> Outcome | None:
        """Keep the operator tab's lease alive while it is connected (called periodically)."""
        with self._lock:
            g = self._grant
        if g is None:
            return None
        out = self.dashboard.renew(g.lease, f"console {_short(g.tab)}")
        if not out.accepted and out.code is not Code.STREAM_DOWN:
            self._drop(g)
        return out

    def mismatch(self, status: dict | None) -> bool:
        """Cheap: does the stream's status show a lease other than ours? (then ``check``)"""
        with self._lock:
            g = self._grant
        return g is not None and status is not None and status["lease"]["digest"] != g.digest

    def _drop(self, g: _Grant) -> None:
        with self._lock:
            if self._grant is g:
                self._grant = None


def _short(tab: str | None) -> str:
    return f"tab {tab[:8]}" if tab else "tab ?"
