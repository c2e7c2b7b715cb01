// The page around the 3D view: pushed state (server-sent events), the e-stop, the reset, and
// the rate inputs (gamepad and keyboard, hold-to-run; see rate.js below in this file).
//
// The 3D view is served from this page's own origin (/viser/tab/<tab>/, proxied by the
// server), so the Space-bar e-stop works wherever the focus is, inside the view included.
"use strict";
const $ = (id) => document.getElementById(id);
const tab = (crypto.randomUUID ? crypto.randomUUID() :
             Array.from(crypto.getRandomValues(new Uint8Array(16)),
                        (b) => b.toString(16).padStart(2, "0")).join(""));
let estopPending = null;  // a failed e-stop being retried

function pill(el, text, ok) {
  el.textContent = text;
  el.classList.toggle("ok", ok === true);
  el.classList.toggle("bad", ok === false);
}

async function postJson(path, body) {
  const r = await fetch(path, {method: "POST", headers: {"content-type": "application/json"},
                               body: body ? JSON.stringify(body) : null,
                               credentials: "same-origin"});
  let data = null;
  try { data = await r.json(); } catch (e) { data = null; }
  return {ok: r.ok, status: r.status, data};
}

// -- the e-stop: loud when it fails, retried until it gets through ---------------------------
function estopFailed(why) {
  const box = $("estop-failed");
  box.hidden = false;
  box.textContent = `E-STOP REQUEST FAILED (${why}) — retrying. ` +
                    "Use the machine's hardwired emergency stop.";
  document.body.classList.add("estop-failing");
}

async function sendEstop() {
  try {
    const r = await postJson("/api/estop", {reason: "console page"});
    if (!r.ok) throw new Error(`HTTP ${r.status}`);
    estopPending = null;
    $("estop-failed").hidden = true;
    document.body.classList.remove("estop-failing");
    $("estop").classList.add("latched");
    $("estop").textContent = "E-STOP LATCHED";
  } catch (e) {
    estopFailed(e.message || String(e));
    if (!estopPending) estopPending = setInterval(sendEstop, 250);
    return;
  }
  if (estopPending) { clearInterval(estopPending); estopPending = null; }
}

function onKey(e) {
  if (e.code === "Space" && !e.repeat) {
    e.preventDefault();
    e.stopPropagation();
    sendEstop();
  }
}

function hookFrameKeys() {
  // Same origin: the view's own key events reach us (capture phase, before viser sees them).
  try {
    const w = $("viewer").contentWindow;
    w.addEventListener("keydown", onKey, true);
    w.addEventListener("keydown", onRateKey, true);
    w.addEventListener("keyup", onRateKey, true);
    w.addEventListener("blur", releaseKeys);
  } catch (e) {
    console.warn("cannot watch keys inside the 3D view", e);
  }
}

// -- pushed state -----------------------------------------------------------------------------
function show(s) {
  $("robot").textContent = s.robot;
  if (!s.stream_alive) {
    pill($("controller"), "STREAM DOWN", false);
  } else {
    pill($("controller"), s.controller_online ? "controller online" : "controller OFFLINE",
         s.controller_online);
  }
  pill($("mode"), "mode " + s.mode, s.mode === "estop" ? false : undefined);
  const rate = s.measured_rate_hz || 0;
  pill($("rate"), `${rate.toFixed(0)} / ${(s.rate_hz || 0).toFixed(0)} Hz`,
       rate > 0.9 * (s.rate_hz || 1));
  const holder = s.lease && s.lease.holder;
  const mine = holder && holder.startsWith(`console tab ${tab.slice(0, 8)}`);
  pill($("operator"), holder ? (mine ? "you are the operator" : `operator: ${holder}`)
                             : "no operator", mine ? true : undefined);
  const latched = s.estop && s.estop.active;
  if (!estopPending) {
    $("estop").classList.toggle("latched", latched);
    $("estop").textContent = latched ? "E-STOP LATCHED" : "E-STOP";
  }
  let msg = "";
  const others = (s.other_controllers || []).join(", ");
  if (!s.stream_alive) msg = `The setpoint stream is down (${s.stream_down}): nothing can be commanded.`;
  else if (s.standby) msg = `Standby: dashboard ${s.active_dashboard} drives this robot; this one takes over when it is gone.`;
  else if (!s.controller_online && others) msg = `Controller offline: a controller for ${others} is online; this dashboard drives ${s.robot}.`;
  else if (latched) msg = `E-stop latched (${s.estop.reason}, by ${s.estop.source}). Reset to release.`;
  else if (!s.controller_online) msg = "Controller offline: the arm holds.";
  $("banner").hidden = !msg;
  $("banner").textContent = msg;
}

function listen() {
  const es = new EventSource("/api/state/stream");
  es.addEventListener("state", (ev) => {
    pill($("link"), "live", true);
    show(JSON.parse(ev.data));
  });
  es.onerror = () => pill($("link"), "server unreachable", false);
}

async function reset() {
  const r = await postJson(`/api/console/tab/${tab}/reset`);
  if (!r.ok) {
    $("banner").hidden = false;
    $("banner").textContent = "Reset refused: " + ((r.data && r.data.reason) ||
                                                   `HTTP ${r.status}`);
  }
}

function init() {
  const viewer = $("viewer");
  viewer.addEventListener("load", hookFrameKeys);
  viewer.src = `/viser/tab/${tab}/`;
  $("estop").addEventListener("click", sendEstop);
  $("reset").addEventListener("click", reset);
  document.addEventListener("keydown", onKey, true);
  document.addEventListener("keydown", onRateKey, true);
  document.addEventListener("keyup", onRateKey, true);
  window.addEventListener("blur", releaseKeys);
  listen();
  startRate();
}

// -- rate control: fly the tool (hold-to-run) ---------------------------------------------------
// While the enable is held (a shoulder button, or Shift) the page sends the Zenoh key's JSON
// (command/twist) ~50 times a second to /api/console/tab/<tab>/rate/twist; the console adds this
// tab's lease. Released: one enable=false, then nothing (the server's dead-man stops the arm
// anyway if messages stop). Speeds: stick deflection x the rate panel's full scale x its speed
// share (the settings come back with every reply).
const RATE_PERIOD_MS = 20;
const DEADZONE = 0.12;
const KEYS = {  // e.code -> [component, sign]; components 0-2 linear, 3-5 angular, 6 elbow
  KeyW: [0, 1], KeyS: [0, -1], KeyA: [1, 1], KeyD: [1, -1], KeyR: [2, 1], KeyF: [2, -1],
  KeyQ: [5, 1], KeyE: [5, -1], KeyT: [6, 1], KeyG: [6, -1],
};
const held = new Set();
const rate = {settings: null, seq: 0, running: false, inFlight: 0, sent: 0, refused: null,
              shown: null};

function isTyping(e) {
  const t = e.target;
  return t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable);
}

function onRateKey(e) {
  const rateKey = e.code === "ShiftLeft" || e.code === "ShiftRight" || e.code in KEYS;
  if (!rateKey) return;
  if (e.type === "keyup") { held.delete(e.code); return; }
  if (isTyping(e)) return;  // typing into a box never drives the arm
  held.add(e.code);
  if (e.code in KEYS && e.shiftKey) e.preventDefault();  // not viser's shortcuts
}

function releaseKeys() { held.clear(); }

function dead(v) { return Math.abs(v) < DEADZONE ? 0 : v; }

function gamepad() {
  // The first pad in the standard mapping (or any pad): its axes and buttons.
  const pads = navigator.getGamepads ? Array.from(navigator.getGamepads()) : [];
  return pads.find((p) => p && p.connected && p.mapping === "standard") ||
         pads.find((p) => p && p.connected) || null;
}

function readInputs() {
  // [enable, unit command (7): vx vy vz wx wy wz elbow]
  const u = [0, 0, 0, 0, 0, 0, 0];
  let enable = held.has("ShiftLeft") || held.has("ShiftRight");
  if (enable) {
    for (const code of held) {
      if (code in KEYS) { const [k, s] = KEYS[code]; u[k] += s; }
    }
  }
  const pad = gamepad();
  if (pad) {
    const b = (i) => pad.buttons[i] || {pressed: false, value: 0};
    const a = (i) => dead(pad.axes[i] || 0);
    if (b(4).pressed || b(5).pressed) {
      enable = true;
      u[0] += -a(1);  // left stick up: +x
      u[1] += -a(0);  // left stick right: -y
      u[2] += -a(3);  // right stick up: +z
      u[5] += -a(2);  // right stick right: yaw clockwise (-z rotation)
      u[6] += b(7).value - b(6).value;  // right trigger: elbow up; left: down
    }
  }
  return [enable, u.map((v) => Math.max(-1, Math.min(1, v)))];
}

function twistOf(u, enable) {
  const s = rate.settings || {max_linear: 0.05, max_angular: 0.1, max_elbow: 0.02,
                              frame: "base", elbow: null, redundant: false};
  const msg = {schema: 1, seq: ++rate.seq, stamp_ns: Date.now() * 1e6, enable,
               frame: s.frame || "base",
               linear: [u[0] * s.max_linear, u[1] * s.max_linear, u[2] * s.max_linear],
               angular: [u[3] * s.max_angular, u[4] * s.max_angular, u[5] * s.max_angular]};
  if (s.redundant) {
    msg.elbow = s.elbow || "hold";
    msg.elbow_rate = msg.elbow === "hold" ? u[6] * s.max_elbow : 0;
  }
  return msg;
}

async function sendRate(msg) {
  rate.inFlight += 1;
  rate.sent += 1;
  try {
    const r = await postJson(`/api/console/tab/${tab}/rate/twist`, msg);
    if (r.data && r.data.settings) rate.settings = r.data.settings;
    rate.refused = r.ok ? null : ((r.data && r.data.reason) || `HTTP ${r.status}`);
  } catch (e) {
    rate.refused = e.message || String(e);
  } finally {
    rate.inFlight -= 1;
  }
}

function showStick(enable) {
  // only when it changes: this runs 50 times a second, and the page's thread is shared with
  // the 3D view
  const text = rate.refused && enable ? "stick refused: " + rate.refused
                                      : (enable ? "stick RUN" : "stick idle");
  if (text === rate.shown) return;
  rate.shown = text;
  const el = $("stick");
  if (el) pill(el, text, rate.refused && enable ? false : (enable ? true : undefined));
}

function rateTick() {
  const [enable, u] = readInputs();
  if (enable) {
    if (rate.inFlight < 3) sendRate(twistOf(u, true));  // (a slow reply must not pile up)
    rate.running = true;
  } else if (rate.running) {
    rate.running = false;
    sendRate(twistOf([0, 0, 0, 0, 0, 0, 0], false));  // released: stop now
  }
  showStick(enable);
}

async function startRate() {
  try {
    const r = await fetch("/api/console/rate", {credentials: "same-origin"});
    if (r.ok) rate.settings = await r.json();
  } catch (e) { /* the first reply brings them */ }
  setInterval(rateTick, RATE_PERIOD_MS);
}
window.hydroarmRate = rate;  // for tests and the curious: what the stick sent
init();
