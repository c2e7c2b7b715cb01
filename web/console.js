// The page around the 3D view: status from GET /api/state, the e-stop on POST /api/estop.
"use strict";
const $ = (id) => document.getElementById(id);

async function post(path, body) {
  const r = await fetch(path, {method: "POST", headers: {"content-type": "application/json"},
                               body: body ? JSON.stringify(body) : null});
  return r.json();
}

function pill(el, text, ok) {
  el.textContent = text;
  el.classList.toggle("ok", ok === true);
  el.classList.toggle("bad", ok === false);
}

async function refresh() {
  try {
    const s = await (await fetch("/api/state")).json();
    $("robot").textContent = s.robot;
    pill($("controller"), s.controller_online ? "controller online" : "controller OFFLINE",
         s.controller_online);
    pill($("mode"), "mode " + s.mode, s.mode === "estop" ? false : undefined);
    pill($("rate"), `${s.measured_rate_hz.toFixed(0)} / ${s.rate_hz.toFixed(0)} Hz`,
         s.measured_rate_hz > 0.9 * s.rate_hz);
    const latched = s.estop.active;
    $("estop").classList.toggle("latched", latched);
    $("estop").textContent = latched ? "E-STOP LATCHED" : "E-STOP";
    $("banner").hidden = !latched && s.controller_online;
    $("banner").textContent = latched ? `E-stop latched (${s.estop.reason}). Reset to release.`
      : (!s.controller_online ? "Controller offline: the arm holds." : "");
    const c = await (await fetch("/api/console")).json();
    pill($("operator"), c.operator === null ? "no operator" : `operator: client #${c.operator}`);
  } catch (e) {
    pill($("controller"), "server unreachable", false);
  }
}

async function init() {
  const c = await (await fetch("/api/console")).json();
  $("viewer").src = `${location.protocol}//${location.hostname}:${c.viser_port}/`;
  $("estop").addEventListener("click", () => post("/api/estop", {reason: "console page"}).then(refresh));
  $("reset").addEventListener("click", () => post("/api/estop/reset").then(refresh));
  document.addEventListener("keydown", (e) => {
    if (e.code === "Space" && e.target === document.body) { e.preventDefault(); $("estop").click(); }
  });
  refresh();
  setInterval(refresh, 250);
}
init();
