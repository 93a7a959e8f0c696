// skylane web map: the ground's live picture (or a recorded run) on canvas 2-D.
// Hand-written, no library, nothing fetched but this server's /api/* (and base-map tiles
// only when the scene names a tile server). window.skylane exposes the page's state to
// the browser tests and the benchmark.
"use strict";

const COLOURS = {
  WAITING: "#7f9cc2", ENTERING: "#f0b84a", FOLLOWING: "#3fcf7a", TRANSITION: "#b58cff",
  FAILSAFE: "#ff5a52", EXITED: "#6b7580",
};
const OTHER = "#e6e6e6";
const TRAIL = 25; // positions kept per aircraft (5 s at 5 Hz)
const TRAIL_JUMP_M = 60; // farther than this between two frames: not drawn as flown
const LATE_S = 1.5; // no frame for this long: the data is late
const token = new URLSearchParams(location.search).get("token");

function api(path) {
  return token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path;
}

const S = {
  scene: null, frame: null, aircraft: new Map(), alerts: [], alertKeys: new Set(),
  selected: null, selectedLink: null, hover: null, conn: "lost", lastFrameMs: 0,
  view: { cx: 0, cy: 0, scale: 1 }, fitted: false, dirty: true, drawnLinks: [],
  stats: { drawMs: [], applyMs: [], frames: 0 }, cols: {}, replay: null, tiles: new Map(),
  source: null,
};
window.skylane = S;

const $ = (id) => document.getElementById(id);
const plan = $("plan"), side = $("side"), section = $("section");

// ------------------------------------------------------------------------ data in
async function loadScene() {
  const r = await fetch(api("api/scene"), { cache: "no-store" });
  if (!r.ok) throw new Error(`scene: HTTP ${r.status}`);
  S.scene = await r.json();
  $("network").textContent = `${S.scene.network} · ${S.scene.links.length} links` +
    (S.scene.mode === "replay" ? " · replay" : "");
  if (!S.selectedLink || !S.scene.links.some((l) => l.id === S.selectedLink)) {
    S.selectedLink = S.scene.links.length ? S.scene.links[0].id : null;
  }
  S.linkById = new Map(S.scene.links.map((l) => [l.id, l]));
  if (!S.fitted) fit();
  S.dirty = true;
}

function applyFrame(frame, trails) {
  const t0 = performance.now();
  const cols = {};
  frame.aircraft_columns.forEach((c, i) => { cols[c] = i; });
  S.cols = cols;
  const seen = new Set();
  const now = Date.now();
  for (const row of frame.aircraft) {
    const id = row[cols.id];
    seen.add(id);
    let a = S.aircraft.get(id);
    if (!a) {
      a = { id, trail: [], firstSeenMs: now };
      S.aircraft.set(id, a);
    }
    a.row = row;
    a.x = row[cols.x_m]; a.y = row[cols.y_m]; a.z = row[cols.z_m];
    a.vx = row[cols.vx_mps]; a.vy = row[cols.vy_mps]; a.vz = row[cols.vz_mps];
    a.state = row[cols.state]; a.mode = row[cols.mode]; a.link = row[cols.link];
    a.speed = row[cols.speed_mps]; a.nn = row[cols.nn_m]; a.age = row[cols.age_s];
    a.stale = row[cols.stale]; a.authorised = row[cols.authorised]; a.inside = row[cols.inside];
    a.rogue = a.inside && !a.authorised && !a.stale;
    if (!trails) {
      const last = a.trail[a.trail.length - 1];
      if (!last || last[0] !== a.x || last[1] !== a.y) {
        a.trail.push([a.x, a.y]);
        if (a.trail.length > TRAIL) a.trail.shift();
      }
    }
  }
  for (const id of [...S.aircraft.keys()]) if (!seen.has(id)) S.aircraft.delete(id);
  if (trails) for (const [id, tr] of trails) { const a = S.aircraft.get(id); if (a) a.trail = tr; }
  for (const al of frame.alerts) {
    const key = `${al.t_unix_s}|${al.kind}|${al.vehicle}`;
    if (S.alertKeys.has(key)) continue;
    S.alertKeys.add(key);
    S.alerts.push({ ...al, key, shownMs: now });
  }
  S.alerts.sort((a, b) => b.t_unix_s - a.t_unix_s);
  if (S.alerts.length > 300) {
    for (const old of S.alerts.splice(300)) S.alertKeys.delete(old.key);
  }
  S.frame = frame;
  S.stats.frames += 1;
  renderPanels();
  S.dirty = true;
  S.stats.applyMs.push(performance.now() - t0);
  if (S.stats.applyMs.length > 5000) S.stats.applyMs.shift();
}

function setConn(state, text) {
  S.conn = state;
  const el = $("conn");
  el.className = state;
  el.textContent = text;
}

function connect() {
  if (S.source) S.source.close();
  const es = new EventSource(api("api/events"));
  S.source = es;
  es.addEventListener("frame", (ev) => {
    const frame = JSON.parse(ev.data);
    if (S.conn !== "live" || (S.frame && frame.seq < S.frame.seq)) {
      // (re)connected, maybe to a restarted ground: its network may have changed
      loadScene().catch(() => {});
    }
    S.lastFrameMs = Date.now();
    setConn("live", "live");
    applyFrame(frame);
  });
  es.onerror = () => {
    setConn("lost", "reconnecting…");
    if (es.readyState === EventSource.CLOSED) setTimeout(connect, 1000);
  };
}

setInterval(() => {
  if (S.scene && S.scene.mode === "replay") return;
  if (S.conn === "live" && Date.now() - S.lastFrameMs > LATE_S * 1000) {
    setConn("late", `late ${((Date.now() - S.lastFrameMs) / 1000).toFixed(1)} s`);
  } else if (S.conn === "late") {
    const late = (Date.now() - S.lastFrameMs) / 1000;
    if (late > 10) { setConn("lost", "reconnecting…"); connect(); }
    else $("conn").textContent = `late ${late.toFixed(1)} s`;
  }
}, 250);

// ------------------------------------------------------------------------ replay
async function startReplay() {
  const r = await fetch(api("api/recording"), { cache: "no-store" });
  if (!r.ok) throw new Error(`recording: HTTP ${r.status}`);
  const frames = await r.json();
  const t0 = S.scene.epoch_unix_s != null ? S.scene.epoch_unix_s : (frames.length ? frames[0].t_unix_s : 0);
  const end = frames.length ? frames[frames.length - 1].t_unix_s - t0 : 0;
  S.replay = { frames, t0, t: 0, playing: false, speed: 1, index: -1, end };
  $("replay").hidden = false;
  const slider = $("slider");
  slider.max = end.toFixed(1);
  slider.addEventListener("input", () => { seek(parseFloat(slider.value)); });
  $("play").addEventListener("click", () => {
    S.replay.playing = !S.replay.playing;
    if (S.replay.playing && S.replay.t >= S.replay.end) seek(0);
    $("play").textContent = S.replay.playing ? "pause" : "play";
  });
  $("speed").addEventListener("change", (e) => { S.replay.speed = parseFloat(e.target.value); });
  setConn("live", "replay");
  seek(0);
}

function frameIndexAt(t_s) {
  const fr = S.replay.frames, target = S.replay.t0 + t_s;
  let lo = 0, hi = fr.length - 1, best = 0;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (fr[mid].t_unix_s <= target + 1e-6) { best = mid; lo = mid + 1; } else hi = mid - 1;
  }
  return best;
}

function seek(t_s) {
  const R = S.replay;
  R.t = Math.max(0, Math.min(R.end, t_s));
  $("slider").value = R.t.toFixed(1);
  $("replay-time").textContent = `${R.t.toFixed(1)} s`;
  if (!R.frames.length) return;
  const i = frameIndexAt(R.t);
  if (i === R.index) return;
  R.index = i;
  const trails = new Map();
  for (let k = Math.max(0, i - TRAIL + 1); k <= i; k++) {
    const f = R.frames[k];
    const ci = f.aircraft_columns.indexOf("id"), cx = f.aircraft_columns.indexOf("x_m");
    for (const row of f.aircraft) {
      const id = row[ci];
      if (!trails.has(id)) trails.set(id, []);
      trails.get(id).push([row[cx], row[cx + 1]]);
    }
  }
  applyFrame(R.frames[i], trails);
}
S.seek = (t) => seek(t);

let lastRaf = performance.now();
function tick(now) {
  S.ticks = (S.ticks || 0) + 1;
  const dt = (now - lastRaf) / 1000;
  lastRaf = now;
  if (S.replay && S.replay.playing) {
    seek(S.replay.t + dt * S.replay.speed);
    if (S.replay.t >= S.replay.end) { S.replay.playing = false; $("play").textContent = "play"; }
  }
  if (S.dirty && S.scene) {
    const t0 = performance.now();
    drawAll();
    S.stats.drawMs.push(performance.now() - t0);
    if (S.stats.drawMs.length > 5000) S.stats.drawMs.shift();
    S.dirty = false;
  }
  requestAnimationFrame(tick);
}

// ------------------------------------------------------------------------ plan view
function sizeCanvas(c) {
  const r = c.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w: r.width, h: r.height };
}

function bounds() {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const l of S.scene.links) for (const [x, y] of l.tube) {
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  if (!isFinite(x0)) return [-500, -500, 500, 500];
  return [x0, y0, x1, y1];
}

function fit() {
  const [x0, y0, x1, y1] = bounds();
  const r = plan.getBoundingClientRect();
  const w = Math.max(r.width, 100), h = Math.max(r.height, 100);
  S.view.cx = (x0 + x1) / 2; S.view.cy = (y0 + y1) / 2;
  S.view.scale = 0.9 * Math.min(w / Math.max(x1 - x0, 50), h / Math.max(y1 - y0, 50));
  S.fitted = true;
}

function toScreen(x, y, w, h) {
  const v = S.view;
  return [w / 2 + (x - v.cx) * v.scale, h / 2 - (y - v.cy) * v.scale];
}
S.toScreen = (x, y) => {
  const r = plan.getBoundingClientRect();
  const [sx, sy] = toScreen(x, y, r.width, r.height);
  return [sx + r.left, sy + r.top];
};

function polygon(ctx, pts, w, h, close = true) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => {
    const [sx, sy] = toScreen(x, y, w, h);
    if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
  });
  if (close) ctx.closePath();
}

function drawTiles(ctx, w, h) {
  const tpl = S.scene.tiles;
  if (!tpl) return;
  const o = S.scene.origin, R = 6378137;
  const lat0 = (o.lat_deg * Math.PI) / 180;
  const mpp = 1 / S.view.scale;
  const z = Math.max(0, Math.min(19, Math.round(Math.log2((156543.03 * Math.cos(lat0)) / mpp))));
  const n = 2 ** z;
  const toLatLon = (x, y) => [o.lat_deg + (y / R) * 180 / Math.PI,
    o.lon_deg + (x / (R * Math.cos(lat0))) * 180 / Math.PI];
  const tileXY = (lat, lon) => {
    const la = (lat * Math.PI) / 180;
    return [((lon + 180) / 360) * n, ((1 - Math.log(Math.tan(la) + 1 / Math.cos(la)) / Math.PI) / 2) * n];
  };
  const tileCorner = (tx, ty) => {
    const lon = (tx / n) * 360 - 180;
    const lat = (Math.atan(Math.sinh(Math.PI * (1 - (2 * ty) / n))) * 180) / Math.PI;
    const x = ((lon - o.lon_deg) * Math.PI / 180) * R * Math.cos(lat0);
    const y = ((lat - o.lat_deg) * Math.PI / 180) * R;
    return toScreen(x, y, w, h);
  };
  const v = S.view;
  const [la0, lo0] = toLatLon(v.cx - w / 2 / v.scale, v.cy + h / 2 / v.scale);
  const [la1, lo1] = toLatLon(v.cx + w / 2 / v.scale, v.cy - h / 2 / v.scale);
  const [tx0, ty0] = tileXY(la0, lo0), [tx1, ty1] = tileXY(la1, lo1);
  if ((tx1 - tx0) * (ty1 - ty0) > 400) return;
  for (let tx = Math.floor(tx0); tx <= Math.floor(tx1); tx++) {
    for (let ty = Math.floor(ty0); ty <= Math.floor(ty1); ty++) {
      const url = tpl.replace("{z}", z).replace("{x}", tx).replace("{y}", ty);
      let img = S.tiles.get(url);
      if (!img) {
        img = new Image();
        img.onload = () => { S.dirty = true; };
        img.src = url;
        S.tiles.set(url, img);
      }
      if (!img.complete || !img.naturalWidth) continue;
      const [sx0, sy0] = tileCorner(tx, ty), [sx1, sy1] = tileCorner(tx + 1, ty + 1);
      ctx.globalAlpha = 0.55;
      ctx.drawImage(img, sx0, sy0, sx1 - sx0, sy1 - sy0);
      ctx.globalAlpha = 1;
    }
  }
}

function niceLength(m) {
  const p = 10 ** Math.floor(Math.log10(m));
  for (const k of [1, 2, 5, 10]) if (k * p >= m) return k * p;
  return 10 * p;
}

function drawPlan() {
  const { ctx, w, h } = sizeCanvas(plan);
  ctx.fillStyle = "#11151b";
  ctx.fillRect(0, 0, w, h);
  drawTiles(ctx, w, h);
  const drawn = [];
  for (const l of S.scene.links) {
    const sel = l.id === S.selectedLink;
    polygon(ctx, l.tube, w, h);
    ctx.fillStyle = sel ? "#27405f" : "#1d2b3c";
    ctx.fill();
    ctx.strokeStyle = sel ? "#7fb2ff" : "#4b6a8f";
    ctx.lineWidth = sel ? 2 : 1;
    ctx.stroke();
    if (l.set_a.length) {
      polygon(ctx, l.set_a, w, h);
      ctx.setLineDash([5, 4]);
      ctx.strokeStyle = "#6f8fb5";
      ctx.lineWidth = 1;
      ctx.stroke();
      ctx.setLineDash([]);
    }
    for (const [face, colour] of [["entrance", "#3fcf7a"], ["exit", "#ff8f6b"]]) {
      if (l[face].length < 2) continue;
      polygon(ctx, l[face], w, h, l[face].length > 2);
      ctx.strokeStyle = colour;
      ctx.lineWidth = 3;
      ctx.stroke();
    }
    drawn.push(l.id);
    const c = l.tube.reduce((s, p) => [s[0] + p[0] / l.tube.length, s[1] + p[1] / l.tube.length], [0, 0]);
    const [lx, ly] = toScreen(c[0], c[1], w, h);
    ctx.fillStyle = "#c7d3e0";
    ctx.font = "12px system-ui";
    ctx.fillText(l.id, lx + 4, ly - 4);
  }
  for (const j of S.scene.junctions) {
    if (!j.area.length) continue;
    polygon(ctx, j.area, w, h);
    ctx.fillStyle = "#b58cff55";
    ctx.fill();
  }
  S.drawnLinks = drawn;
  drawAircraftPlan(ctx, w, h);
  drawScaleAndNorth(ctx, w, h);
}

function drawAircraftPlan(ctx, w, h) {
  const all = [...S.aircraft.values()];
  // trails: one path
  ctx.beginPath();
  for (const a of all) {
    let px = null, py = null;
    for (const [x, y] of a.trail) {
      const [sx, sy] = toScreen(x, y, w, h);
      // a jump (an aircraft put in place, a lost stretch) is not a path flown
      if (px === null || Math.abs(x - px) + Math.abs(y - py) > TRAIL_JUMP_M) ctx.moveTo(sx, sy);
      else ctx.lineTo(sx, sy);
      px = x; py = y;
    }
  }
  ctx.strokeStyle = "#9fb3c880";
  ctx.lineWidth = 1;
  ctx.stroke();
  // velocity vectors (5 s ahead): one path
  ctx.beginPath();
  for (const a of all) {
    const [sx, sy] = toScreen(a.x, a.y, w, h);
    const [ex, ey] = toScreen(a.x + 5 * a.vx, a.y + 5 * a.vy, w, h);
    ctx.moveTo(sx, sy); ctx.lineTo(ex, ey);
  }
  ctx.strokeStyle = "#e6e6e6";
  ctx.stroke();
  // bodies, one path per colour
  const byColour = new Map();
  for (const a of all) {
    const c = a.stale ? "stale" : (COLOURS[a.state] || OTHER);
    if (!byColour.has(c)) byColour.set(c, new Path2D());
    const [sx, sy] = toScreen(a.x, a.y, w, h);
    const p = byColour.get(c);
    p.moveTo(sx + 4, sy);
    p.arc(sx, sy, 4, 0, 2 * Math.PI);
  }
  for (const [c, p] of byColour) {
    if (c === "stale") {
      ctx.setLineDash([2, 2]);
      ctx.strokeStyle = "#aab4bf";
      ctx.lineWidth = 1.5;
      ctx.stroke(p);
      ctx.setLineDash([]);
    } else {
      ctx.fillStyle = c;
      ctx.fill(p);
    }
  }
  for (const a of all) {
    if (!a.stale && !a.rogue) continue;
    const [sx, sy] = toScreen(a.x, a.y, w, h);
    ctx.fillStyle = a.stale ? "#aab4bf" : "#ff5a52";
    ctx.font = "11px system-ui";
    ctx.fillText(a.stale ? `${a.id} STALE` : `${a.id} ROGUE`, sx + 7, sy + 12);
  }
  const sel = S.selected && S.aircraft.get(S.selected);
  if (sel) {
    const [sx, sy] = toScreen(sel.x, sel.y, w, h);
    ctx.beginPath();
    ctx.arc(sx, sy, 9, 0, 2 * Math.PI);
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2;
    ctx.stroke();
    ctx.fillStyle = "#ffffff";
    ctx.font = "12px system-ui";
    ctx.fillText(sel.id, sx + 11, sy - 8);
  }
}

function drawScaleAndNorth(ctx, w, h) {
  const len = niceLength(100 / S.view.scale);
  const px = len * S.view.scale;
  ctx.strokeStyle = "#d9dee5";
  ctx.fillStyle = "#d9dee5";
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(16, h - 20); ctx.lineTo(16 + px, h - 20);
  ctx.moveTo(16, h - 25); ctx.lineTo(16, h - 15);
  ctx.moveTo(16 + px, h - 25); ctx.lineTo(16 + px, h - 15);
  ctx.stroke();
  ctx.font = "12px system-ui";
  ctx.fillText(len >= 1000 ? `${len / 1000} km` : `${len} m`, 20, h - 28);
  // north arrow: local metres are east-north, north is up
  const nx = w - 28, ny = 44;
  ctx.beginPath();
  ctx.moveTo(nx, ny - 22); ctx.lineTo(nx - 8, ny); ctx.lineTo(nx, ny - 6); ctx.lineTo(nx + 8, ny);
  ctx.closePath();
  ctx.fill();
  ctx.fillText("N", nx - 4, ny + 14);
}

// ------------------------------------------------------------------------ side and section
function toLink(l, a) {
  // q = R^T (local - t)
  const R = l.enu_from_link, t = l.origin_enu_m;
  const d = [a.x - t[0], a.y - t[1], a.z - t[2]];
  return [0, 1, 2].map((j) => R[0][j] * d[0] + R[1][j] * d[1] + R[2][j] * d[2]);
}
S.toLink = (linkId, x, y, z) => toLink(S.linkById.get(linkId), { x, y, z });

function drawProfile(canvas, polys, points, axes, title) {
  const { ctx, w, h } = sizeCanvas(canvas);
  ctx.fillStyle = "#11151b";
  ctx.fillRect(0, 0, w, h);
  const tube = polys[0];
  if (!tube.length) return;
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const [x, y] of tube) {
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  const pad = 14;
  const sx = (w - 2 * pad) / Math.max(x1 - x0, 1), sy = (h - 2 * pad) / Math.max(y1 - y0, 1);
  const s = axes.equal ? Math.min(sx, sy) : null;
  const kx = s || sx, ky = s || sy;
  const ox = pad + ((w - 2 * pad) - (x1 - x0) * kx) / 2, oy = pad + ((h - 2 * pad) - (y1 - y0) * ky) / 2;
  const T = (x, y) => [ox + (x - x0) * kx, h - oy - (y - y0) * ky];
  polys.forEach((p, i) => {
    if (!p.length) return;
    ctx.beginPath();
    p.forEach(([x, y], k) => { const [u, v] = T(x, y); if (k === 0) ctx.moveTo(u, v); else ctx.lineTo(u, v); });
    ctx.closePath();
    if (i === 0) { ctx.fillStyle = "#1d2b3c"; ctx.fill(); ctx.strokeStyle = "#7fb2ff"; ctx.lineWidth = 2; }
    else { ctx.setLineDash([5, 4]); ctx.strokeStyle = "#6f8fb5"; ctx.lineWidth = 1; }
    ctx.stroke();
    ctx.setLineDash([]);
  });
  for (const [u0, v0, a] of points) {
    const [u, v] = T(u0, v0);
    ctx.beginPath();
    ctx.arc(u, v, a.id === S.selected ? 5 : 3.5, 0, 2 * Math.PI);
    if (a.stale) { ctx.strokeStyle = "#aab4bf"; ctx.stroke(); }
    else { ctx.fillStyle = COLOURS[a.state] || OTHER; ctx.fill(); }
  }
  ctx.fillStyle = "#8b96a3";
  ctx.font = "11px system-ui";
  ctx.fillText(title, pad, pad - 2);
}

function drawLinkViews() {
  const l = S.linkById && S.linkById.get(S.selectedLink);
  if (!l) return;
  const inLink = [...S.aircraft.values()].filter((a) => a.link === l.id);
  const q = inLink.map((a) => [toLink(l, a), a]);
  $("side-title").textContent = `${l.id}: side view (x, z), m · ${inLink.length} aircraft`;
  $("section-title").textContent = `${l.id}: cross-section (y, z) at x = ${l.section.x_m} m`;
  drawProfile(side, [l.side.tube, l.side.set_a], q.map(([p, a]) => [p[0], p[2], a]), { equal: false },
    "x →");
  drawProfile(section, [l.section.tube, l.section.set_a], q.map(([p, a]) => [-p[1], p[2], a]),
    { equal: true }, "looking along x (right = −y)");
}

function drawAll() {
  drawPlan();
  drawLinkViews();
}

// ------------------------------------------------------------------------ panels
function fmt(x, d = 1) { return x == null ? "–" : Number(x).toFixed(d); }
function hhmmss(t) { return new Date(t * 1000).toISOString().slice(11, 19); }

function renderPanels() {
  const f = S.frame;
  $("clock").textContent = f ? `${hhmmss(f.t_unix_s)} UTC · ${S.aircraft.size} aircraft` : "–";
  const tbody = $("links").tBodies[0];
  const rows = (f ? f.links : []).map((l) => {
    const ratio = l.c_star ? (l.h || 0) / l.c_star : 0;
    const cls = ratio >= 1 ? "over" : ratio >= 0.8 ? "warn" : "";
    const next = l.next_slot_unix_s != null && f ? `+${Math.max(0, l.next_slot_unix_s - f.t_unix_s).toFixed(0)} s` : "–";
    const key = l.key_id ? l.key_id.slice(0, 8) : "unsigned";
    return `<tr data-link="${l.id}" class="${l.id === S.selectedLink ? "selected" : ""}">` +
      `<td>${l.id}</td><td>${l.count}</td>` +
      `<td><span class="gauge ${cls}" title="H ${fmt(l.h, 4)} of c* ${fmt(l.c_star, 3)}"><i style="width:${Math.min(100, 100 * ratio).toFixed(0)}%"></i></span>${fmt(l.h, 3)}/${fmt(l.c_star, 2)}</td>` +
      `<td>v${l.version} <span class="key">${key}</span></td><td>${l.queue} · ${next}</td></tr>`;
  });
  tbody.innerHTML = rows.join("");
  renderDetails();
  renderAlerts();
}

function describe(a) {
  return `${a.id}  ${a.state}${a.stale ? "  STALE" : ""}${a.rogue ? "  ROGUE (not admitted)" : ""}\n` +
    `link   ${a.link || "–"}\nmode   ${a.mode}\nspeed  ${fmt(a.speed)} m/s\n` +
    `nearest ${a.nn == null ? "–" : fmt(a.nn) + " m"}\nage    ${fmt(a.age, 2)} s\n` +
    `pos    ${fmt(a.x, 0)} E ${fmt(a.y, 0)} N ${fmt(a.z, 0)} up (m)`;
}

function renderDetails() {
  const a = S.selected && S.aircraft.get(S.selected);
  $("details").textContent = a ? describe(a) : (S.selected ? `${S.selected}: no state now` : "click an aircraft or an alert");
}

let alertsShown = "";
function renderAlerts() {
  const sig = S.alerts.length + "|" + (S.alerts[0] ? S.alerts[0].key : "") + "|" + S.selected;
  if (sig === alertsShown) return;
  alertsShown = sig;
  $("alert-count").textContent = S.alerts.length ? `(${S.alerts.length})` : "";
  $("alerts").innerHTML = S.alerts.slice(0, 100).map((a) =>
    `<li data-vehicle="${a.vehicle}" data-link="${a.link}" class="${a.vehicle === S.selected ? "selected" : ""}" title="${a.reason.replace(/"/g, "&quot;")}">` +
    `<time>${hhmmss(a.t_unix_s)}</time><span class="kind ${a.kind}">${a.kind}</span>${a.vehicle}` +
    `${a.link ? " in " + a.link : ""}${a.other ? " (with " + a.other + ")" : ""}</li>`).join("");
}

function select(id, centre) {
  S.selected = id;
  const a = S.aircraft.get(id);
  if (a && a.link && S.linkById && S.linkById.has(a.link)) S.selectedLink = a.link;
  if (a && centre) { S.view.cx = a.x; S.view.cy = a.y; }
  renderPanels();
  S.dirty = true;
}
S.select = select;

$("alerts").addEventListener("click", (e) => {
  const li = e.target.closest("li");
  if (!li) return;
  if (li.dataset.link && S.linkById && S.linkById.has(li.dataset.link)) S.selectedLink = li.dataset.link;
  select(li.dataset.vehicle, true);
});
$("links").addEventListener("click", (e) => {
  const tr = e.target.closest("tr[data-link]");
  if (!tr) return;
  S.selectedLink = tr.dataset.link;
  renderPanels();
  S.dirty = true;
});

function nearestAt(px, py) {
  const r = plan.getBoundingClientRect();
  let best = null, bestD = 10;
  for (const a of S.aircraft.values()) {
    const [sx, sy] = toScreen(a.x, a.y, r.width, r.height);
    const d = Math.hypot(sx - px, sy - py);
    if (d < bestD) { best = a; bestD = d; }
  }
  return best;
}

let drag = null;
plan.addEventListener("mousedown", (e) => { drag = { x: e.offsetX, y: e.offsetY, moved: false }; });
plan.addEventListener("mousemove", (e) => {
  if (drag) {
    const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
    if (drag.moved) {
      S.view.cx -= dx / S.view.scale; S.view.cy += dy / S.view.scale;
      drag.x = e.offsetX; drag.y = e.offsetY; S.dirty = true;
    }
  }
  const a = nearestAt(e.offsetX, e.offsetY);
  const tip = $("tooltip");
  S.hover = a ? a.id : null;
  if (a) {
    tip.hidden = false;
    tip.textContent = describe(a);
    tip.style.left = `${e.offsetX + 14}px`;
    tip.style.top = `${e.offsetY + 14}px`;
  } else tip.hidden = true;
});
plan.addEventListener("mouseup", (e) => {
  if (drag && !drag.moved) {
    const a = nearestAt(e.offsetX, e.offsetY);
    if (a) select(a.id, false);
  }
  drag = null;
});
plan.addEventListener("mouseleave", () => { drag = null; $("tooltip").hidden = true; });
plan.addEventListener("wheel", (e) => {
  e.preventDefault();
  const k = Math.exp(-e.deltaY * 0.0015);
  const r = plan.getBoundingClientRect();
  const mx = (e.offsetX - r.width / 2) / S.view.scale + S.view.cx;
  const my = -(e.offsetY - r.height / 2) / S.view.scale + S.view.cy;
  S.view.scale *= k;
  S.view.cx = mx - (mx - S.view.cx) / k;
  S.view.cy = my - (my - S.view.cy) / k;
  S.dirty = true;
}, { passive: false });
plan.addEventListener("dblclick", () => { fit(); S.dirty = true; });
window.addEventListener("resize", () => { S.dirty = true; });

$("legend").innerHTML = Object.entries(COLOURS).map(([k, c]) => `<span style="background:${c}"></span>${k}`).join("") +
  '<span style="border:1px dashed #aab4bf"></span>stale';

// ------------------------------------------------------------------------ start
async function main() {
  requestAnimationFrame(tick);
  for (;;) {
    try { await loadScene(); break; } catch (err) {
      setConn("lost", "no ground: retrying…");
      await new Promise((r) => setTimeout(r, 1000));
    }
  }
  if (S.scene.mode === "replay") await startReplay();
  else connect();
}
main();
