// slfmd live view: status polling, the event stream (read with fetch so that a bearer token can be
// sent), projections of the newest volume, start/stop. No external scripts; served from the binary.
"use strict";

const $ = (id) => document.getElementById(id);
const api = "/api/v1";
const view = {            // also read by the browser test
  lastVolumeId: 0,        // newest volume announced by the event stream
  shownVolumeId: 0,       // volume whose three projections are on screen
  eventsSeen: 0,
  state: "unknown",
  streamOpen: false,
};
window.slfmView = view;

// ---- token: from the URL fragment (never sent to the server), kept for this tab only ----
(function takeTokenFromFragment() {
  const m = location.hash.match(/token=([0-9a-fA-F]{16,64})/);
  if (m) {
    sessionStorage.setItem("slfm-token", m[1]);
    history.replaceState(null, "", location.pathname + location.search);
  }
  $("token").value = sessionStorage.getItem("slfm-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("slfm-token", $("token").value.trim()));
})();

function headers(extra) {
  const h = Object.assign({}, extra || {});
  const t = $("token").value.trim();
  if (t) h["Authorization"] = "Bearer " + t;
  return h;
}

async function getJSON(path) {
  const r = await fetch(api + path, { headers: headers(), cache: "no-store" });
  const body = await r.json();
  if (!r.ok) throw new Error(body.error ? body.error.message : r.statusText);
  return body;
}

function say(text) { $("message").textContent = text || ""; }

// ---- actions ----
async function action(path, body) {
  const r = await fetch(api + path, {
    method: "POST",
    headers: headers({ "Content-Type": "application/json" }),
    body: JSON.stringify(body || {}),
  });
  const reply = await r.json().catch(() => ({}));
  if (!r.ok) {
    const e = reply.error || {};
    say((r.status === 401 || r.status === 403) ? "Not allowed: " + (e.message || r.status) + " (set the access token)"
                                               : (e.message || ("HTTP " + r.status)));
    if (r.status === 401 || r.status === 403) $("token-box").open = true;
    return null;
  }
  say("");
  showStatus(reply);
  return reply;
}

$("start").addEventListener("click", () => {
  const req = { mode: $("mode").value, record: $("record").checked };
  const it = parseInt($("rl-iterations").value, 10);
  if (req.mode !== "serenet" && it >= 1) req.rl_iterations = it;
  action("/acquisition/start", req);
});
$("stop").addEventListener("click", () => action("/acquisition/stop", {}));

// ---- status ----
function fmt(x) { return (typeof x === "number") ? (Math.abs(x) >= 100 ? x.toFixed(0) : x.toFixed(2)) : String(x); }

function showStatus(s) {
  view.state = s.state;
  const badge = $("state");
  badge.textContent = s.state;
  badge.dataset.state = s.state;
  $("version").textContent = "slfmd " + s.version + (s.simulated ? " (simulated rig)" : "") + " · " + s.optics_preset;
  const busy = s.state === "starting" || s.state === "acquiring" || s.state === "stopping";
  $("start").disabled = busy;
  $("stop").disabled = !(s.state === "starting" || s.state === "acquiring");
  const ring = s.ring || {};
  const slots = ring.slots || 1;
  $("ring-fill").style.width = (100 * (ring.fill || 0) / slots) + "%";
  $("ring-max").style.left = (100 * (ring.max_fill || 0) / slots) + "%";
  $("ring-text").textContent = (ring.fill || 0) + " / " + slots + " (max " + (ring.max_fill || 0) + ")";
  const lat = $("latency").tBodies[0];
  lat.textContent = "";
  for (const [stage, l] of Object.entries(s.latency_ms || {})) {
    const tr = lat.insertRow();
    if (stage.startsWith("reconstruct_")) tr.className = "mode-row";
    for (const v of [stage.replace("reconstruct_", "reconstruct · "), fmt(l.p50), fmt(l.p99), l.count]) tr.insertCell().textContent = v;
  }
  const cnt = $("counters").tBodies[0];
  cnt.textContent = "";
  const add = (k, v) => { const tr = cnt.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v; };
  for (const [k, v] of Object.entries(s.counters || {})) {
    if (v !== null && typeof v === "object") for (const [r, n] of Object.entries(v)) add(k + " (" + r + ")", n);
    else add(k, v);
  }
  add("uptime s", fmt(s.uptime_s));
  if (s.last_volume_id > view.lastVolumeId) { view.lastVolumeId = s.last_volume_id; scheduleProjections(); }
}

async function pollStatus() {
  try { showStatus(await getJSON("/status")); } catch (e) { say("status: " + e.message); }
}

// ---- images ----
// Decodes the new picture off-screen and only then swaps it in: no flicker, and the element always
// shows a complete image.
async function loadImage(img, url) {
  const r = await fetch(url, { headers: headers() });
  if (!r.ok) return null;
  const next = new Image();
  next.src = URL.createObjectURL(await r.blob());
  try { await next.decode(); } catch (e) { URL.revokeObjectURL(next.src); return null; }
  const old = img.src;
  img.src = next.src;
  await img.decode().catch(() => {});
  if (old.startsWith("blob:")) URL.revokeObjectURL(old);
  return r;
}

let projecting = false, projectAgain = false;
const volumes = new Map();   // id -> index entry (shape, voxel size)

async function volumeEntry(id) {
  if (!volumes.has(id)) {
    const idx = await getJSON("/volumes?since=" + (id - 1) + "&limit=1");
    for (const v of idx.volumes) volumes.set(v.id, v);
    if (volumes.size > 64) volumes.delete(volumes.keys().next().value);
  }
  return volumes.get(id);
}

async function showProjections() {
  const id = view.lastVolumeId;
  if (!id) return;
  const v = await volumeEntry(id).catch(() => null);
  if (!v) return;
  const [nz, ny, nx] = v.shape, [vz, vy, vx] = v.voxel_um;
  const scale = 300 / Math.max(nx * vx, ny * vy);   // screen pixels per micrometre, true aspect
  const size = { xy: [nx * vx, ny * vy], xz: [nx * vx, nz * vz], yz: [ny * vy, nz * vz] };
  const q = "&lo=" + $("lo").value + "&hi=" + $("hi").value;
  let last = null;
  for (const axis of ["xy", "xz", "yz"]) {
    const img = $("mip-" + axis);
    img.style.width = Math.max(32, size[axis][0] * scale) + "px";
    img.style.height = Math.max(32, size[axis][1] * scale) + "px";
    last = await loadImage(img, api + "/volumes/" + id + "/mip.png?axis=" + axis + q) || last;
    img.dataset.volumeId = id;
  }
  if (last) {
    const range = (last.headers.get("X-Slfm-Display-Range") || "").split(" ").map(Number);
    if (range.length === 2) $("display-range").textContent = "shown range " + range[0].toPrecision(4) + " – " + range[1].toPrecision(4);
  }
  view.shownVolumeId = id;
  $("volume-caption").textContent = "#" + id + " · " + v.mode + " · " + nz + "×" + ny + "×" + nx +
                                   " · " + v.latency_ms.toFixed(1) + " ms";
}

async function scheduleProjections() {
  if (projecting) { projectAgain = true; return; }
  projecting = true;
  try {
    do { projectAgain = false; await showProjections(); } while (projectAgain);
  } finally { projecting = false; }
}

for (const id of ["lo", "hi"]) {
  $(id).addEventListener("input", () => { $(id + "-value").textContent = $(id).value; });
  $(id).addEventListener("change", () => { view.shownVolumeId = 0; scheduleProjections(); });
}

let lastFrameAt = 0;
async function refreshFrame() {
  if (view.state !== "acquiring" || performance.now() - lastFrameAt < 1000) return;
  lastFrameAt = performance.now();
  const r = await loadImage($("frame"), api + "/frames/latest.png?max_side=512").catch(() => null);
  if (r) {
    const [id, scan] = (r.headers.get("X-Slfm-Frame") || "? ?").split(" ");
    $("frame-caption").textContent = "frame " + id + " · scan position " + scan;
  }
}

// ---- the event stream, parsed from a fetch body (EventSource cannot send a token) ----
function logEvent(type, data) {
  const li = document.createElement("li");
  li.textContent = new Date().toLocaleTimeString() + " " + type + " " + JSON.stringify(data);
  const list = $("events");
  list.prepend(li);
  while (list.children.length > 30) list.lastChild.remove();
}

function handleEvent(type, data) {
  view.eventsSeen++;
  if (type === "volume-ready") {
    if (data.id > view.lastVolumeId) { view.lastVolumeId = data.id; scheduleProjections(); }
    refreshFrame();
  } else if (type === "state-change") {
    logEvent(type, data);
    pollStatus();
  } else if (type === "error") {
    logEvent(type, data);
    say("error: " + data.message);
  }
}

let lastEventId = 0;
async function eventStream() {
  for (;;) {
    try {
      const h = headers({ Accept: "text/event-stream" });
      if (lastEventId) h["Last-Event-ID"] = String(lastEventId);
      const r = await fetch(api + "/events", { headers: h, cache: "no-store" });
      if (!r.ok) throw new Error("HTTP " + r.status);
      view.streamOpen = true;
      $("stream").dataset.ok = "true";
      $("stream").textContent = "events: live";
      const reader = r.body.getReader();
      const dec = new TextDecoder();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += dec.decode(value, { stream: true });
        let end;
        while ((end = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, end);
          buf = buf.slice(end + 2);
          let type = "message", data = "", id = null;
          for (const line of block.split("\n")) {
            if (line.startsWith(":")) continue;
            const k = line.indexOf(":");
            const field = k < 0 ? line : line.slice(0, k);
            const val = k < 0 ? "" : line.slice(k + 1).replace(/^ /, "");
            if (field === "event") type = val;
            else if (field === "data") data += (data ? "\n" : "") + val;
            else if (field === "id") id = val;
          }
          if (id !== null) lastEventId = parseInt(id, 10) || lastEventId;
          if (data) { try { handleEvent(type, JSON.parse(data)); } catch (e) { /* not JSON: ignore */ } }
        }
      }
    } catch (e) {
      /* reconnect below */
    }
    view.streamOpen = false;
    $("stream").dataset.ok = "false";
    $("stream").textContent = "events: reconnecting";
    await new Promise((res) => setTimeout(res, 2000));
  }
}

// ---- the measured speed/accuracy table (GET /modes, issue 9) ----
async function loadModes() {
  let t;
  try { t = await getJSON("/modes"); } catch (e) { $("modes-caption").textContent = "not measured"; return; }
  const body = $("modes-table").tBodies[0];
  body.textContent = "";
  const pick = t.auto ? t.auto.pick : null;
  for (const m of t.modes || []) {
    const tr = body.insertRow();
    tr.className = "trade-row" + (m.name === pick ? " auto-pick" : "");
    const q = m.quality || {};
    // Rows measured on moving samples (motion correction off/on) are shown, never the auto pick.
    for (const v of [m.name, (m.family || "") + (m.moving ? " (moving samples)" : ""), m.latency_ms === null || m.latency_ms === undefined ? "–" : fmt(m.latency_ms),
                     q.ms_ssim === undefined ? "–" : q.ms_ssim.toFixed(4), q.psnr_db === undefined ? "–" : fmt(q.psnr_db),
                     m.pareto ? "yes" : ""]) tr.insertCell().textContent = v;
  }
  $("modes-caption").textContent = t.measured ? (t.preset || "") + (t.model_trained === false ? " · untrained model" : "") : "not measured";
  $("modes-auto").textContent = t.auto ? "auto: " + (pick || "none") + " for MS-SSIM ≥ " + t.auto.target_ms_ssim +
    (t.auto.met ? "" : " (no mode meets it: the best one)") : "";
}

loadModes();
setInterval(loadModes, 30000);
pollStatus();
setInterval(pollStatus, 1000);
setInterval(refreshFrame, 2000);
eventStream();
