"""The safety envelope in the console: keep-out zones drawn and edited, links coloured by their
clearance, the nearest pair drawn with its distance, refusals explained.

* Zones are translucent boxes, spheres and vertical cylinders (``/zones/<name>``); the selected
  one carries a gizmo (translation only). "Add a box at the tool", a drag of the gizmo and
  "Delete" each send the whole new scene through ``Dashboard.set_scene`` with the operator
  tab's lease, exactly as ``PUT /api/scene`` does: a client that is not the operator is
  refused like any other command, and the drawing snaps back to the stream's scene.
* Each body of the commanded arm gets an overlay (its own mesh, a hair larger, a child of the
  link's node so it moves with it), shown amber when the body is within ``AMBER_BAND`` of its
  margin to the ground or a zone, red at or inside the margin.
* The nearest pair (arm to ground or zone) is a line between its witness points, labelled
  with the distance; the panel says which bodies, how far, and the speed the guard allows.
* The newest refusal that names a collision (from any source: console, REST, scripts) is
  explained in the panel in words, and the zone it names flashes red.

Everything here runs on viser's event loop (see ``hydroarm.console``), computing on the
front's copy of the envelope (``Dashboard.envelope``, numpy: a few hundred microseconds, ten
times a second); calls to the stream run on the console's command thread.
"""

from __future__ import annotations

import logging
import re
import time

import numpy as np
import viser

from ..command import Code
from ..envelope import Scene
from ..envelope.kernel import BIG

log = logging.getLogger("hydroarm.console")

ZONE_COLOR = (120, 90, 210)  # violet: apart from the yellow links, the amber and the red
ZONE_OPACITY = 0.35
SELECTED_COLOR = (70, 40, 230)
FLASH_COLOR = (220, 30, 30)
AMBER = (255, 140, 0)
RED = (215, 20, 20)
OVERLAY_OPACITY = 0.85
#: A body closer than margin + this (m) to the ground or a zone is drawn amber.
AMBER_BAND = 0.15
#: How long a zone named by a refusal stays red (s).
FLASH_S = 3.0
NONE = "(none)"
COLLISION_CODES = (Code.COLLISION.value, Code.PATH_COLLISION.value,
                   Code.DEEPENS_VIOLATION.value)
_PAIR = re.compile(r"collision: (\S+) with (ground|zone '(.+?)') \((.+?)\) (at the target|on the "
                   r"way[^)]*)")


def explain(message: str) -> str:
    """A refusal's reason in an operator's words: which body, what, where, what to do."""
    m = _PAIR.search(message)
    if m is None:
        return message
    body, other, zone, detail, where = m.groups()
    what = "the ground" if other == "ground" else f"zone **{zone}**"
    if "from the start" in detail:
        advice = "it is already inside the margin: move it away from " + what
    elif where == "at the target":
        advice = "pick a target clear of " + what
    else:
        advice = "go round " + what + " (a target on the way first), or move the zone"
    return f"**Refused:** `{body}` would reach {what} {where} ({detail}); {advice}."


class ZonePanel:
    """The zone tools of one console (shared by every client)."""

    def __init__(self, console, meshes) -> None:
        self.console = console
        self.dashboard = console.dashboard
        self.arm = console.arm
        self.server: viser.ViserServer = console.server
        self._scene_version = -1
        self._scene = Scene()
        self._handles: dict[str, object] = {}
        self._selected: str | None = None
        self._dragging = False
        self._flash: tuple[str, float] | None = None
        self._events_seen = 0
        self._busy = False
        self._line_shown: np.ndarray | None = None
        self._q_shown: np.ndarray | None = None
        self._shown_key: tuple | None = None
        self.stats = {"edits": 0, "edits_refused": 0, "redraws": 0}
        g = self.server.gui
        with g.add_folder("Keep-out zones"):
            self.nearest_md = g.add_markdown("Nearest: …")
            self.refusal_md = g.add_markdown("")
            self.pick = g.add_dropdown("Zone", (NONE,), initial_value=NONE)
            self.size = g.add_slider("New box size (m)", min=0.1, max=1.5, step=0.05,
                                     initial_value=0.3)
            self.add_button = g.add_button("Add a box at the tool",
                                           hint="Operator only: a box around the tool, then "
                                                "drag it with its gizmo")
            self.delete_button = g.add_button("Delete the zone", color="red",
                                              hint="Operator only")
        s = self.server.scene
        self.gizmo = s.add_transform_controls("/zone_gizmo", scale=0.35, line_width=3.0,
                                              disable_rotations=True, depth_test=False,
                                              visible=False)
        self.line = s.add_line_segments("/nearest/line", np.zeros((1, 2, 3)), (200, 30, 30),
                                        thickness=0.012, visible=False)
        self.label = s.add_label("/nearest/label", "", visible=False)
        self._overlays = self._make_overlays(meshes)
        self.pick.on_update(self._on_pick)
        self.add_button.on_click(self._on_add)
        self.delete_button.on_click(self._on_delete)
        self.gizmo.on_update(self._on_gizmo)

    # -- drawing ------------------------------------------------------------------------------
    def _make_overlays(self, meshes) -> dict[str, viser.MeshHandle]:
        """One overlay per drawn body of the commanded arm, keyed by its envelope body name."""
        links, cylinders = meshes
        env = self.dashboard.envelope
        names = env.body_names if env is not None else ()
        s = self.server.scene
        out = {}

        def overlay(node: str, mesh) -> viser.MeshHandle:
            v = np.asarray(mesh.vertices) + 0.004 * np.asarray(mesh.vertex_normals)
            return s.add_mesh_simple(f"{node}/clearance", v, np.asarray(mesh.faces),
                                     color=AMBER, opacity=OVERLAY_OPACITY, visible=False)

        for k, m in enumerate(links):
            if k < len(names) and k > 0:
                out[names[k]] = overlay(f"/cmd/link{k}", m)
        for i, c in enumerate(cylinders):
            for part in ("barrel", "rod"):
                name = f"{c['name']}_{part}"
                if name in names:
                    out[name] = overlay(f"/cmd/cyl{i}/{part}", c[part])
        return out

    def _draw_scene(self, scene: Scene, version: int) -> None:
        """Zones as the stream has them (called when its scene version changes)."""
        s = self.server.scene
        wanted = {z.name: z for z in scene.zones}
        for name in list(self._handles):
            if name not in wanted:
                self._handles.pop(name).remove()
        for z in scene.zones:
            h = self._handles.pop(z.name, None)
            if h is not None:
                h.remove()
            node = f"/zones/{_node(z.name)}"
            color = SELECTED_COLOR if z.name == self._selected else ZONE_COLOR
            if z.shape == "box":
                h = s.add_box(node, color=color, dimensions=tuple(z.size),
                              opacity=ZONE_OPACITY, position=z.center, cast_shadow=False)
            elif z.shape == "sphere":
                h = s.add_icosphere(node, radius=z.radius, color=color, opacity=ZONE_OPACITY,
                                    position=z.center, cast_shadow=False)
            else:
                h = s.add_cylinder(node, radius=z.radius, height=z.height, color=color,
                                   opacity=ZONE_OPACITY, position=z.center, cast_shadow=False)
            self._handles[z.name] = h
        self._scene, self._scene_version = scene, version
        options = (NONE, *wanted)
        if self._selected not in wanted:
            self._selected = None
        self.pick.options = options
        if self.pick.value != (self._selected or NONE):
            self.pick.value = self._selected or NONE
        self._place_gizmo()
        self.stats["redraws"] += 1

    def _place_gizmo(self) -> None:
        if self._selected is None or self._dragging:
            self.gizmo.visible = self._selected is not None and self._dragging
            return
        z = self._scene.zone(self._selected)
        self.gizmo.position = z.center
        self.gizmo.visible = True

    def _color_zones(self) -> None:
        now = time.monotonic()
        flash = self._flash[0] if self._flash and now - self._flash[1] < FLASH_S else None
        for name, h in self._handles.items():
            color = (FLASH_COLOR if name == flash else
                     SELECTED_COLOR if name == self._selected else ZONE_COLOR)
            if tuple(h.color) != color:
                h.color = color

    # -- every few frames -----------------------------------------------------------------------
    def frame(self, st: dict, q_cmd: np.ndarray) -> None:
        """Follow the stream's scene; colour the links; draw the nearest pair; explain."""
        env = self.dashboard.envelope
        if env is None:
            return
        version = (st.get("clearance") or {}).get("scene_version", 0)
        if version != self.dashboard.known_scene_version and not self._busy:
            self._busy = True  # changed elsewhere (REST): fetch it off the loop
            self.console._background.submit(self._fetch_scene)
        if env.scene is not self._scene and not self._dragging:
            self._draw_scene(env.scene, self.dashboard.known_scene_version)
        self._show_clearance(env, st, q_cmd)
        self._show_refusal()
        self._color_zones()

    def _fetch_scene(self) -> None:
        """On the background thread: the stream's scene into the front's envelope."""
        try:
            self.dashboard.scene()
        except Exception:
            log.exception("could not fetch the scene")
        finally:
            self._busy = False

    def _show_clearance(self, env, st: dict, q_cmd: np.ndarray) -> None:
        key = (env, st.get("clearance", {}).get("speed_scale") if st.get("clearance") else None)
        if (self._q_shown is not None and self._shown_key == key
                and np.abs(q_cmd - self._q_shown).max() < 1e-5):
            return  # nothing moved, nothing changed: nothing to send
        self._q_shown, self._shown_key = np.array(q_cmd, dtype=float), key
        margin = self.dashboard.envelope_margin
        d = env.distances(q_cmd, influence=margin + AMBER_BAND + 1.0)[0]
        is_env = env.pair_is_environment & (d < 0.5 * BIG)
        per_body: dict[str, float] = {}
        for k in np.flatnonzero(is_env & (d < margin + AMBER_BAND)):
            body = env.pair_names[k][0]
            per_body[body] = min(per_body.get(body, np.inf), float(d[k]))
        for name, h in self._overlays.items():
            dist = per_body.get(name)
            visible = dist is not None
            if visible:
                color = RED if dist <= margin else AMBER
                if tuple(h.color) != color:
                    h.color = color
            if h.visible != visible:
                h.visible = visible
        rows = np.flatnonzero(is_env)
        if not len(rows):
            if self.line.visible:
                self.line.visible = self.label.visible = False
            self._say_nearest("Nearest: nothing within reach.")
            return
        k = int(rows[np.argmin(d[rows])])
        a, b = env.pair_names[k]
        dist = float(d[k])
        pa, pb = env.witness(q_cmd, k)
        shown = self._line_shown
        # Only what changed goes to the browser (a redraw costs a software-WebGL page a lot).
        if shown is None or np.abs(np.concatenate([pa, pb]) - shown).max() > 5e-4:
            self._line_shown = np.concatenate([pa, pb])
            self.line.points = np.array([[pa, pb]])
            color = RED if dist <= margin else AMBER if dist < margin + AMBER_BAND else \
                (60, 160, 90)
            self.line.colors = np.array([[color, color]], dtype=np.uint8)
            self.label.position = 0.5 * (pa + pb)
            self.label.text = f"{dist:.3f} m"
        if not self.line.visible:
            self.line.visible = self.label.visible = True
        c = st.get("clearance") or {}
        scale = c.get("speed_scale")
        speed = "" if scale is None else f" · speed allowed **{100 * scale:.0f} %**"
        limiting = c.get("limiting")
        if limiting:
            speed += f" (slowed by {limiting['body_a']} ↔ {limiting['body_b']})"
        inside = " · **INSIDE THE MARGIN**: only moves away are allowed" if dist < margin else ""
        self._say_nearest(f"Nearest: `{a}` ↔ {b}: **{dist:.3f} m** (margin {margin:.3f} m)"
                          f"{speed}{inside}")

    def _say_nearest(self, text: str) -> None:
        if self.nearest_md.content != text:
            self.nearest_md.content = text

    def _show_refusal(self) -> None:
        events = self.dashboard.events
        if events.total == self._events_seen:
            return
        self._events_seen = events.total
        for e in events.recent(10):
            if e.get("accepted") or e.get("code") not in COLLISION_CODES:
                continue
            text = explain(str(e.get("message", "")))
            if self.refusal_md.content != text:
                self.refusal_md.content = text
                m = _PAIR.search(str(e.get("message", "")))
                if m and m.group(3):
                    self._flash = (m.group(3), time.monotonic())
            break

    # -- editing (operator only: the dashboard refuses anyone else) ------------------------------
    async def _on_pick(self, event) -> None:
        if event.client_id is None:
            return
        value = event.target.value
        self._selected = None if value == NONE else value
        self._place_gizmo()
        self._color_zones()

    async def _on_add(self, event) -> None:
        q = np.asarray(self.dashboard.status["setpoint"]["joints"]["position"], dtype=float) \
            if self.dashboard.status and self.dashboard.status.get("setpoint") else \
            self.dashboard.target_joints()
        tool = self.arm.fk(q)[:3, 3]
        names = {z.name for z in self._scene.zones}
        n = 1
        while f"box{n}" in names:
            n += 1
        size = float(self.size.value)
        zone = {"name": f"box{n}", "box": {"center": [float(x) for x in tool],
                                          "size": [size, size, size]}}
        data = self._scene.to_dict()
        data["zones"].append(zone)
        if await self._send(event.client_id, data, f"Added box{n} at the tool."):
            self._selected = f"box{n}"

    async def _on_delete(self, event) -> None:
        name = self._selected
        if name is None:
            self.console.controls.say("Pick a zone to delete first.")
            return
        data = self._scene.to_dict()
        data["zones"] = [z for z in data["zones"] if z["name"] != name]
        if await self._send(event.client_id, data, f"Deleted {name}."):
            self._selected = None

    async def _on_gizmo(self, event) -> None:
        name = self._selected
        if name is None or name not in self._handles:
            return
        phase = getattr(event, "phase", "update")
        position = np.asarray(event.target.position, dtype=float)
        if phase == "start":
            self._dragging = True
            return
        self._handles[name].position = position  # the drawing follows the drag at once
        if phase != "end":
            return
        self._dragging = False
        data = self._scene.to_dict()
        for z in data["zones"]:
            if z["name"] == name:
                next(iter(v for k, v in z.items() if k != "name"))["center"] = position.tolist()
        await self._send(event.client_id, data, f"Moved {name}.")

    def move_zone(self, client_id: int | None, name: str, center, phase: str = "end") -> bool:
        """A gizmo drag of zone ``name`` as if from viser client ``client_id`` (any thread; for
        tests): the same path as a real drag's end. True if the stream took it."""
        import asyncio

        class _Event:
            def __init__(self):
                self.client_id = client_id
                self.phase = phase
                self.target = type("T", (), {"position": tuple(center)})()

        async def run() -> bool:
            self._selected = name
            before = self.dashboard.known_scene_version
            await self._on_gizmo(_Event())
            return self.dashboard.known_scene_version > before

        return asyncio.run_coroutine_threadsafe(run(), self.console._loop).result(10)

    async def _send(self, client_id: int | None, data: dict, ok_text: str) -> bool:
        c = self.console
        out = await c._off_loop(self.dashboard.set_scene, data, c._lease(client_id),
                                c._source(client_id))
        self.stats["edits"] += 1
        if out.accepted:
            c.controls.say(f"{ok_text} {out.message}.")
            self._draw_scene(self.dashboard.envelope.scene, out.version)
            return True
        self.stats["edits_refused"] += 1
        c.controls.say(f"Zone change refused: {out.message}.")
        self._draw_scene(self._scene, self._scene_version)  # back to the stream's scene
        return False


def _node(name: str) -> str:
    """A zone name as a scene-tree node name (no slashes)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"
