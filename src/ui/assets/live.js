// lcecd live page: polls /api/live every second.
"use strict";

const $ = (id) => document.getElementById(id);
let previous = null, latest = null;

function plot(history) {
  const canvas = $("plot"), ctx = canvas.getContext("2d");
  ctx.fillStyle = "#111"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!history.length) return;
  const top = Math.max(12, ...history.map((s) => s.evidence)) * 1.1;
  const y = (v) => canvas.height - (v / top) * canvas.height;
  for (const [level, colour] of [[5, "#a80"], [10, "#c33"]]) {
    ctx.strokeStyle = colour; ctx.beginPath(); ctx.moveTo(0, y(level)); ctx.lineTo(canvas.width, y(level)); ctx.stroke();
  }
  const t0 = history[0].unix_s, span = Math.max(1, history[history.length - 1].unix_s - t0);
  ctx.strokeStyle = "#4bf"; ctx.beginPath();
  history.forEach((s, i) => {
    const x = ((s.unix_s - t0) / span) * canvas.width;
    if (i === 0) ctx.moveTo(x, y(s.evidence)); else ctx.lineTo(x, y(s.evidence));
  });
  ctx.stroke();
}

async function refresh() {
  try {
    const live = await (await fetch("/api/live")).json();
    latest = live;
    $("status").textContent = `${live.state} — ${live.status}`;
    const faults = Object.entries(live.faults).map(([k, v]) => `${k}: ${v}`);
    $("summary").textContent = [
      `state ${live.state}, drift evidence ${Number(live.drift_evidence).toFixed(2)}`,
      `origin ${live.origin}; last verdict ${live.last_verdict || "–"}`,
      `faults: ${faults.length ? faults.join("; ") : "none"}`,
      `sync: ${live.sync.pairs} pairs, skew ${(live.sync_skew_s * 1000).toFixed(1)} ms, unpaired ${live.sync.unpaired_frames} frames / ${live.sync.unpaired_windows} windows`,
      `T_camera_lidar:`, ...(live.extrinsic || []).map((r) => r.map((v) => v.toFixed(5)).join("  ")),
    ].join("\n");
    if (previous) {
      const dt = live.uptime_s - previous.uptime_s, c = live.counters, p = previous.counters;
      const rate = (k) => ((c[k] - p[k]) / dt).toFixed(0);
      $("rates").textContent = `LiDAR ${rate("lidar_packets")} packets/s, ${rate("lidar_points")} points/s\ncamera ${rate("camera_frames")} frames/s\npublished ${rate("published")} messages/s`;
    }
    previous = live;
    plot(live.drift_history);
    $("decisions").textContent = live.decisions.slice().reverse()
      .map((d) => `${new Date(d.unix_s * 1000).toISOString()} ${d.decision} (${d.origin}): ${d.why}`).join("\n") || "none yet";
    $("overlay").src = `/api/live/overlay.png?t=${Date.now()}`;
  } catch (err) { $("status").textContent = `error: ${err.message}`; }
}

$("use-current").onclick = () => { if (latest) $("matrix").value = JSON.stringify(latest.extrinsic); };
$("publish").onclick = async () => {
  try {
    const response = await fetch("/api/publish", {
      method: "POST", headers: { "content-type": "application/json", "x-lcec-token": $("token").value },
      body: JSON.stringify({ T_camera_lidar: JSON.parse($("matrix").value) }),
    });
    const body = await response.json();
    $("publish-result").textContent = response.ok ? body.status : `refused: ${body.error}`;
  } catch (err) { $("publish-result").textContent = `refused: ${err.message}`; }
};
refresh();
setInterval(refresh, 1000);
