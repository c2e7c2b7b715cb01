"""Who may reach the dashboard over HTTP: the token, the Host and the Origin checks.

One ASGI middleware (``AccessGuard``) in front of everything the app serves, websockets
included (the console's 3D view is proxied through the same door):

* ``Host`` must be the bound address, ``localhost``/loopback or an ``--allowed-host``: a
  DNS-rebinding page, whose requests carry its own host name, gets 400.
* A state-changing request (POST/PUT/PATCH/DELETE) or a websocket whose ``Origin`` is not this
  server's own gets 403: another web site the operator has open cannot drive the arm.
* ``/api/*`` and the 3D view need the token — ``Authorization: Bearer <token>`` or the
  console's HttpOnly, SameSite=Strict cookie, set when the page is opened with ``?token=`` —
  else 401. ``GET /healthz`` and ``POST /api/estop`` need none: anyone who can reach the
  service may stop the arm (from any origin; stopping is never dangerous).

Every refusal is reported to ``on_refuse`` (the audit trail), at most ``REFUSALS_PER_S`` a
second so a flood cannot flood the log.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import secrets
import time
from collections.abc import Callable
from http.cookies import SimpleCookie
from urllib.parse import parse_qs, urlsplit

from ..command import Code

log = logging.getLogger("hydroarm.auth")

REFUSALS_PER_S = 20.0
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: Paths that need no token (besides POST /api/estop).
OPEN_PATHS = ("/healthz", "/docs", "/redoc", "/openapi.json", "/docs/oauth2-redirect",
              "/favicon.ico")
OPEN_PREFIXES = ("/web/",)


def new_token() -> str:
    """A random token for a server started without one."""
    return secrets.token_urlsafe(24)


def cookie_name(port: int) -> str:
    """Cookies are per host, not per port: two dashboards on one machine need two names."""
    return f"hydroarm_token_{port}"


def _host_only(host: str) -> str:
    """``[::1]:8000`` -> ``::1``, ``Example.com:80`` -> ``example.com``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


class AccessPolicy:
    """The rules, without the ASGI plumbing (unit-testable)."""

    def __init__(self, token: str, port: int, bind_host: str = "127.0.0.1",
                 allowed_hosts: tuple[str, ...] = ()):
        if not token:
            raise ValueError("an empty token would let anyone in")
        self.token = token
        self.port = port
        self.cookie = cookie_name(port)
        hosts = {"localhost", "127.0.0.1", "::1"} | {h.lower() for h in allowed_hosts}
        if not _is_wildcard(bind_host):
            hosts.add(bind_host.lower())
        self.hosts = frozenset(hosts)

    def host_ok(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        return "*" in self.hosts or _host_only(host_header) in self.hosts

    @staticmethod
    def origin_ok(origin: str | None, host_header: str, scheme: str) -> bool:
        """Same origin as the request's own (validated) Host, or no Origin (not a browser)."""
        if origin is None:
            return True
        return origin.strip().lower() == f"{scheme}://{host_header.strip().lower()}"

    def token_ok(self, authorization: str | None, cookie_header: str | None) -> bool:
        given = None
        if authorization and authorization[:7].lower() == "bearer ":
            given = authorization[7:].strip()
        elif cookie_header:
            jar = SimpleCookie()
            try:
                jar.load(cookie_header)
            except Exception:  # a malformed cookie is no token
                return False
            if self.cookie in jar:
                given = jar[self.cookie].value
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    @staticmethod
    def needs_token(path: str, method: str) -> bool:
        if path == "/api/estop" and method == "POST":
            return False
        return not (path in OPEN_PATHS or path == "/" or path.startswith(OPEN_PREFIXES))

    def set_cookie_header(self) -> str:
        return (f"{self.cookie}={self.token}; HttpOnly; SameSite=Strict; Path=/; "
                "Max-Age=2592000")


class AccessGuard:
    """ASGI middleware applying an ``AccessPolicy`` to every HTTP request and websocket."""

    def __init__(self, app, policy: AccessPolicy,
                 on_refuse: Callable[[str, str, Code, str], None] | None = None):
        self.app = app
        self.policy = policy
        self.on_refuse = on_refuse
        self._bucket = REFUSALS_PER_S
        self._bucket_t = time.monotonic()
        self.refused = 0

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        path = scope.get("path", "")
        method = scope.get("method", "GET") if kind == "http" else "WEBSOCKET"
        host = headers.get("host")
        client = scope.get("client") or ("?", 0)
        source = f"{'rest' if kind == 'http' else 'websocket'} {client[0]}:{client[1]}"
        p = self.policy
        if not p.host_ok(host):
            return await self._refuse(scope, send, 400, Code.FOREIGN_HOST, source,
                                      f"{method} {path} with Host {host!r}")
        scheme = "https" if scope.get("scheme") in ("https", "wss") else "http"
        is_estop = path == "/api/estop" and method == "POST"
        if (kind == "websocket" or method in STATE_CHANGING) and not is_estop and \
                not p.origin_ok(headers.get("origin"), host, scheme):
            return await self._refuse(scope, send, 403, Code.FOREIGN_ORIGIN, source,
                                      f"{method} {path} from Origin {headers.get('origin')!r}")
        if kind == "http" and path == "/" and method == "GET":
            query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
            token = (query.get("token") or [None])[0]
            if token is not None:
                if hmac.compare_digest(token.encode(), p.token.encode()):
                    return await self._redirect_with_cookie(send)
                return await self._refuse(scope, send, 401, Code.UNAUTHORIZED, source,
                                          "GET / with a wrong token")
        authorized = p.token_ok(headers.get("authorization"), headers.get("cookie"))
        scope.setdefault("state", {})["authorized"] = authorized
        if p.needs_token(path, method) and not authorized:
            return await self._refuse(scope, send, 401, Code.UNAUTHORIZED, source,
                                      f"{method} {path} without a valid token")
        return await self.app(scope, receive, send)

    # -- answers -----------------------------------------------------------------------------
    def _report(self, source: str, code: Code, detail: str) -> None:
        self.refused += 1
        now = time.monotonic()
        self._bucket = min(REFUSALS_PER_S, self._bucket + (now - self._bucket_t) * REFUSALS_PER_S)
        self._bucket_t = now
        if self._bucket < 1.0:
            return  # a flood: counted, not each one recorded
        self._bucket -= 1.0
        if self.on_refuse is not None:
            try:
                self.on_refuse("access", source, code, detail)
            except Exception:
                log.exception("could not record a refusal")
        else:
            log.warning("refused %s from %s: %s", code.value, source, detail)

    async def _refuse(self, scope, send, status: int, code: Code, source: str,
                      detail: str) -> None:
        self._report(source, code, detail)
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": code.value})
            return
        body = json.dumps({"detail": code.text, "code": code.value}).encode()
        headers = [(b"content-type", b"application/json"),
                   (b"content-length", str(len(body)).encode())]
        if status == 401:
            headers.append((b"www-authenticate", b"Bearer"))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    async def _redirect_with_cookie(self, send) -> None:
        """``/?token=...`` -> the cookie, and ``/`` without the token in the address bar."""
        await send({"type": "http.response.start", "status": 303, "headers": [
            (b"location", b"/"), (b"set-cookie", self.policy.set_cookie_header().encode()),
            (b"cache-control", b"no-store"), (b"content-length", b"0")]})
        await send({"type": "http.response.body", "body": b""})


def origin_of(url: str) -> str:
    """``http://host:port/path`` -> ``http://host:port``."""
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"
