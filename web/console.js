// The page around the 3D view: pushed state (server-sent events), the e-stop, the reset.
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
  listen();
}
init();
