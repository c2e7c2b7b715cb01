"""The console's HTTP side: the page at ``/``, its files, and the one door to the 3D view.

viser runs its own websocket server; here it listens on an ephemeral loopback port that only
this process uses. The browser reaches it through the app: ``/viser/tab/<tab>/`` serves viser's
client page and ``/viser/tab/<tab>`` (websocket) is proxied to viser, so the token, Host and
Origin checks of the app guard it. The proxy adds a secret header that viser's side checks;
a connection straight to viser's port (a page trying ws://127.0.0.1:<port>) is closed before
anything is sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
from importlib import resources
from pathlib import Path
from typing import Any

import websockets
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from websockets.typing import Subprotocol

log = logging.getLogger("hydroarm.console")

PROXY_HEADER = "X-Hydroarm-Proxy"
TAB_HEADER = "X-Hydroarm-Tab"
TAB_RE = re.compile(r"^[A-Za-z0-9-]{8,64}$")


def package_dir(env: str, name: str) -> Path | None:
    """A folder shipped inside the package (``web``, ``meshes_data``), read with
    importlib.resources so an installed wheel finds it as a checkout does; an environment
    variable may point elsewhere (a development copy)."""
    override = os.environ.get(env)
    if override:
        return Path(override) if Path(override).is_dir() else None
    folder = Path(str(resources.files("hydroarm").joinpath(name)))
    return folder if folder.is_dir() else None


def viser_client_page() -> bytes:
    """viser's built client (one self-contained HTML file shipped with the package)."""
    return resources.files("viser").joinpath("client", "build", "index.html").read_bytes()


LOGIN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>hydroarm: token needed</title>
<link rel="stylesheet" href="/web/console.css"></head>
<body class="login">
<header id="bar"><div id="title"><b>hydroarm</b></div>
<div id="buttons"><button id="estop" title="Anyone may stop the arm">E-STOP</button></div>
</header>
<main class="login-main"><div class="login-box">
<h1>Token needed</h1>
<p>Open the console with the URL <code>hydroarm serve</code> printed
(<code>http://HOST:PORT/?token=...</code>), or paste the token:</p>
<form method="get" action="/"><input name="token" type="password" size="40"
 autocomplete="off" aria-label="token"> <button type="submit">Open</button></form>
<p>The E-STOP above works without a token: anyone who can reach the dashboard may stop the
arm.</p><p id="estop-result" role="status"></p></div></main>
<script>
document.getElementById("estop").addEventListener("click", async () => {
  const out = document.getElementById("estop-result");
  try {
    const r = await fetch("/api/estop", {method: "POST", headers: {"content-type":
      "application/json"}, body: JSON.stringify({reason: "login page e-stop"})});
    out.textContent = r.ok ? "E-stop latched." : "E-stop request failed: " + r.status;
  } catch (e) { out.textContent = "E-stop request failed: " + e; }
});
</script></body></html>
"""


def mount_page(app: FastAPI, console) -> None:
    """``/``, ``/web``, ``/viser/tab/<tab>/`` and its websocket, ``/api/console``."""
    web = package_dir("HYDROARM_WEB", "web")
    page = viser_client_page()

    @app.get("/api/console", tags=["console"])
    def console_info() -> dict:
        """Console clients and which tab is the operator (the page compares with its own)."""
        return console.info()

    @app.post("/api/console/tab/{tab}/{action}", tags=["console"])
    def tab_action(tab: str, action: str, request: Request):
        """The page's buttons for its own tab: ``take``, ``takeover``, ``release``, ``reset``."""
        if not TAB_RE.match(tab) or action not in ("take", "takeover", "release", "reset"):
            return JSONResponse({"detail": "unknown tab action"}, status_code=404)
        out = console.tab_action(tab, action)
        if not out.accepted:
            return JSONResponse(status_code=409, content={
                "accepted": False, "code": out.code.value, "reason": out.message,
                "holder": out.holder})
        return {"accepted": True, "code": out.code.value, "reason": out.message}

    @app.post("/api/console/tab/{tab}/rate/{kind}", tags=["console"])
    def tab_rate(tab: str, kind: str, body: dict[str, Any]):
        """The page's stick and keys for its own tab: the JSON of the Zenoh key
        ``command/<kind>`` (``twist`` or ``joint_rates``), sent ~50 times a second while the
        enable is held; the console adds the tab's lease. The reply carries the rate panel's
        settings (speed, frame, elbow mode) the page scales its inputs by."""
        if not TAB_RE.match(tab) or kind not in ("twist", "joint_rates"):
            return JSONResponse({"detail": "unknown tab or rate kind"}, status_code=404)
        out, settings = console.rate(tab, kind, body)
        content = {"accepted": out.accepted, "code": out.code.value,
                   "reason": None if out.accepted else out.message, "holder": out.holder,
                   "settings": settings}
        return JSONResponse(content, status_code=200 if out.accepted else 409)

    @app.get("/api/console/rate", tags=["console"])
    def rate_settings() -> dict:
        """The rate panel's settings: speed share, frame, elbow mode, full-scale speeds."""
        return console.rate_settings()

    @app.get("/viser/tab/{tab}/", include_in_schema=False)
    def viser_page(tab: str):
        if not TAB_RE.match(tab):
            return JSONResponse({"detail": "bad tab id"}, status_code=404)
        return HTMLResponse(page, headers={"cache-control": "no-store"})

    @app.websocket("/viser/tab/{tab}")
    async def viser_socket(ws: WebSocket, tab: str) -> None:
        if not TAB_RE.match(tab):
            await ws.close(code=1008)
            return
        await proxy(ws, console.port, console.proxy_secret, tab)

    if web is None:
        @app.get("/", include_in_schema=False)
        def no_page() -> JSONResponse:
            return JSONResponse({"detail": "the console page is not installed (hydroarm/web "
                                           "missing from the package)"}, status_code=404)
        return
    app.mount("/web", StaticFiles(directory=web), name="web")

    @app.get("/", include_in_schema=False)
    def index(request: Request):
        if not request.scope.get("state", {}).get("authorized", False):
            return HTMLResponse(LOGIN_PAGE, status_code=401)
        return FileResponse(web / "index.html", headers={"cache-control": "no-store"})


async def proxy(ws: WebSocket, port: int, secret: str, tab: str) -> None:
    """Pipe one browser websocket to viser's, both ways, until either side closes."""
    wanted = [Subprotocol(p) for p in ws.scope.get("subprotocols", [])]
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=wanted or None, max_size=None,
            compression=None, open_timeout=10,
            additional_headers={PROXY_HEADER: secret, TAB_HEADER: tab})
    except (OSError, websockets.WebSocketException, TimeoutError) as exc:
        log.error("3D view proxy: cannot reach viser on port %d: %s", port, exc)
        await ws.close(code=1011)
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def browser_to_viser() -> None:
        while True:
            try:
                msg = await ws.receive()
            except (WebSocketDisconnect, RuntimeError):
                return
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await upstream.send(data if data is not None else msg.get("text", ""))

    async def viser_to_browser() -> None:
        try:
            async for data in upstream:
                if isinstance(data, bytes):
                    await ws.send_bytes(data)
                else:
                    await ws.send_text(data)
        except (WebSocketDisconnect, RuntimeError, websockets.ConnectionClosed):
            return

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        with contextlib.suppress(Exception):  # the browser may be gone already
            await ws.close()
