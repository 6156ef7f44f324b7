// PaPRL's live viewer: draws the world in world coordinates, replays each episode's sampled
// trajectory at real speed (or faster), charts moving averages, and lists the objects. Data:
// /scene.json (fetched on every (re)connect) and the `episode` events of /events (SSE).
// The page's state is mirrored in <body data-*> attributes, which the browser test reads.
"use strict";

const WINDOW = 50;          // episodes in each moving average
const TRAILS = 5;           // earlier episodes drawn fading behind the current one
const QUEUE = 20;           // episodes waiting to be replayed when not following the newest
const HOLD_MS = 400;        // pause on an episode's last frame before the next one

const world = document.getElementById("world");
const wctx = world.getContext("2d");
const chart = document.getElementById("chart");
const cctx = chart.getContext("2d");
const body = document.body;
const $ = (id) => document.getElementById(id);

let scene = null;           // /scene.json
let source = null;          // EventSource
const history = [];         // {episode, reward, in_basket}
const trails = [];          // recent episodes, newest last
let queue = [];             // episodes waiting to be replayed
let current = null;         // {ep, started, finishedAt}
const objects = new Map();  // id -> {class, slot, model, trust, switches, action, seen}
let drawn = 0;
let dropped = 0;

function css(name) { return getComputedStyle(document.documentElement).getPropertyValue(name).trim(); }

// ---------- data ----------

async function loadScene() {
  try {
    const r = await fetch("/scene.json", { cache: "no-store" });
    if (!r.ok) throw new Error(r.status);
    scene = await r.json();
    $("scene-name").textContent = `scene ${scene.name} · seed ${scene.seed}`;
    for (const o of scene.objects) {
      const known = objects.get(o.id) || { switches: 0, model: "", trust: 0, action: [], seen: false };
      Object.assign(known, { class: o.class, slot: o.slot, state: o.state });
      if (!known.seen) { known.model = o.model_in_use; known.trust = o.trust_factor; }
      objects.set(o.id, known);
    }
    renderTable();
  } catch (e) {
    setTimeout(loadScene, 1000);
  }
}

function connect() {
  if (source) source.close();
  source = new EventSource("/events");
  source.onopen = () => {
    $("status").textContent = "live";
    $("status").className = "up";
    body.dataset.connected = "true";
    loadScene();  // the env may have restarted with another scene or membership
  };
  source.onerror = () => {
    $("status").textContent = "reconnecting…";
    $("status").className = "down";
    body.dataset.connected = "false";
    // EventSource retries by itself unless the server refused it outright.
    if (source.readyState === EventSource.CLOSED) setTimeout(connect, 1000);
  };
  source.addEventListener("episode", (e) => onEpisode(JSON.parse(e.data)));
}

function onEpisode(ep) {
  dropped += ep.dropped || 0;
  history.push({ episode: ep.episode, reward: ep.reward, in_basket: ep.in_basket });
  if (history.length > 5000) history.splice(0, history.length - 5000);
  const present = new Set(ep.objects.map((o) => o.id));
  for (const o of ep.objects) {
    const known = objects.get(o.id) || { switches: 0, model: "", trust: 0, action: [], seen: false };
    known.class = o.class;
    known.slot = o.slot;
    known.state = "active";
    if (o.acted) {
      if (known.seen && known.model && o.model_in_use && known.model !== o.model_in_use) known.switches += 1;
      known.model = o.model_in_use;
      known.trust = o.trust_factor;
      known.action = o.action;
      known.seen = true;
    }
    objects.set(o.id, known);
  }
  for (const id of ep.removed || []) objects.delete(id);
  for (const [id, o] of objects) if (o.seen && !present.has(id)) objects.delete(id);  // left at this boundary
  renderTable();
  renderChart();
  $("last").textContent =
    `episode ${ep.episode}: ${ep.outcome}, reward ${ep.reward.toFixed(3)}, ${ep.steps} steps` +
    (dropped ? ` · ${dropped} episodes not shown (the page fell behind)` : "");
  // Episodes sent without a trajectory (the world runs faster than the page could replay) count
  // in the chart and the table only.
  if (!ep.frames || !ep.frames.length) return;
  if ($("follow").checked) queue = [ep];
  else { queue.push(ep); if (queue.length > QUEUE) queue.shift(); }
}

// ---------- drawing the world ----------

function transform() {
  const s = Math.min(world.width / scene.width, world.height / scene.height);
  return { s, x: (x) => x * s, y: (y) => world.height - y * s };
}

function drawSceneStatic(t) {
  wctx.fillStyle = "#fff";
  wctx.fillRect(0, 0, world.width, world.height);
  wctx.strokeStyle = "#bbb";
  wctx.lineWidth = 1;
  wctx.strokeRect(t.x(0), t.y(scene.height), scene.width * t.s, scene.height * t.s);
  const [bx0, bx1, by0, by1] = scene.basket;
  wctx.fillStyle = css("--basket") + "55";
  wctx.fillRect(t.x(bx0), t.y(by1), (bx1 - bx0) * t.s, (by1 - by0) * t.s);
  wctx.strokeStyle = css("--basket");
  wctx.strokeRect(t.x(bx0), t.y(by1), (bx1 - bx0) * t.s, (by1 - by0) * t.s);
  const [sx0, sx1, sy0, sy1] = scene.spawn;
  wctx.setLineDash([4, 3]);
  wctx.strokeStyle = css("--spawn");
  wctx.strokeRect(t.x(sx0), t.y(sy1), Math.max(2, (sx1 - sx0) * t.s), Math.max(2, (sy1 - sy0) * t.s));
  wctx.setLineDash([]);
  wctx.strokeStyle = "#555";
  wctx.lineWidth = 3;
  for (const [ax, ay, bx, by] of scene.statics) {
    wctx.beginPath(); wctx.moveTo(t.x(ax), t.y(ay)); wctx.lineTo(t.x(bx), t.y(by)); wctx.stroke();
  }
}

// An object's attributes in a few characters: friction, elasticity, and the wall's angle or the
// arc's spin (what `action` sets; the slot's defaults when it did not act).
function attributes(cls, a) {
  if (!a || a.length < 3) return "";
  const last = cls === "arc-wall" ? `ω ${a[2].toFixed(0)}°/s` : `θ ${(a[2] * 180 / Math.PI).toFixed(0)}°`;
  return `f ${a[0].toFixed(2)} · e ${a[1].toFixed(2)} · ${last}`;
}

// One object of `cls` at slot `sl`, rotated by `angle`; dimmed when the slot is empty.
function drawObject(t, sl, cls, angle, label, empty, attrs) {
  wctx.save();
  wctx.globalAlpha = empty ? 0.25 : 1;
  wctx.setLineDash(empty ? [3, 3] : []);
  wctx.lineWidth = Math.max(2, scene.wall_thickness * t.s * 2);
  wctx.strokeStyle = cls === "arc-wall" ? css("--arc") : css("--wall");
  wctx.beginPath();
  if (cls === "arc-wall") {
    for (let i = 0; i <= 32; i++) {
      const a = Math.PI * (1 + i / 32) + angle;
      const px = sl.x + sl.size * Math.cos(a), py = sl.y + sl.size * Math.sin(a);
      if (i === 0) wctx.moveTo(t.x(px), t.y(py)); else wctx.lineTo(t.x(px), t.y(py));
    }
  } else {
    const h = sl.size / 2, c = Math.cos(angle), s = Math.sin(angle);
    wctx.moveTo(t.x(sl.x - h * c), t.y(sl.y - h * s));
    wctx.lineTo(t.x(sl.x + h * c), t.y(sl.y + h * s));
  }
  wctx.stroke();
  wctx.setLineDash([]);
  wctx.fillStyle = "#333";
  wctx.font = "11px system-ui, sans-serif";
  wctx.fillText(label, t.x(sl.x) + 6, t.y(sl.y) - 8);
  if (attrs) {
    wctx.fillStyle = "#666";
    wctx.fillText(attrs, t.x(sl.x) + 6, t.y(sl.y) + 16);
  }
  wctx.restore();
}

function trailPath(t, frames, upto) {
  wctx.beginPath();
  for (let i = 0; i < Math.min(frames.length, upto); i++) {
    const [x, y] = frames[i].ball;
    if (i === 0) wctx.moveTo(t.x(x), t.y(y)); else wctx.lineTo(t.x(x), t.y(y));
  }
  wctx.stroke();
}

// The frame index reached after `simS` seconds of the episode, and the ball there (interpolated).
function at(ep, simS) {
  const f = ep.frames;
  if (!f.length) return { i: 0, ball: null, angles: [] };
  let i = 0;
  while (i + 1 < f.length && f[i + 1].step * ep.step_s <= simS) i++;
  let ball = f[i].ball;
  if (i + 1 < f.length) {
    const t0 = f[i].step * ep.step_s, t1 = f[i + 1].step * ep.step_s;
    const u = Math.min(1, Math.max(0, (simS - t0) / Math.max(1e-9, t1 - t0)));
    ball = [ball[0] + u * (f[i + 1].ball[0] - ball[0]), ball[1] + u * (f[i + 1].ball[1] - ball[1])];
  }
  return { i: i + 1, ball, angles: f[i].angles, done: i + 1 >= f.length && simS >= f[f.length - 1].step * ep.step_s };
}

function drawWorld(now) {
  if (!scene) return;
  const t = transform();
  drawSceneStatic(t);
  // Which episode is on screen, and how far into it.
  if (!current && queue.length) startNext(now);
  if (current && current.finishedAt && now - current.finishedAt > HOLD_MS && queue.length) startNext(now);
  const ep = current ? current.ep : null;
  const speed = Number($("speed").value) || 1;
  const pos = ep ? at(ep, ((now - current.started) / 1000) * speed) : null;
  if (ep && pos.done && !current.finishedAt) current.finishedAt = now;
  // Slots: the episode's objects where they stood, the rest dimmed.
  const inEpisode = new Map();
  if (ep) ep.objects.forEach((o, k) => inEpisode.set(o.slot, { o, k }));
  for (const sl of scene.slots) {
    const hit = inEpisode.get(sl.slot);
    if (ep && hit) {
      const angle = pos.angles[hit.k] !== undefined ? pos.angles[hit.k] : 0;
      const acted = hit.o.acted ? hit.o.action : sl.default_action;
      drawObject(t, sl, hit.o.class, angle, `#${hit.o.id} ${hit.o.class}`, false, attributes(hit.o.class, acted));
    } else if (!ep && sl.object_id) {
      drawObject(t, sl, sl.class, sl.class === "rotating-wall" ? (sl.default_action[2] || 0) : 0, `#${sl.object_id} ${sl.class}`, false,
        attributes(sl.class, sl.default_action));
    } else {
      drawObject(t, sl, sl.class, sl.class === "rotating-wall" ? (sl.default_action[2] || 0) : 0, `slot ${sl.slot}`, true);
    }
  }
  // Trails of earlier episodes, fading; then the current one up to now, and the ball.
  wctx.lineWidth = 1.5;
  trails.forEach((old, n) => {
    if (ep && old === ep) return;
    wctx.strokeStyle = css("--ball");
    wctx.globalAlpha = 0.2 + 0.5 * (n / Math.max(1, trails.length));
    trailPath(t, old.frames, old.frames.length);
  });
  wctx.globalAlpha = 1;
  if (ep && pos.ball) {
    wctx.strokeStyle = css("--ball");
    wctx.lineWidth = 2;
    trailPath(t, ep.frames, pos.i);
    wctx.lineTo(t.x(pos.ball[0]), t.y(pos.ball[1]));
    wctx.stroke();
    wctx.fillStyle = css("--ball");
    wctx.beginPath();
    wctx.arc(t.x(pos.ball[0]), t.y(pos.ball[1]), Math.max(3, scene.ball_radius * t.s), 0, 2 * Math.PI);
    wctx.fill();
  }
}

function startNext(now) {
  const ep = queue.shift();
  current = { ep, started: now, finishedAt: null };
  trails.push(ep);
  if (trails.length > TRAILS + 1) trails.shift();
  drawn += 1;
  body.dataset.episode = String(ep.episode);
  body.dataset.episodesDrawn = String(drawn);
  $("episode-label").textContent = `showing episode ${ep.episode}`;
}

// Whether anything beyond the background is drawn: the share of non-white pixels.
function checkInk() {
  const img = wctx.getImageData(0, 0, world.width, world.height).data;
  let ink = 0;
  for (let i = 0; i < img.length; i += 16) if (img[i] < 240 || img[i + 1] < 240 || img[i + 2] < 240) ink++;
  const share = ink / (img.length / 16);
  body.dataset.ink = share.toFixed(4);
  body.dataset.canvasNonblank = String(share > 0.002);
}

// ---------- the chart and the table ----------

function movingAverages() {
  const out = [];
  let sumR = 0, sumB = 0;
  for (let i = 0; i < history.length; i++) {
    sumR += history[i].reward; sumB += history[i].in_basket ? 1 : 0;
    if (i >= WINDOW) { sumR -= history[i - WINDOW].reward; sumB -= history[i - WINDOW].in_basket ? 1 : 0; }
    const n = Math.min(i + 1, WINDOW);
    out.push({ episode: history[i].episode, reward: sumR / n, rate: sumB / n });
  }
  return out;
}

function renderChart() {
  const w = chart.width, h = chart.height, pad = 30;
  cctx.fillStyle = "#fff";
  cctx.fillRect(0, 0, w, h);
  cctx.strokeStyle = "#ccc";
  cctx.strokeRect(pad, 8, w - pad - 8, h - pad - 8);
  cctx.fillStyle = "#666";
  cctx.font = "11px system-ui, sans-serif";
  cctx.fillText("1", pad - 12, 14);
  cctx.fillText("0", pad - 12, h - pad);
  const ma = movingAverages();
  body.dataset.chartPoints = String(ma.length);
  if (!ma.length) return;
  const e0 = ma[0].episode, e1 = Math.max(e0 + 1, ma[ma.length - 1].episode);
  cctx.fillText(`episode ${e0}`, pad, h - 10);
  cctx.fillText(`${e1}`, w - 40, h - 10);
  const X = (e) => pad + ((e - e0) / (e1 - e0)) * (w - pad - 8);
  const Y = (v) => 8 + (1 - v) * (h - pad - 16);
  for (const [key, colour] of [["reward", css("--reward")], ["rate", css("--rate")]]) {
    cctx.strokeStyle = colour;
    cctx.lineWidth = 1.5;
    cctx.beginPath();
    ma.forEach((p, i) => (i ? cctx.lineTo(X(p.episode), Y(p[key])) : cctx.moveTo(X(p.episode), Y(p[key]))));
    cctx.stroke();
  }
}

function renderTable() {
  const tbody = document.querySelector("#objects tbody");
  const rows = [...objects.entries()].sort((a, b) => a[0] - b[0]).map(([id, o]) => {
    const tr = document.createElement("tr");
    const act = (o.action || []).map((v) => Number(v).toFixed(2)).join(", ");
    for (const v of [id, o.class, o.slot, o.model || "—", o.seen ? Number(o.trust).toFixed(2) : "—", o.switches, act || "—"]) {
      const td = document.createElement("td");
      td.textContent = String(v);
      tr.appendChild(td);
    }
    return tr;
  });
  tbody.replaceChildren(...rows);
  body.dataset.objects = String(objects.size);
}

// ---------- the loop ----------

let lastInk = 0;
function frame(now) {
  drawWorld(now);
  if (now - lastInk > 500) { checkInk(); lastInk = now; }
  requestAnimationFrame(frame);
}

connect();
renderChart();
requestAnimationFrame(frame);
