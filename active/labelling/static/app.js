// frustal's labelling page: one queried sample at a time, a 3D box in the velodyne frame
// (x forward, y left, z up, metres; yaw about z, 0 = +x, l along the heading).
// Plain canvas, no library: the page is served by frustal and runs offline.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const S = {
  state: null, item: null, pts: null, img: null, box: null, type: null,
  history: [], autoSize: null, colour: "height", bev: null, side: null, drag: null, t0: null, busy: false,
};
// what tests and the benchmark read: timings (ms from a submit to the next sample drawn)
window.frustal = { timings: [], ready: false, sample: null, drawn: 0 };

async function api(path, body) {
  const opts = { headers: { "X-Frustal-Token": TOKEN } };
  if (body !== undefined) {
    opts.method = "POST";
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path, opts);
  const isJson = (r.headers.get("content-type") || "").includes("json");
  const data = isJson ? await r.json() : await r.arrayBuffer();
  if (!r.ok) throw new Error(isJson && data.error ? data.error : `HTTP ${r.status}`);
  return data;
}

function message(text, ok) {
  const m = $("message");
  m.textContent = text || "";
  m.className = ok ? "ok" : "";
}

// --- colours -------------------------------------------------------------------------------------------
const LUT = (() => {
  const out = new Uint8Array(256 * 3);
  for (let i = 0; i < 256; i++) {
    const h = (1 - i / 255) * 240; // blue (low) .. red (high)
    const c = 1, x = c * (1 - Math.abs(((h / 60) % 2) - 1));
    let rgb = h < 60 ? [c, x, 0] : h < 120 ? [x, c, 0] : h < 180 ? [0, c, x] : [0, x, c];
    out.set(rgb.map((v) => Math.round(60 + 195 * v)), i * 3);
  }
  return out;
})();

function percentile(arr, q) {
  if (!arr.length) return 0;
  const a = Float32Array.from(arr).sort();
  return a[Math.min(a.length - 1, Math.floor(q * (a.length - 1)))];
}

function colourIndex() {
  // (N,) 0..255 per point, by height or intensity, over the sample's 2nd..98th percentile
  const p = S.pts, n = p.length / 4, k = S.colour === "height" ? 2 : 3;
  const vals = new Float32Array(n);
  for (let i = 0; i < n; i++) vals[i] = p[4 * i + k];
  const lo = percentile(vals, 0.02), hi = Math.max(percentile(vals, 0.98), lo + 1e-3);
  const out = new Uint8Array(n);
  for (let i = 0; i < n; i++) out[i] = Math.max(0, Math.min(255, Math.round((255 * (vals[i] - lo)) / (hi - lo))));
  return out;
}

// --- geometry ------------------------------------------------------------------------------------------
function axes(b) {
  const c = Math.cos(b.yaw), s = Math.sin(b.yaw);
  return { la: [c, s], wa: [-s, c] };
}

function bevCorners(b) {
  const { la, wa } = axes(b);
  const out = [];
  for (const [i, j] of [[1, 1], [1, -1], [-1, -1], [-1, 1]]) {
    out.push([b.x + (i * b.l * la[0]) / 2 + (j * b.w * wa[0]) / 2, b.y + (i * b.l * la[1]) / 2 + (j * b.w * wa[1]) / 2]);
  }
  return out; // front-left, front-right, back-right, back-left
}

function ray() {
  const r = S.item.ray, n = Math.hypot(r[0], r[1]) || 1;
  return [r[0] / n, r[1] / n];
}

function sideRange(b) {
  const u = ray();
  const rs = bevCorners(b).map(([x, y]) => x * u[0] + y * u[1]);
  return [Math.min(...rs), Math.max(...rs)];
}

// view transforms: BEV (x up, y left), side (r along the ray to the right, z up)
const bevTo = (v, x, y, W, H) => [W / 2 - (y - v.y) * v.s, H / 2 - (x - v.x) * v.s];
const bevFrom = (v, u, w, W, H) => [v.x + (H / 2 - w) / v.s, v.y + (W / 2 - u) / v.s];
const sideTo = (v, r, z, W, H) => [W / 2 + (r - v.r) * v.s, H / 2 - (z - v.z) * v.s];
const sideFrom = (v, u, w, W, H) => [v.r + (u - W / 2) / v.s, v.z + (H / 2 - w) / v.s];

function fitViews() {
  const b = S.box, span = Math.max(10, 3 * Math.max(b.l, b.w) + 4);
  const bev = $("bev"), side = $("side");
  S.bev = { x: b.x, y: b.y, s: Math.min(bev.width, bev.height) / span };
  const u = ray();
  S.side = { r: b.x * u[0] + b.y * u[1], z: b.z, s: Math.min(side.width / span, side.height / Math.max(4, 2.2 * b.h)) };
}

// --- drawing -------------------------------------------------------------------------------------------
function drawPoints(ctx, W, H, project) {
  const img = ctx.createImageData(W, H), d = img.data, p = S.pts, n = p.length / 4, ci = S.ci;
  for (let i = 0; i < n; i++) {
    const [u, w] = project(p[4 * i], p[4 * i + 1], p[4 * i + 2]);
    const x0 = Math.round(u), y0 = Math.round(w);
    if (x0 < 0 || y0 < 0 || x0 >= W - 1 || y0 >= H - 1) continue;
    const c = ci[i] * 3;
    for (const [dx, dy] of [[0, 0], [1, 0], [0, 1], [1, 1]]) {
      const o = 4 * ((y0 + dy) * W + x0 + dx);
      d[o] = LUT[c]; d[o + 1] = LUT[c + 1]; d[o + 2] = LUT[c + 2]; d[o + 3] = 255;
    }
  }
  ctx.putImageData(img, 0, 0);
}

function drawBEV() {
  const cv = $("bev"), ctx = cv.getContext("2d"), W = cv.width, H = cv.height, v = S.bev;
  ctx.clearRect(0, 0, W, H);
  drawPoints(ctx, W, H, (x, y) => bevTo(v, x, y, W, H));
  // 1 m grid marks every 5 m
  ctx.strokeStyle = "rgba(255,255,255,0.08)";
  ctx.lineWidth = 1;
  const x0 = Math.floor(v.x - H / 2 / v.s), x1 = Math.ceil(v.x + H / 2 / v.s);
  const y0 = Math.floor(v.y - W / 2 / v.s), y1 = Math.ceil(v.y + W / 2 / v.s);
  ctx.beginPath();
  for (let x = Math.ceil(x0 / 5) * 5; x <= x1; x += 5) { const [, w] = bevTo(v, x, 0, W, H); ctx.moveTo(0, w); ctx.lineTo(W, w); }
  for (let y = Math.ceil(y0 / 5) * 5; y <= y1; y += 5) { const [u] = bevTo(v, 0, y, W, H); ctx.moveTo(u, 0); ctx.lineTo(u, H); }
  ctx.stroke();
  const bg = S.type === "Background" || S.type === "Skip";
  const cs = bevCorners(S.box).map(([x, y]) => bevTo(v, x, y, W, H));
  ctx.lineWidth = 2;
  ctx.strokeStyle = bg ? "rgba(200,200,200,0.4)" : "#ffd479";
  ctx.beginPath();
  cs.forEach(([u, w], i) => (i ? ctx.lineTo(u, w) : ctx.moveTo(u, w)));
  ctx.closePath();
  ctx.stroke();
  ctx.strokeStyle = bg ? "rgba(200,200,200,0.4)" : "#ff5050"; // the front edge
  ctx.beginPath(); ctx.moveTo(...cs[0]); ctx.lineTo(...cs[1]); ctx.stroke();
  const h = handles().bev;
  ctx.fillStyle = "#ff5050";
  ctx.beginPath(); ctx.arc(h.handle[0], h.handle[1], 6, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = "#ffd479";
  ctx.beginPath(); ctx.arc(h.centre[0], h.centre[1], 2.5, 0, 2 * Math.PI); ctx.fill();
}

function drawSide() {
  const cv = $("side"), ctx = cv.getContext("2d"), W = cv.width, H = cv.height, v = S.side, u = ray();
  ctx.clearRect(0, 0, W, H);
  drawPoints(ctx, W, H, (x, y, z) => sideTo(v, x * u[0] + y * u[1], z, W, H));
  const [r0, r1] = sideRange(S.box), b = S.box;
  const [a0, t0] = sideTo(v, r0, b.z + b.h / 2, W, H), [a1, t1] = sideTo(v, r1, b.z - b.h / 2, W, H);
  ctx.lineWidth = 2;
  ctx.strokeStyle = S.type === "Background" || S.type === "Skip" ? "rgba(200,200,200,0.4)" : "#ffd479";
  ctx.strokeRect(a0, t0, a1 - a0, t1 - t0);
}

function drawCrop() {
  const cv = $("crop"), ctx = cv.getContext("2d"), img = S.img;
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (!img || !S.item.velo_to_crop) return;
  const f = Math.min(cv.width / img.width, cv.height / img.height);
  const ox = (cv.width - img.width * f) / 2, oy = (cv.height - img.height * f) / 2;
  ctx.drawImage(img, ox, oy, img.width * f, img.height * f);
  if (S.type === "Background" || S.type === "Skip") return;
  // the 3D box projected into the crop (velodyne -> crop pixels, the frame's calibration)
  const M = S.item.velo_to_crop, b = S.box, pts = [];
  for (const zc of [b.z - b.h / 2, b.z + b.h / 2]) {
    for (const [x, y] of bevCorners(b)) {
      const q = [0, 1, 2].map((r) => M[r][0] * x + M[r][1] * y + M[r][2] * zc + M[r][3]);
      if (q[2] <= 0.1) return; // behind the camera
      pts.push([ox + (q[0] / q[2]) * f, oy + (q[1] / q[2]) * f]);
    }
  }
  ctx.strokeStyle = "#ffd479";
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  for (const [i, j] of [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]) {
    ctx.moveTo(...pts[i]); ctx.lineTo(...pts[j]);
  }
  ctx.stroke();
  ctx.strokeStyle = "#ff5050";
  ctx.beginPath(); ctx.moveTo(...pts[0]); ctx.lineTo(...pts[5]); ctx.moveTo(...pts[1]); ctx.lineTo(...pts[4]); ctx.stroke();
}

function drawInfo() {
  const b = S.box, it = S.item;
  const d = Math.hypot(b.x, b.y, b.z);
  const rows = [["x", b.x], ["y", b.y], ["z", b.z], ["w", b.w], ["l", b.l], ["h", b.h],
    ["yaw", (b.yaw * 180) / Math.PI, "\u00b0"], ["d", d]];
  $("boxinfo").innerHTML = rows.map(([k, v, unit]) => `<tr><td>${k}</td><td>${v.toFixed(2)}${unit || ""}</td></tr>`).join("");
  const pf = it.prefill;
  $("iteminfo").textContent =
    `sample ${it.sample} \u00b7 frame ${it.frame_id} \u00b7 ${S.pts.length / 4} points \u00b7 proposal score ${it.proposal_score.toFixed(2)}` +
    (pf.prob != null ? ` \u00b7 network: ${pf.class} (${(100 * pf.prob).toFixed(0)} %)` : " \u00b7 no network yet: the class's mean size");
  document.querySelectorAll("#classes label").forEach((el) => el.classList.toggle("on", el.dataset.type === S.type));
  document.querySelectorAll("#classes input").forEach((el) => (el.checked = el.value === S.type));
}

function draw() {
  drawBEV();
  drawSide();
  drawCrop();
  drawInfo();
}

function handles() {
  const b = S.box, { la } = axes(b);
  const bev = $("bev"), W = bev.width, H = bev.height, v = S.bev;
  const off = b.l / 2 + 14 / v.s;
  const side = $("side"), v2 = S.side, u = ray(), r = b.x * u[0] + b.y * u[1];
  return {
    bev: {
      centre: bevTo(v, b.x, b.y, W, H),
      handle: bevTo(v, b.x + off * la[0], b.y + off * la[1], W, H),
      front: bevTo(v, b.x + (b.l / 2) * la[0], b.y + (b.l / 2) * la[1], W, H),
    },
    side: { centre: sideTo(v2, r, b.z, side.width, side.height), top: sideTo(v2, r, b.z + b.h / 2, side.width, side.height) },
  };
}
window.frustal.handles = () => handles();
window.frustal.box = () => ({ ...S.box, type: S.type });
// for scripted labelling (tests): the class, then the box, as a person would set them
window.frustal.set = (type, box) => { pick(type); if (box) edit((b) => Object.assign(b, box)); };

// --- editing -------------------------------------------------------------------------------------------
function edit(fn) {
  S.history.push({ ...S.box });
  fn(S.box);
  S.box.w = Math.max(0.05, S.box.w); S.box.l = Math.max(0.05, S.box.l); S.box.h = Math.max(0.05, S.box.h);
  draw();
}

function undoEdit() {
  if (!S.history.length) return false;
  S.box = S.history.pop();
  draw();
  return true;
}

function mouse(ev) {
  const r = ev.target.getBoundingClientRect();
  return [ev.clientX - r.left, ev.clientY - r.top];
}

function bevDown(ev) {
  if (!S.item) return;
  const cv = $("bev"), [u, w] = mouse(ev), v = S.bev, b = S.box;
  const [x, y] = bevFrom(v, u, w, cv.width, cv.height);
  const h = handles().bev, { la, wa } = axes(b), tol = 6 / v.s;
  const a = (x - b.x) * la[0] + (y - b.y) * la[1], c = (x - b.x) * wa[0] + (y - b.y) * wa[1];
  let mode = "pan";
  if (Math.hypot(u - h.handle[0], w - h.handle[1]) < 10) mode = "rotate";
  else if (Math.abs(a) <= b.l / 2 + tol && Math.abs(c) <= b.w / 2 + tol) {
    if (Math.abs(a - b.l / 2) < tol) mode = "front";
    else if (Math.abs(a + b.l / 2) < tol) mode = "back";
    else if (Math.abs(c - b.w / 2) < tol) mode = "left";
    else if (Math.abs(c + b.w / 2) < tol) mode = "right";
    else mode = "move";
  }
  if (mode !== "pan") S.history.push({ ...b });
  S.drag = { view: "bev", mode, x, y, u, w, box: { ...b }, v: { ...v } };
  ev.preventDefault();
}

function sideDown(ev) {
  if (!S.item) return;
  const cv = $("side"), [u, w] = mouse(ev), v = S.side, b = S.box;
  const [r, z] = sideFrom(v, u, w, cv.width, cv.height);
  const [r0, r1] = sideRange(b), tol = 6 / v.s;
  let mode = "pan";
  if (r >= r0 - tol && r <= r1 + tol && Math.abs(z - b.z) <= b.h / 2 + tol) {
    if (Math.abs(z - (b.z + b.h / 2)) < tol) mode = "top";
    else if (Math.abs(z - (b.z - b.h / 2)) < tol) mode = "bottom";
    else mode = "move";
  }
  if (mode !== "pan") S.history.push({ ...b });
  S.drag = { view: "side", mode, r, z, u, w, box: { ...b }, v: { ...v } };
  ev.preventDefault();
}

function dragMove(ev) {
  const g = S.drag;
  if (!g) return;
  const cv = $(g.view), [u, w] = mouse({ clientX: ev.clientX, clientY: ev.clientY, target: cv });
  const b0 = g.box, b = S.box;
  if (g.view === "bev") {
    const [x, y] = bevFrom(g.v, u, w, cv.width, cv.height);
    const { la, wa } = axes(b0);
    const a = (x - b0.x) * la[0] + (y - b0.y) * la[1], c = (x - b0.x) * wa[0] + (y - b0.y) * wa[1];
    const move = (ax, off) => { b.x = b0.x + ax[0] * off; b.y = b0.y + ax[1] * off; };
    if (g.mode === "pan") { S.bev.x = g.v.x - (x - g.x); S.bev.y = g.v.y - (y - g.y); }
    else if (g.mode === "move") { b.x = b0.x + x - g.x; b.y = b0.y + y - g.y; }
    else if (g.mode === "rotate") b.yaw = Math.atan2(y - b0.y, x - b0.x);
    else if (g.mode === "front") { b.l = Math.max(0.05, a + b0.l / 2); move(la, b.l / 2 - b0.l / 2); }
    else if (g.mode === "back") { b.l = Math.max(0.05, b0.l / 2 - a); move(la, b0.l / 2 - b.l / 2); }
    else if (g.mode === "left") { b.w = Math.max(0.05, c + b0.w / 2); move(wa, b.w / 2 - b0.w / 2); }
    else if (g.mode === "right") { b.w = Math.max(0.05, b0.w / 2 - c); move(wa, b0.w / 2 - b.w / 2); }
  } else {
    const [r, z] = sideFrom(g.v, u, w, cv.width, cv.height), ur = ray();
    if (g.mode === "pan") { S.side.r = g.v.r - (r - g.r); S.side.z = g.v.z - (z - g.z); }
    else if (g.mode === "move") { b.x = b0.x + ur[0] * (r - g.r); b.y = b0.y + ur[1] * (r - g.r); b.z = b0.z + z - g.z; }
    else if (g.mode === "top") { const bot = b0.z - b0.h / 2; b.h = Math.max(0.05, z - bot); b.z = bot + b.h / 2; }
    else if (g.mode === "bottom") { const top = b0.z + b0.h / 2; b.h = Math.max(0.05, top - z); b.z = top - b.h / 2; }
  }
  draw();
}

function dragEnd() {
  if (S.drag && S.drag.mode !== "pan") {
    const a = S.drag.box, b = S.box;
    if (["x", "y", "z", "w", "l", "h", "yaw"].every((k) => a[k] === b[k])) S.history.pop(); // a click: no edit
  }
  S.drag = null;
}

function wheel(ev) {
  const v = ev.currentTarget.id === "bev" ? S.bev : S.side;
  if (!v) return;
  v.s *= ev.deltaY < 0 ? 1.15 : 1 / 1.15;
  draw();
  ev.preventDefault();
}

// --- classes -------------------------------------------------------------------------------------------
function choices() {
  return [...Object.keys(S.state.types), "Skip"];
}

function buildClasses() {
  const types = S.state.types, box = $("classes");
  box.innerHTML = "";
  choices().forEach((t, i) => {
    const key = t === "Background" ? "B" : t === "Skip" ? "K" : i < 9 ? String(i + 1) : "";
    const maps = t === "Skip" ? "leave it unlabelled" : t === "Background" ? "no object, or a wrong box" : types[t];
    const el = document.createElement("label");
    el.dataset.type = t;
    el.innerHTML = `<input type="radio" name="cls" value="${t}"> <span class="key">${key}</span>${t} <span class="maps">${maps === t ? "" : "\u2192 " + maps}</span>`;
    el.querySelector("input").addEventListener("change", () => pick(t));
    box.appendChild(el);
  });
}

function meanSize(t) {
  const m = (S.state.mean_lwh || {})[t];
  return m ? { l: m[0], w: m[1], h: m[2] } : null;
}

function sameSize(a, b) {
  return a && b && ["w", "l", "h"].every((k) => Math.abs(a[k] - b[k]) < 1e-9);
}

function setMean(b, m) {
  b.w = m.w; b.l = m.l; b.h = m.h;
}

function pick(t) {
  // a box still at its automatic size (the prefill's, or a type's mean) takes the new type's mean size
  const m = meanSize(t);
  if (m && t !== S.type && sameSize(S.box, S.autoSize)) {
    edit((b) => setMean(b, m));
    S.autoSize = { ...m };
  }
  S.type = t;
  draw();
}

function showAnswers() {
  const ol = $("answers"), st = S.state;
  ol.innerHTML = "";
  for (const a of st.answers || []) {
    const li = document.createElement("li");
    li.dataset.sample = a.sample;
    const size = a.w != null && a.type !== "Background" ? ` ${a.w.toFixed(2)}\u00d7${a.l.toFixed(2)}\u00d7${a.h.toFixed(2)} m, d ${a.d.toFixed(1)} m` : "";
    li.textContent = `#${a.sample} ${a.type}${size}`;
    li.className = S.item && S.item.sample === a.sample ? "shown" : "";
    li.addEventListener("click", () => show(a.sample));
    ol.appendChild(li);
  }
}

function showCounter() {
  const st = S.state;
  if (st.finished) { $("counter").textContent = "finished"; return; }
  const k = S.item && !S.item.answered ? Math.min(st.answered + 1, st.n) : st.answered;
  $("counter").textContent = `${k} of ${st.n}`;
  $("status").textContent = `${st.run} \u00b7 step ${st.step}` + (S.item && S.item.answered ? " \u00b7 changing an earlier answer" : "");
}

// --- the flow ------------------------------------------------------------------------------------------
function loadImage(sample) {
  return new Promise((resolve) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => resolve(null); // no image for this frame: the views still work
    img.src = `/api/crop?sample=${sample}&token=${TOKEN}`;
  });
}

// a sample's points and crop, fetched once (the next sample's are fetched while this one is labelled)
const DATA = new Map();
function data(sample) {
  if (!DATA.has(sample)) {
    if (DATA.size > 8) DATA.delete(DATA.keys().next().value);
    const d = { pts: api(`/api/points?sample=${sample}`), img: loadImage(sample) };
    d.pts.catch(() => DATA.delete(sample));
    DATA.set(sample, d);
  }
  return DATA.get(sample);
}

function prefetchNext(sample) {
  const st = S.state, done = new Set((st.answers || []).map((a) => a.sample));
  const next = (st.batch || []).find((s) => s !== sample && !done.has(s));
  if (next !== undefined) data(next);
}

async function show(sample, given) {
  window.frustal.ready = false;
  const d = data(sample);
  const [item, pts, img] = await Promise.all([given || api(`/api/item?sample=${sample}`), d.pts, d.img]);
  S.item = item;
  S.pts = new Float32Array(pts);
  S.img = img;
  S.ci = colourIndex();
  const a = item.answer;
  S.box = { ...(a && a.box ? a.box : item.prefill.box) };
  S.type = a ? a.type : item.prefill.type;
  S.autoSize = a ? null : { ...S.box };
  S.history = [];
  fitViews();
  draw();
  showCounter();
  showAnswers();
  window.frustal.sample = item.sample;
  window.frustal.drawn += 1;
  if (S.t0 !== null) { window.frustal.timings.push(performance.now() - S.t0); S.t0 = null; }
  window.frustal.ready = true;
  prefetchNext(item.sample);
}

async function refresh() {
  S.state = await api("/api/state");
  if (!$("classes").childElementCount && S.state.types) buildClasses();
  if (S.state.error) message(S.state.error);
  if (S.state.training) {
    $("counter").textContent = `training step ${S.state.training_step}`;
    $("status").textContent = "training the detector on this batch's answers; the next batch follows";
    window.frustal.ready = false;
    setTimeout(refresh, 700);
    return;
  }
  if (S.state.finished) {
    S.item = null;
    window.frustal.ready = true;
    window.frustal.finished = true;
    $("counter").textContent = "finished";
    $("status").textContent = `${S.state.run}: the run has all its steps (last step ${S.state.last_step}); nothing more to label`;
    return;
  }
  const next = S.state.current;
  if (next === null) { showCounter(); showAnswers(); return; }
  await show(next);
}

async function submit() {
  if (!S.item || S.busy) return;
  S.busy = true;
  const t0 = performance.now();
  try {
    const body = { step: S.item.step, sample: S.item.sample, type: S.type, box: S.box };
    const r = await api("/api/answer", body);
    message(`saved sample ${r.saved.sample}: ${r.saved.type}`, true);
    S.state = r.state;
    S.t0 = t0;
    if (r.training) { await refresh(); return; }
    if (!r.next) { S.t0 = null; showCounter(); showAnswers(); return; }
    await show(r.next.sample, r.next);
  } catch (e) {
    message(e.message);
  } finally {
    S.busy = false;
  }
}

async function undoAnswer() {
  try {
    const r = await api("/api/undo", {});
    S.state = r.state;
    message(`took back the answer to sample ${r.sample}`, true);
    await show(r.sample);
  } catch (e) {
    message(e.message);
  }
}

function undo() {
  if (!undoEdit()) undoAnswer();
}

function key(ev) {
  if (!S.item || ev.target.tagName === "INPUT" && ev.target.type === "text") return;
  const k = ev.key, big = ev.shiftKey, step = big ? 0.5 : 0.1, rot = ((big ? 10 : 2) * Math.PI) / 180;
  const act = {
    ArrowUp: () => edit((b) => (b.x += step)),
    ArrowDown: () => edit((b) => (b.x -= step)),
    ArrowLeft: () => edit((b) => (b.y += step)),
    ArrowRight: () => edit((b) => (b.y -= step)),
    PageUp: () => edit((b) => (b.z += 0.1)),
    PageDown: () => edit((b) => (b.z -= 0.1)),
    q: () => edit((b) => (b.yaw += rot)),
    e: () => edit((b) => (b.yaw -= rot)),
    x: () => edit((b) => (b.yaw += Math.PI)),
    w: () => edit((b) => (b.l += 0.1)),
    s: () => edit((b) => (b.l -= 0.1)),
    a: () => edit((b) => (b.w += 0.1)),
    d: () => edit((b) => (b.w -= 0.1)),
    r: () => edit((b) => (b.h += 0.1)),
    f: () => edit((b) => (b.h -= 0.1)),
    b: () => choices().includes("Background") && pick("Background"),
    k: () => pick("Skip"),
    c: () => toggleColour(),
    m: () => meanSize(S.type) && edit((b) => setMean(b, meanSize(S.type))),
    z: () => undo(),
    u: () => undoAnswer(),
    0: () => edit((b) => Object.assign(b, S.item.prefill.box)),
    g: () => fitBox(),
    Enter: () => submit(),
  };
  const lk = k.length === 1 ? k.toLowerCase() : k;
  if (act[lk] && !(ev.ctrlKey && lk !== "z") && !ev.metaKey && !ev.altKey) { act[lk](); ev.preventDefault(); return; }
  if (/^[1-9]$/.test(k) && !ev.ctrlKey) {
    const t = choices()[Number(k) - 1];
    if (t) { pick(t); ev.preventDefault(); }
  }
}

async function fitBox() {
  const item = S.item;
  try {
    const r = await api("/api/fit", { sample: item.sample, box: S.box });
    if (r && r.box && S.item === item) edit((b) => Object.assign(b, r.box));
  } catch (e) {
    message(e.message, false);
  }
}

function toggleColour() {
  S.colour = S.colour === "height" ? "intensity" : "height";
  $("colour").textContent = `Colour: ${S.colour}`;
  if (S.pts) { S.ci = colourIndex(); draw(); }
}

$("bev").addEventListener("mousedown", bevDown);
$("side").addEventListener("mousedown", sideDown);
window.addEventListener("mousemove", dragMove);
window.addEventListener("mouseup", dragEnd);
$("bev").addEventListener("wheel", wheel, { passive: false });
$("side").addEventListener("wheel", wheel, { passive: false });
window.addEventListener("keydown", key);
$("submit").addEventListener("click", submit);
$("undo").addEventListener("click", undo);
$("reset").addEventListener("click", () => S.item && edit((b) => Object.assign(b, S.item.prefill.box)));
$("colour").addEventListener("click", toggleColour);
refresh().catch((e) => message(e.message));
