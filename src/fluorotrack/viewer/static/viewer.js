// fluorotrack view: the page. Plain JavaScript, no build step, no library.
// Frames come from /api/frames/K/views/CAMERA (JPEG), poses and contours from /api/frames/K
// (pixels u = column, v = row, (0, 0) = centre of the top-left pixel).
"use strict";

const S = {
  meta: null, frame: 0, token: 0, fs: null, series: null, selected: null, visible: {},
  playing: false, job: null, picks: [], projected: null, views: [], lastMs: null,
  shown: -1,
};
window.viewerState = S;  // read by the browser tests

const $ = (id) => document.getElementById(id);

async function api(path, body) {
  const opts = body === undefined ? {} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body),
  };
  const resp = await fetch(path, opts);
  const doc = await resp.json();
  if (!resp.ok) throw new Error(doc.error || resp.statusText);
  return doc;
}

async function contours(k) {  // ViewerSession.contour_bytes: per camera, per bone
  const resp = await fetch(`/api/frames/${k}/contours`);
  if (!resp.ok) throw new Error(`contours of frame ${k}: ${resp.status}`);
  const buf = await resp.arrayBuffer();
  const dv = new DataView(buf);
  const out = {};
  let off = 0;
  for (const cam of S.meta.cameras) {
    out[cam.name] = {};
    for (const bone of S.meta.bones) {
      const n = dv.getUint32(off, true);
      off += 4;
      out[cam.name][bone.name] = new Float32Array(buf, off, n);
      off += 4 * n;
    }
  }
  return out;
}

async function frameState(k) {  // poses, statuses, scores and contours of frame k
  const [fs, c] = await Promise.all([api(`/api/frames/${k}?contours=0`), contours(k)]);
  fs.contours = c;
  return fs;
}

function loadImage(src) {
  const img = new Image();
  img.src = src;
  return img.decode().then(() => img);
}

// ---------------------------------------------------------------- views, zoom and pan
function makeView(cam) {
  const box = document.createElement("div");
  box.className = "view";
  const canvas = document.createElement("canvas");
  canvas.width = cam.width;
  canvas.height = cam.height;
  canvas.dataset.camera = cam.name;
  const label = document.createElement("div");
  label.className = "label";
  label.textContent = cam.name;
  box.append(canvas, label);
  $("views").append(box);
  const v = {cam, canvas, ctx: canvas.getContext("2d"), img: null, zoom: 1, panX: 0, panY: 0};
  let down = null;
  canvas.addEventListener("mousedown", (e) => {
    down = {x: e.clientX, y: e.clientY, panX: v.panX, panY: v.panY, moved: false};
    canvas.style.cursor = "grabbing";
  });
  window.addEventListener("mousemove", (e) => {
    if (!down) return;
    const k = canvas.width / canvas.getBoundingClientRect().width;
    const dx = (e.clientX - down.x) * k, dy = (e.clientY - down.y) * k;
    if (Math.abs(dx) + Math.abs(dy) > 3) down.moved = true;
    v.panX = down.panX + dx;
    v.panY = down.panY + dy;
    drawView(v);
  });
  window.addEventListener("mouseup", (e) => {
    if (!down) return;
    const click = !down.moved;
    down = null;
    canvas.style.cursor = "grab";
    if (click && $("pick-mode").checked) pickAt(v, e);
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const [cx, cy] = canvasXY(v, e);
    const f = e.deltaY < 0 ? 1.25 : 0.8;
    const zoom = Math.min(Math.max(v.zoom * f, 0.25), 32);
    v.panX = cx - (cx - v.panX) * zoom / v.zoom;
    v.panY = cy - (cy - v.panY) * zoom / v.zoom;
    v.zoom = zoom;
    drawView(v);
  }, {passive: false});
  canvas.addEventListener("dblclick", () => { v.zoom = 1; v.panX = 0; v.panY = 0; drawView(v); });
  return v;
}

function canvasXY(v, e) {
  const r = v.canvas.getBoundingClientRect();
  return [(e.clientX - r.left) * v.canvas.width / r.width,
          (e.clientY - r.top) * v.canvas.height / r.height];
}

function imageUV(v, e) {  // canvas pixel -> image pixel (u, v), pixel centres at integers
  const [cx, cy] = canvasXY(v, e);
  return [(cx - v.panX) / v.zoom - 0.5, (cy - v.panY) / v.zoom - 0.5];
}

function drawView(v) {
  const ctx = v.ctx;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, v.canvas.width, v.canvas.height);
  ctx.setTransform(v.zoom, 0, 0, v.zoom, v.panX, v.panY);
  if (v.img) ctx.drawImage(v.img, 0, 0);
  if (!S.fs) return;
  const lw = 1.5 / v.zoom;
  const per = S.fs.contours[v.cam.name] || {};
  for (const bone of S.meta.bones) {
    if (!S.visible[bone.name]) continue;
    const seg = per[bone.name];
    if (!seg || !seg.length) continue;
    const info = S.fs.bones[bone.name];
    ctx.strokeStyle = bone.colour;
    ctx.lineWidth = bone.name === S.selected ? 2.5 * lw : lw;
    ctx.setLineDash(info.source === "result" ? [] : [6 / v.zoom, 4 / v.zoom]);
    ctx.beginPath();
    for (let i = 0; i < seg.length; i += 4) {
      ctx.moveTo(seg[i] + 0.5, seg[i + 1] + 0.5);
      ctx.lineTo(seg[i + 2] + 0.5, seg[i + 3] + 0.5);
    }
    ctx.stroke();
  }
  ctx.setLineDash([]);
  drawPicks(v);
}

function drawPicks(v) {
  const ctx = v.ctx, r = 6 / v.zoom;
  ctx.lineWidth = 1.5 / v.zoom;
  ctx.font = `${12 / v.zoom}px sans-serif`;
  for (const p of S.picks) {
    if (p.frame !== S.frame || p.camera !== v.cam.name) continue;
    const x = p.u + 0.5, y = p.v + 0.5;
    ctx.strokeStyle = "#ff0";
    ctx.beginPath();
    ctx.moveTo(x - r, y); ctx.lineTo(x + r, y); ctx.moveTo(x, y - r); ctx.lineTo(x, y + r);
    ctx.stroke();
    ctx.fillStyle = "#ff0";
    ctx.fillText(`${p.bone}:${p.landmark}`, x + r, y - r);
  }
  if (!$("pick-mode").checked || !S.projected) return;
  const where = S.projected[v.cam.name] || {};
  const chosen = $("landmark").value;
  for (const [name, uv] of Object.entries(where)) {
    ctx.strokeStyle = name === chosen ? "#0ff" : "#688";
    ctx.beginPath();
    ctx.arc(uv[0] + 0.5, uv[1] + 0.5, r * 0.7, 0, 2 * Math.PI);
    ctx.stroke();
  }
}

function drawAll() { S.views.forEach(drawView); }

// ---------------------------------------------------------------- frames
async function showFrame(k) {
  const n = S.meta.n_frames;
  k = Math.min(Math.max(Math.round(k), 0), n - 1);
  S.frame = k;
  const token = ++S.token;
  const t0 = performance.now();
  $("slider").value = k;
  $("frame-number").value = k;
  drawTimeline();
  drawPlots();
  const images = Promise.all(S.views.map(
    (v) => loadImage(`/api/frames/${k}/views/${encodeURIComponent(v.cam.name)}`)));
  const state = frameState(k);
  const projected = S.selected && $("pick-mode").checked
    ? api(`/api/frames/${k}/landmarks/${encodeURIComponent(S.selected)}`) : null;
  let imgs, fs, proj;
  try {
    [imgs, fs, proj] = await Promise.all([images, state, projected]);
  } catch (err) {
    if (token === S.token) $("job").textContent = `frame ${k}: ${err.message}`;
    return;
  }
  if (token !== S.token) return;  // a later frame was asked for meanwhile
  S.views.forEach((v, i) => { v.img = imgs[i]; });
  S.fs = fs;
  S.projected = proj;
  drawAll();
  updateBoneTable();
  S.lastMs = performance.now() - t0;
  S.shown = k;
  $("frame-ms").textContent = `${S.lastMs.toFixed(0)} ms`;
  document.body.dataset.shownFrame = String(k);
}

async function refreshFrame() {  // same frame, new poses (after a nudge or a job)
  const fs = await frameState(S.frame);
  if (fs.frame !== S.frame) return;
  S.fs = fs;
  if (S.selected && $("pick-mode").checked) {
    S.projected = await api(`/api/frames/${S.frame}/landmarks/${encodeURIComponent(S.selected)}`);
  }
  drawAll();
  updateBoneTable();
}

async function play() {
  S.playing = !S.playing;
  $("play").innerHTML = S.playing ? "&#10074;&#10074;" : "&#9654;";
  const dt = 1000 / (S.meta.frame_rate || 10);
  while (S.playing) {
    const t0 = performance.now();
    const next = S.frame + 1 >= S.meta.n_frames ? 0 : S.frame + 1;
    await showFrame(next);
    const wait = dt - (performance.now() - t0);
    if (wait > 0) await new Promise((r) => setTimeout(r, wait));
  }
}

// ---------------------------------------------------------------- bones and correction
function buildBoneTable() {
  const body = $("bones").querySelector("tbody");
  S.meta.bones.forEach((bone, i) => {
    S.visible[bone.name] = true;
    const tr = document.createElement("tr");
    tr.dataset.bone = bone.name;
    tr.innerHTML = `<td><input type="checkbox" checked title="show ${bone.name}"></td>
      <td class="name"><span class="swatch" style="background:${bone.colour}"></span>${i + 1}
      ${bone.name}</td><td class="score"></td><td class="status"></td>`;
    tr.querySelector("input").addEventListener("change", (e) => {
      S.visible[bone.name] = e.target.checked;
      drawAll();
    });
    tr.querySelector(".name").addEventListener("click", () => selectBone(bone.name));
    body.append(tr);
  });
}

function updateBoneTable() {
  for (const tr of $("bones").querySelectorAll("tbody tr")) {
    const info = S.fs.bones[tr.dataset.bone];
    tr.querySelector(".score").textContent = info.score == null ? "-" : info.score.toFixed(3);
    let status = info.status || "no pose";
    if (info.source !== "result") status += ` (shown: ${info.source})`;
    tr.querySelector(".status").textContent = status;
    tr.classList.toggle("selected", tr.dataset.bone === S.selected);
  }
}

function selectBone(name) {
  S.selected = name;
  $("selected-bone").textContent = name ? `: ${name}` : "";
  const sel = $("landmark");
  sel.innerHTML = "";
  const bone = S.meta.bones.find((b) => b.name === name);
  for (const lm of Object.keys(bone ? bone.landmarks : {})) {
    const o = document.createElement("option");
    o.value = lm;
    o.textContent = lm;
    sel.append(o);
  }
  if (S.fs) updateBoneTable();
  refreshFrame();
}

function buildNudges() {
  const names = {tx: "x mm", ty: "y mm", tz: "z mm", rx: "rot x", ry: "rot y", rz: "rot z"};
  for (const axis of S.meta.nudge_axes) {
    const label = document.createElement("span");
    label.textContent = names[axis];
    const minus = document.createElement("button");
    minus.textContent = "\u2212";
    minus.dataset.axis = axis;
    minus.dataset.sign = "-1";
    const plus = document.createElement("button");
    plus.textContent = "+";
    plus.dataset.axis = axis;
    plus.dataset.sign = "1";
    for (const b of [minus, plus]) {
      b.addEventListener("click", () => nudge(axis, Number(b.dataset.sign)));
    }
    $("nudges").append(label, minus, plus);
  }
}

async function nudge(axis, sign) {
  if (!S.selected) { $("job").textContent = "select a bone first (click its name or 1-9)"; return; }
  const step = Number(axis[0] === "t" ? $("step-mm").value : $("step-deg").value);
  const frame = S.frame;
  try {
    const fs = await api("/api/nudge", {frame, bone: S.selected, axis, amount: sign * step,
      contours: false});
    fs.contours = await contours(frame);
    if (fs.frame === S.frame) { S.fs = fs; drawAll(); updateBoneTable(); }
    scheduleSeries();
  } catch (err) { $("job").textContent = err.message; }
}

// ---------------------------------------------------------------- background runs
async function startJob(path, body) {
  try {
    const doc = await api(path, body);
    S.job = doc.job;
    $("stop-job").disabled = false;
    pollJob(doc.job);
  } catch (err) { $("job").textContent = err.message; }
}

async function pollJob(id) {
  let last = -1;
  for (;;) {
    const job = await api(`/api/jobs/${id}`);
    const pct = Math.round(job.progress * 100);
    $("job").textContent = `${job.description}: ${job.state} ${pct}% ${job.message || ""}` +
      (job.error ? ` ${job.error}` : "");
    document.body.dataset.jobState = job.state;
    if (job.kind === "track" && job.progress !== last) { last = job.progress; scheduleSeries(); }
    if (!["queued", "running"].includes(job.state)) {
      $("stop-job").disabled = true;
      S.job = null;
      await refreshFrame();
      await loadSeries();
      document.body.dataset.jobDone = String(id);
      return job;
    }
    await new Promise((r) => setTimeout(r, 400));
    if (job.kind === "track") refreshFrame();
  }
}

// ---------------------------------------------------------------- landmark picks
async function pickAt(v, e) {
  if (!S.selected) { $("job").textContent = "select a bone, then a landmark, then click"; return; }
  const landmark = $("landmark").value;
  if (!landmark) return;
  const [u, vv] = imageUV(v, e);
  try {
    S.picks = await api("/api/picks", {frame: S.frame, bone: S.selected, landmark,
      camera: v.cam.name, u: Math.round(u * 100) / 100, v: Math.round(vv * 100) / 100});
    renderPicks();
    drawAll();
  } catch (err) { $("job").textContent = err.message; }
}

function renderPicks() {
  const ul = $("picks");
  ul.innerHTML = "";
  for (const p of S.picks) {
    const li = document.createElement("li");
    li.textContent = `frame ${p.frame} ${p.bone} ${p.landmark} ${p.camera} ` +
      `(${p.u.toFixed(1)}, ${p.v.toFixed(1)}) `;
    const x = document.createElement("button");
    x.textContent = "\u00d7";
    x.title = "remove this pick";
    x.addEventListener("click", async () => {
      S.picks = await api("/api/picks/remove", {frame: p.frame, bone: p.bone,
        landmark: p.landmark, camera: p.camera});
      renderPicks();
      drawAll();
    });
    li.append(x);
    ul.append(li);
  }
}

// ---------------------------------------------------------------- timeline and plots
let seriesTimer = null;
function scheduleSeries() {
  clearTimeout(seriesTimer);
  seriesTimer = setTimeout(loadSeries, 300);
}

async function loadSeries() {
  S.series = await api("/api/series");
  const sel = $("joint");
  const keep = sel.value;
  sel.innerHTML = "";
  S.series.joints.forEach((j, i) => {
    const o = document.createElement("option");
    o.value = String(i);
    o.textContent = j.name;
    sel.append(o);
  });
  if (keep && Number(keep) < S.series.joints.length) sel.value = keep;
  drawTimeline();
  drawPlots();
}

function fitCanvas(c) {
  const w = Math.max(50, Math.round(c.clientWidth));
  if (c.width !== w) c.width = w;
}

function drawTimeline() {
  const c = $("timeline");
  fitCanvas(c);
  const ctx = c.getContext("2d"), n = S.meta.n_frames, w = c.width;
  ctx.clearRect(0, 0, w, c.height);
  const x = (k) => (n > 1 ? (k / (n - 1)) * (w - 4) + 2 : w / 2);
  if (S.series) {
    ctx.fillStyle = "#d33";
    for (const k of S.series.flagged) ctx.fillRect(x(k) - 1, 2, 3, c.height - 4);
  }
  ctx.fillStyle = "#fff";
  ctx.fillRect(x(S.frame) - 1, 0, 2, c.height);
}

function drawPlot(c, lines) {
  fitCanvas(c);
  const ctx = c.getContext("2d"), n = S.meta.n_frames, w = c.width, h = c.height;
  ctx.clearRect(0, 0, w, h);
  let lo = Infinity, hi = -Infinity;
  for (const l of lines) for (const y of l.values) if (y != null) { lo = Math.min(lo, y); hi = Math.max(hi, y); }
  const x = (k) => (n > 1 ? (k / (n - 1)) * (w - 40) + 34 : w / 2);
  if (!(hi >= lo)) { lo = 0; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const y = (val) => h - 12 - ((val - lo) / (hi - lo)) * (h - 22);
  ctx.fillStyle = "#888";
  ctx.font = "10px sans-serif";
  ctx.fillText(hi.toPrecision(3), 2, 12);
  ctx.fillText(lo.toPrecision(3), 2, h - 12);
  if (S.series) {
    ctx.fillStyle = "rgba(220,50,50,0.25)";
    for (const k of S.series.flagged) ctx.fillRect(x(k) - 1, 0, 3, h);
  }
  for (const l of lines) {
    ctx.strokeStyle = l.colour;
    ctx.lineWidth = 1.3;
    ctx.beginPath();
    let pen = false;
    l.values.forEach((val, k) => {
      if (val == null) { pen = false; return; }
      if (pen) ctx.lineTo(x(k), y(val)); else ctx.moveTo(x(k), y(val));
      pen = true;
    });
    ctx.stroke();
  }
  ctx.strokeStyle = "#fff";
  ctx.beginPath();
  ctx.moveTo(x(S.frame), 0);
  ctx.lineTo(x(S.frame), h);
  ctx.stroke();
  c.onclick = (e) => {
    const r = c.getBoundingClientRect();
    const px = (e.clientX - r.left) * c.width / r.width;
    showFrame(((px - 34) / (w - 40)) * (n - 1));
  };
}

function drawPlots() {
  if (!S.series) return;
  drawPlot($("plot-scores"), S.meta.bones.map((b) => ({
    colour: b.colour, values: S.series.scores[b.name]})));
  const joint = S.series.joints[Number($("joint").value || 0)];
  const colours = ["#e66", "#6e6", "#69f"];
  drawPlot($("plot-angles"), joint ? [0, 1, 2].map((i) => ({
    colour: colours[i], values: joint.angles_deg.map((a) => a[i])})) : []);
}

// ---------------------------------------------------------------- keys and start
const KEYS = {j: ["x", -1], l: ["x", 1], i: ["y", 1], k: ["y", -1], u: ["z", -1], o: ["z", 1]};

function onKey(e) {
  const t = e.target;
  if (t.tagName === "INPUT" && t.type !== "range" && t.type !== "checkbox") return;
  if (t.tagName === "SELECT") return;
  const step = e.shiftKey ? 10 : 1;
  if (e.key === "ArrowRight") showFrame(S.frame + step);
  else if (e.key === "ArrowLeft") showFrame(S.frame - step);
  else if (e.key === "Home") showFrame(0);
  else if (e.key === "End") showFrame(S.meta.n_frames - 1);
  else if (e.key === " ") play();
  else if (e.key === "r" || e.key === "R") $("register").click();
  else if (/^[1-9]$/.test(e.key) && S.meta.bones[Number(e.key) - 1]) {
    selectBone(S.meta.bones[Number(e.key) - 1].name);
  } else if (KEYS[e.key.toLowerCase()]) {
    const [axis, sign] = KEYS[e.key.toLowerCase()];
    nudge((e.shiftKey ? "r" : "t") + axis, sign);
  } else return;
  e.preventDefault();
}

async function main() {
  S.meta = await api("/api/meta");
  document.title = `fluorotrack view: ${S.meta.trial}`;
  $("trial-name").textContent = S.meta.trial;
  $("slider").max = S.meta.n_frames - 1;
  $("frame-number").max = S.meta.n_frames - 1;
  $("frame-count").textContent = S.meta.n_frames;
  $("picks-file").textContent = S.meta.picks;
  $("files").innerHTML = `result: <a href="/files/result/poses.csv">${S.meta.result}</a>;
    replaced rows: <a href="/files/result/poses.replaced.csv">${S.meta.replaced}</a>`;
  S.views = S.meta.cameras.map(makeView);
  buildBoneTable();
  buildNudges();
  $("slider").addEventListener("input", (e) => showFrame(Number(e.target.value)));
  $("frame-number").addEventListener("change", (e) => showFrame(Number(e.target.value)));
  $("prev").addEventListener("click", () => showFrame(S.frame - 1));
  $("next").addEventListener("click", () => showFrame(S.frame + 1));
  $("play").addEventListener("click", play);
  $("register").addEventListener("click", () => startJob("/api/register", {frame: S.frame}));
  $("track-fwd").addEventListener("click",
    () => startJob("/api/track", {frame: S.frame, direction: "forward"}));
  $("track-back").addEventListener("click",
    () => startJob("/api/track", {frame: S.frame, direction: "backward"}));
  $("stop-job").addEventListener("click", () => S.job && api(`/api/jobs/${S.job}/cancel`, {}));
  $("pick-mode").addEventListener("change", refreshFrame);
  $("landmark").addEventListener("change", drawAll);
  $("joint").addEventListener("change", drawPlots);
  $("timeline").addEventListener("click", (e) => {
    const r = e.target.getBoundingClientRect();
    showFrame(((e.clientX - r.left) / r.width) * (S.meta.n_frames - 1));
  });
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", () => { drawTimeline(); drawPlots(); });
  S.picks = await api("/api/picks");
  renderPicks();
  await loadSeries();
  await showFrame(0);
  document.body.dataset.ready = "1";
}

main().catch((err) => { document.body.dataset.error = err.message; console.error(err); });
