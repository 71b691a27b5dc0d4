// lcec toolbox page: projects the LiDAR points itself (so a nudge redraws at
// once), asks the server for everything that needs the calibration core.
"use strict";

const $ = (id) => document.getElementById(id);
const ui = {
  state: null, frame: 0, image: null, pixels: null, points: null, lip: null,
  zoom: 1, pan: [0, 0], pairs: [], pendingImagePoint: null, view: "overlay",
  orbit: { yaw: 0.6, pitch: 0.3, distance: 25 },
};

async function api(path, body, headers) {
  const options = body === undefined ? {} : {
    method: "POST", headers: Object.assign({ "content-type": "application/json" }, headers || {}),
    body: JSON.stringify(body),
  };
  const response = await fetch(path, options);
  const data = await response.json();
  if (!response.ok) throw new Error(data.error || response.statusText);
  return data;
}

function status(text) { $("status").textContent = text; }

// --- camera model (pinhole + plumb_bob + equidistant), as lcec::geometry ---
function project(camera, x, y, z) {
  if (z <= 0.05) return null;
  let a = x / z, b = y / z;
  const d = camera.distortion;
  if (d.model === "plumb_bob") {
    const [k1, k2, p1, p2, k3] = d.k, r2 = a * a + b * b;
    const radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const a2 = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a);
    b = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b;
    a = a2;
  } else if (d.model === "equidistant") {
    const r = Math.hypot(a, b);
    if (r > 1e-12) {
      const t = Math.atan(r), t2 = t * t, [k1, k2, k3, k4] = d.k;
      const s = t * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) / r;
      a *= s; b *= s;
    }
  }
  return [camera.fx * a + camera.cx, camera.fy * b + camera.cy];
}

function transform() { return ui.state.T_camera_lidar; }

// 256-entry colour ramp (jet-like), RGB bytes.
const RAMP = (() => {
  const ramp = new Uint8Array(256 * 3);
  for (let i = 0; i < 256; i++) {
    const v = i / 255, c = (k) => Math.round(255 * Math.min(1, Math.max(0, 1.5 - Math.abs(4 * v - k))));
    ramp.set([c(3), c(2), c(1)], i * 3);
  }
  return ramp;
})();

// Draws image + points into an offscreen buffer at the image's resolution (a
// z-buffer keeps the nearest point per pixel, no sorting), then shows it through
// the zoom/pan transform. One pass over the points, no per-point strings.
function drawOverlay() {
  if (!ui.state || !ui.pixels || !ui.points) return;
  const { width, height } = ui.state.frames[ui.frame];
  const T = transform(), cam = ui.state.frames[ui.frame].camera, p = ui.points;
  const size = Number($("size").value), half = (size / 2) | 0, alpha = Number($("blend").value) / 100;
  const byDepth = $("colour").value === "depth";
  const out = new ImageData(new Uint8ClampedArray(ui.pixels.data), width, height), data = out.data;
  const depth = new Float32Array(width * height).fill(Infinity);
  let maxIntensity = 1;
  for (let i = 3; i < p.length; i += 4) if (p[i] > maxIntensity) maxIntensity = p[i];
  const logMax = Math.log(60);
  let drawn = 0;
  for (let i = 0; i < p.length; i += 4) {
    const x = T[0][0] * p[i] + T[0][1] * p[i + 1] + T[0][2] * p[i + 2] + T[0][3];
    const y = T[1][0] * p[i] + T[1][1] * p[i + 1] + T[1][2] * p[i + 2] + T[1][3];
    const z = T[2][0] * p[i] + T[2][1] * p[i + 1] + T[2][2] * p[i + 2] + T[2][3];
    const px = project(cam, x, y, z);
    if (!px || px[0] < 0 || px[1] < 0 || px[0] >= width || px[1] >= height) continue;
    drawn++;
    const value = byDepth ? Math.log(z) / logMax : p[i + 3] / maxIntensity;
    const c = 3 * Math.min(255, Math.max(0, (value * 255) | 0));
    const u0 = Math.max(0, (px[0] | 0) - half), v0 = Math.max(0, (px[1] | 0) - half);
    const u1 = Math.min(width, u0 + size), v1 = Math.min(height, v0 + size);
    for (let v = v0; v < v1; v++) {
      for (let u = u0; u < u1; u++) {
        const k = v * width + u;
        if (z >= depth[k]) continue;
        depth[k] = z;
        const o = 4 * k, src = ui.pixels.data;
        data[o] = src[o] + alpha * (RAMP[c] - src[o]);
        data[o + 1] = src[o + 1] + alpha * (RAMP[c + 1] - src[o + 1]);
        data[o + 2] = src[o + 2] + alpha * (RAMP[c + 2] - src[o + 2]);
      }
    }
  }
  ui.buffer = ui.buffer || document.createElement("canvas");
  ui.buffer.width = width; ui.buffer.height = height;
  ui.buffer.getContext("2d").putImageData(out, 0, 0);
  const canvas = $("overlay"), ctx = canvas.getContext("2d");
  canvas.width = width; canvas.height = height;
  ctx.setTransform(ui.zoom, 0, 0, ui.zoom, ui.pan[0], ui.pan[1]);
  ctx.drawImage(ui.buffer, 0, 0);
  ctx.strokeStyle = "#ff0"; ctx.lineWidth = 2 / ui.zoom;
  for (const pair of ui.pairs) ctx.strokeRect(pair.image[0] - 4, pair.image[1] - 4, 8, 8);
  if (ui.pendingImagePoint) { ctx.strokeStyle = "#f0f"; ctx.strokeRect(ui.pendingImagePoint[0] - 5, ui.pendingImagePoint[1] - 5, 10, 10); }
  canvas.dataset.points = String(drawn);
}

async function drawLip() {
  const lip = new Image();
  lip.src = `/api/frame/${ui.frame}/lip.png?t=${Date.now()}`;
  await lip.decode();
  ui.lip = lip;
  const { width, height } = ui.state.frames[ui.frame];
  for (const [id, image] of [["lip-image", ui.image], ["lip", lip]]) {
    const canvas = $(id), ctx = canvas.getContext("2d");
    canvas.width = width; canvas.height = height;
    ctx.globalAlpha = 1;
    ctx.drawImage(image, 0, 0);
    if (id === "lip" && $("lip-blend").checked) { ctx.globalAlpha = 0.5; ctx.drawImage(ui.image, 0, 0); ctx.globalAlpha = 1; }
    ctx.strokeStyle = "#ff0";
    for (const pair of ui.pairs) {
      const [x, y] = id === "lip" ? pair.lip : pair.image;
      ctx.strokeRect(x - 4, y - 4, 8, 8);
    }
  }
}

function drawCloud() { // orbit view of the cloud, coloured by the image under the current extrinsic
  if (!ui.points || !ui.pixels) return;
  const canvas = $("cloud"), ctx = canvas.getContext("2d"), p = ui.points, T = transform();
  const cam = ui.state.frames[ui.frame].camera, { width, height } = ui.state.frames[ui.frame];
  ctx.fillStyle = "#000"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  const { yaw, pitch, distance } = ui.orbit, cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
  const f = canvas.height, image = ui.pixels.data;
  for (let i = 0; i < p.length; i += 4) {
    const x = T[0][0] * p[i] + T[0][1] * p[i + 1] + T[0][2] * p[i + 2] + T[0][3];
    const y = T[1][0] * p[i] + T[1][1] * p[i + 1] + T[1][2] * p[i + 2] + T[1][3];
    const z = T[2][0] * p[i] + T[2][1] * p[i + 1] + T[2][2] * p[i + 2] + T[2][3];
    const px = project(cam, x, y, z);
    let colour = "#555";
    if (px && px[0] >= 0 && px[1] >= 0 && px[0] < width && px[1] < height) {
      const k = ((px[1] | 0) * width + (px[0] | 0)) * 4;
      colour = `rgb(${image[k]},${image[k + 1]},${image[k + 2]})`;
    }
    // The LiDAR frame (x forward, y left, z up) seen from the orbiting viewer.
    const lx = p[i], ly = p[i + 1], lz = p[i + 2];
    const rx = cy * ly - sy * lx, ry = -(cy * lx + sy * ly);
    const depth = cp * -ry + sp * lz + distance, up = cp * lz - sp * -ry;
    if (depth < 0.5) continue;
    ctx.fillStyle = colour;
    ctx.fillRect(canvas.width / 2 - f * rx / depth, canvas.height / 2 - f * up / depth, 2, 2);
  }
}

function redraw() {
  drawOverlay();
  if (ui.view === "lip") drawLip();
  if (ui.view === "cloud") drawCloud();
  showState();
}

function showState() {
  const s = ui.state, pose = s.pose, e = s.errors;
  const fmt = (v, n) => (v === null || v === undefined ? "–" : Number(v).toFixed(n));
  const errorsText = (x) => (x ? `${fmt(x.e_r_deg, 3)}° / ${fmt(x.e_t_m, 4)} m` : "no ground truth");
  const c = s.calibration;
  const lines = [
    `yaw ${fmt(pose.yaw_deg, 3)}°  pitch ${fmt(pose.pitch_deg, 3)}°  roll ${fmt(pose.roll_deg, 3)}°`,
    `camera centre (LiDAR frame) ${pose.centre_m.map((v) => fmt(v, 4)).join(", ")} m`,
    `vs ground truth: current ${errorsText(e.current)}, initial ${errorsText(e.initial)}` + (e.auto ? `, auto ${errorsText(e.auto)}` : ""),
    `undo ${s.undo}, redo ${s.redo}`,
  ];
  if (c.state === "done") {
    const d = c.diagnostics;
    lines.push(`calibration ${fmt(c.seconds, 2)} s: ${d.correspondences} correspondences, ${d.inliers} inliers, ε ${fmt(d.mean_error_px, 2)} px, NID ${fmt(d.start_nid, 4)} → ${fmt(d.final_nid, 4)}`);
    lines.push(`1-σ rotation ${JSON.stringify(d.rotation_sigma_deg)}°, translation ${JSON.stringify(d.translation_sigma_m)} m`);
    d.iterations.forEach((it, k) => lines.push(`  iteration ${k}: masks ${it.lip_masks}/${it.rgb_masks}, matches ${it.mask_matches}, correspondences ${it.correspondences}, inliers ${it.inliers}, ε ${fmt(it.mean_error_px, 2)} px, NID ${fmt(it.nid, 4)}`));
    if (d.warnings && d.warnings.length) lines.push(`warnings: ${d.warnings.join("; ")}`);
  } else if (c.state === "failed") {
    lines.push(`calibration failed: ${c.message}`);
  }
  $("diag").textContent = lines.join("\n");
  $("calib-status").textContent = c.state === "running" ? `running ${fmt(c.elapsed_s, 1)} s` : c.state === "done" ? `done in ${fmt(c.seconds, 2)} s` : c.state;
  $("calib-progress").hidden = c.state !== "running";
  const iterations = c.state === "done" ? c.iterations : 0;
  if ($("iteration").options.length !== iterations) {
    $("iteration").innerHTML = "";
    for (let k = 0; k < iterations; k++) $("iteration").add(new Option(String(k), String(k)));
    showPictures();
  }
}

function showPictures() {
  const k = $("iteration").value;
  for (const name of ["rgb_masks", "lip_masks", "matches"]) {
    const img = $(`pic-${name}`);
    if (k === "") img.removeAttribute("src"); else img.src = `/api/iteration/${k}/${name}.png`;
  }
}

// Requests that change or read the session state run one at a time, in the
// order they were made. Fetches may be answered out of order (a slider dragged
// three steps sends three nudges at once), and the page would then show an older
// state than the server holds.
let sessionQueue = Promise.resolve();
function inOrder(task) {
  const run = sessionQueue.then(task);
  sessionQueue = run.catch(() => {});
  return run;
}

function change(path, body) {
  return inOrder(async () => {
    try {
      ui.state = await api(path, body === undefined ? {} : body);
      redraw();
      return ui.state;
    } catch (err) { status(err.message); return null; }
  });
}

async function loadFrame(index) {
  ui.frame = index;
  const image = new Image();
  image.src = `/api/frame/${index}/image.png`;
  await image.decode();
  ui.image = image;
  const offscreen = document.createElement("canvas");
  offscreen.width = image.width; offscreen.height = image.height;
  offscreen.getContext("2d").drawImage(image, 0, 0);
  ui.pixels = offscreen.getContext("2d").getImageData(0, 0, image.width, image.height);
  const response = await fetch(`/api/frame/${index}/points.bin`);
  ui.points = new Float32Array(await response.arrayBuffer());
  redraw();
  status(`${ui.state.frames[index].name}: ${ui.points.length / 4} points`);
}

const AXES = [["yaw", "A", "D"], ["pitch", "S", "W"], ["roll", "Q", "E"], ["x", "J", "L"], ["y", "K", "I"], ["z", "U", "O"]];

function nudge(axis, sign) {
  const rotation = ["yaw", "pitch", "roll"].includes(axis);
  const step = Number($(rotation ? "rot-step" : "trans-step").value);
  return change("/api/nudge", { axis, amount: sign * step });
}

function canvasPoint(canvas, event, withView) {
  const r = canvas.getBoundingClientRect();
  let x = (event.clientX - r.left) * canvas.width / r.width, y = (event.clientY - r.top) * canvas.height / r.height;
  if (withView) { x = (x - ui.pan[0]) / ui.zoom; y = (y - ui.pan[1]) / ui.zoom; }
  return [x, y];
}

function showPairs() {
  $("pairs").innerHTML = "";
  for (const p of ui.pairs) {
    const li = document.createElement("li");
    li.textContent = `image (${p.image.map((v) => v.toFixed(1)).join(", ")}) ↔ LIP (${p.lip.join(", ")})`;
    $("pairs").append(li);
  }
}

function wire() {
  for (const [axis, minusKey, plusKey] of AXES) {
    const row = $("nudges").insertRow();
    row.insertCell().textContent = axis;
    for (const [sign, label, key] of [[-1, "−", minusKey], [1, "+", plusKey]]) {
      const button = document.createElement("button");
      button.id = `${axis}-${sign > 0 ? "plus" : "minus"}`;
      button.textContent = `${label} (${key})`;
      button.onclick = () => nudge(axis, sign);
      row.insertCell().append(button);
    }
    // A slider moves by whole steps while dragged and springs back to 0 on release.
    const slider = document.createElement("input");
    Object.assign(slider, { type: "range", min: -10, max: 10, step: 1, value: 0, id: `${axis}-slider`, title: "drag: ±10 steps" });
    let at = 0;
    slider.oninput = () => { const delta = Number(slider.value) - at; at = Number(slider.value); if (delta) nudge(axis, delta); };
    slider.onchange = () => { slider.value = 0; at = 0; };
    row.insertCell().append(slider);
  }
  document.addEventListener("keydown", (event) => {
    if (event.target.tagName === "INPUT" || event.ctrlKey || event.metaKey) return;
    for (const [axis, minusKey, plusKey] of AXES) {
      if (event.key.toUpperCase() === minusKey) nudge(axis, -1);
      if (event.key.toUpperCase() === plusKey) nudge(axis, 1);
    }
    if (event.key === "z") change("/api/undo");
    if (event.key === "y") change("/api/redo");
  });
  $("undo").onclick = () => change("/api/undo");
  $("redo").onclick = () => change("/api/redo");
  $("reset-initial").onclick = () => change("/api/reset", { to: "initial" });
  $("reset-auto").onclick = () => change("/api/reset", { to: "auto" });
  $("calibrate").onclick = async () => {
    if (await change("/api/calibrate")) poll();
  };
  for (const id of ["colour", "size", "blend"]) $(id).oninput = drawOverlay;
  $("lip-blend").onchange = drawLip;
  $("iteration").onchange = showPictures;
  $("frame").onchange = () => loadFrame(Number($("frame").value));
  for (const button of document.querySelectorAll("nav button")) {
    button.onclick = () => {
      ui.view = button.dataset.view;
      for (const b of document.querySelectorAll("nav button")) b.classList.toggle("active", b === button);
      for (const v of document.querySelectorAll(".view")) v.hidden = v.id !== `view-${ui.view}`;
      redraw();
    };
  }
  const overlay = $("overlay");
  overlay.addEventListener("wheel", (event) => {
    event.preventDefault();
    const [x, y] = canvasPoint(overlay, event, false), factor = event.deltaY < 0 ? 1.25 : 0.8;
    ui.pan = [x - (x - ui.pan[0]) * factor, y - (y - ui.pan[1]) * factor];
    ui.zoom *= factor;
    drawOverlay();
  });
  let drag = null;
  overlay.addEventListener("mousedown", (event) => { drag = [event.clientX, event.clientY, false]; });
  overlay.addEventListener("mousemove", (event) => {
    if (!drag) return;
    const r = overlay.getBoundingClientRect(), s = overlay.width / r.width;
    ui.pan[0] += (event.clientX - drag[0]) * s; ui.pan[1] += (event.clientY - drag[1]) * s;
    drag = [event.clientX, event.clientY, true];
    drawOverlay();
  });
  overlay.addEventListener("mouseup", (event) => {
    const moved = drag && drag[2];
    drag = null;
    if (!moved && $("pick").checked) { ui.pendingImagePoint = canvasPoint(overlay, event, true); drawOverlay(); status("now click the same point in the LIP view"); }
  });
  $("lip").addEventListener("click", (event) => {
    if (!$("pick").checked || !ui.pendingImagePoint) return;
    const [x, y] = canvasPoint($("lip"), event, false);
    ui.pairs.push({ image: ui.pendingImagePoint, lip: [Math.round(x), Math.round(y)] });
    ui.pendingImagePoint = null;
    showPairs(); drawLip(); drawOverlay();
  });
  $("clear-pairs").onclick = () => { ui.pairs = []; showPairs(); redraw(); };
  $("solve").onclick = async () => {
    const result = await change("/api/pnp", { frame: ui.frame, pairs: ui.pairs });
    if (result) { $("pnp-result").textContent = `ε ${Number(result.pnp.mean_error_px).toFixed(2)} px over ${result.pnp.pairs} pairs`; ui.pairs = []; showPairs(); }
  };
  $("show-export").onclick = async () => {
    const response = await fetch(`/api/export?format=${$("format").value}`);
    $("save-result").textContent = await response.text();
  };
  $("save").onclick = async () => {
    try {
      const result = await api("/api/save", { format: $("format").value }, { "x-lcec-token": $("token").value });
      $("save-result").textContent = `saved ${result.saved}\n${result.text}`;
    } catch (err) { $("save-result").textContent = `not saved: ${err.message}`; }
  };
  const cloud = $("cloud");
  let orbit = null;
  cloud.addEventListener("mousedown", (event) => { orbit = [event.clientX, event.clientY]; });
  cloud.addEventListener("mouseup", () => { orbit = null; });
  cloud.addEventListener("mousemove", (event) => {
    if (!orbit) return;
    ui.orbit.yaw += (event.clientX - orbit[0]) * 0.01;
    ui.orbit.pitch = Math.max(-1.4, Math.min(1.4, ui.orbit.pitch + (event.clientY - orbit[1]) * 0.01));
    orbit = [event.clientX, event.clientY];
    drawCloud();
  });
  cloud.addEventListener("wheel", (event) => { event.preventDefault(); ui.orbit.distance *= event.deltaY < 0 ? 0.8 : 1.25; drawCloud(); });
}

async function poll() {
  ui.state = await inOrder(() => api("/api/state"));
  showState();
  if (ui.state.calibration.state === "running") setTimeout(poll, 300);
  else redraw();
}

async function start() {
  wire();
  ui.state = await api("/api/state");
  ui.state.frames.forEach((f, i) => $("frame").add(new Option(f.name, String(i))));
  await loadFrame(0);
}

start().catch((err) => status(`error: ${err.message}`));
