// The live map of CausalNav: the offline map, the Embodied Graph, the robot and what moves
// around it, the plan and the trajectory, and a goal box. Plain JavaScript drawn on a canvas,
// served by the retrieval service (nothing is fetched from anywhere else). Positions are the
// map frame's metres (x east, y north); the view maps them to pixels with pan and zoom.
"use strict";

const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const tooltip = document.getElementById("tooltip");
const $ = (id) => document.getElementById(id);

const state = {
  map: null,          // {buildings: [{name, ring}], paths: [[x, y]...], bounds}
  graph: null,        // {seq, nodes: [...], trail: [[x, y]...]}
  live: null,         // one frame from /v1/live
  answer: null,       // the last /v1/query answer: its hits are marked
  goalId: null,
  graphSeq: -1,
  graphFetchedAt: 0,
  frames: 0,
};
// the view: metres → pixels is (x - cx) * scale + w/2, (cy - y) * scale + h/2
const view = { cx: 0, cy: 0, scale: 2, fitted: false };

const LAYERS = [
  ["buildings", "buildings", true], ["paths", "footpaths", true], ["objects", "graph objects", true], ["places", "map places", false],
  ["clusters1", "clusters, level 1", true], ["clusters2", "clusters, level 2", false], ["clusters3", "clusters, level 3+", false],
  ["trail", "ego trail", true], ["movers", "movers", true], ["plan", "global plan", true], ["trajectory", "local trajectory", true],
];
const shown = {};
for (const [key, title, on] of LAYERS) {
  shown[key] = on;
  const label = document.createElement("label");
  label.innerHTML = `<input type="checkbox" id="layer-${key}" ${on ? "checked" : ""}> ${title}`;
  $("layers").appendChild(label);
  label.querySelector("input").addEventListener("change", (e) => { shown[key] = e.target.checked; draw(); });
}

function escapeHtml(text) {
  return String(text ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

// --- view ----------------------------------------------------------------------------------
function resize() {
  const ratio = window.devicePixelRatio || 1;
  canvas.width = canvas.clientWidth * ratio;
  canvas.height = canvas.clientHeight * ratio;
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  draw();
}
const px = (x, y) => [(x - view.cx) * view.scale + canvas.clientWidth / 2, (view.cy - y) * view.scale + canvas.clientHeight / 2];
const metres = (u, v) => [(u - canvas.clientWidth / 2) / view.scale + view.cx, view.cy - (v - canvas.clientHeight / 2) / view.scale];

function fitTo(x0, y0, x1, y1) {
  view.cx = (x0 + x1) / 2;
  view.cy = (y0 + y1) / 2;
  view.scale = Math.min(canvas.clientWidth / Math.max(x1 - x0, 20), canvas.clientHeight / Math.max(y1 - y0, 20)) * 0.9;
}

let drag = null;
canvas.addEventListener("mousedown", (e) => { drag = { u: e.offsetX, v: e.offsetY, cx: view.cx, cy: view.cy }; canvas.classList.add("dragging"); });
window.addEventListener("mouseup", () => { drag = null; canvas.classList.remove("dragging"); });
canvas.addEventListener("mousemove", (e) => {
  if (drag) {
    view.cx = drag.cx - (e.offsetX - drag.u) / view.scale;
    view.cy = drag.cy + (e.offsetY - drag.v) / view.scale;
    view.fitted = true;
    draw();
  } else {
    hover(e.offsetX, e.offsetY);
  }
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const [x, y] = metres(e.offsetX, e.offsetY);
  view.scale = Math.min(Math.max(view.scale * Math.exp(-e.deltaY * 0.0015), 0.05), 80);
  const [x2, y2] = metres(e.offsetX, e.offsetY);  // keep the point under the cursor in place
  view.cx += x - x2;
  view.cy += y - y2;
  view.fitted = true;
  draw();
}, { passive: false });
window.addEventListener("resize", resize);

// --- drawing -------------------------------------------------------------------------------
function polyline(points, stroke, width, dash) {
  if (!points || points.length < 2) return;
  ctx.beginPath();
  points.forEach(([x, y], i) => { const [u, v] = px(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
  ctx.strokeStyle = stroke;
  ctx.lineWidth = width;
  ctx.setLineDash(dash || []);
  ctx.stroke();
  ctx.setLineDash([]);
}

function dot(x, y, r, fill, stroke) {
  const [u, v] = px(x, y);
  ctx.beginPath();
  ctx.arc(u, v, r, 0, 2 * Math.PI);
  ctx.fillStyle = fill;
  ctx.fill();
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 1; ctx.stroke(); }
}

function clusterLayer(level) { return level <= 1 ? "clusters1" : level === 2 ? "clusters2" : "clusters3"; }

function draw() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  ctx.clearRect(0, 0, w, h);
  const m = state.map;
  if (m) {
    if (shown.paths) for (const line of m.paths) polyline(line, "#d8cfc0", Math.max(1, 1.6 * view.scale), null);
    if (shown.buildings) {
      for (const b of m.buildings) {
        ctx.beginPath();
        b.ring.forEach(([x, y], i) => { const [u, v] = px(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
        ctx.closePath();
        ctx.fillStyle = "#e3ded6";
        ctx.fill();
        ctx.strokeStyle = "#b3aa9c";
        ctx.lineWidth = 0.7;
        ctx.stroke();
      }
      if (view.scale > 1.2) {
        ctx.fillStyle = "#6b6256";
        ctx.font = "11px system-ui";
        for (const b of m.buildings) {
          if (!b.name) continue;
          const c = b.ring.reduce((a, p) => [a[0] + p[0] / b.ring.length, a[1] + p[1] / b.ring.length], [0, 0]);
          const [u, v] = px(c[0], c[1]);
          if (u > 0 && u < w && v > 0 && v < h) ctx.fillText(b.name, u - 20, v);
        }
      }
    }
  }
  const g = state.graph;
  if (g) {
    if (shown.trail) polyline(g.trail, "#74c0fc", 2, [4, 3]);
    for (const n of g.nodes) {
      if (n.kind === "cluster" && shown[clusterLayer(n.level)]) dot(n.x, n.y, 4 + 2 * Math.min(n.level, 3), "rgba(134,46,156,0.25)", "#862e9c");
    }
    if (shown.places) for (const n of g.nodes) if (n.kind === "place") dot(n.x, n.y, 2.5, "#f76707", "#fff");
    if (shown.objects) for (const n of g.nodes) if (n.kind === "object") dot(n.x, n.y, 3, "#1c7ed6", "#fff");
  }
  const live = state.live;
  if (live) {
    if (shown.plan && live.plan) polyline(live.plan, "#f08c00", 3, null);
    if (shown.trajectory && live.trajectory) polyline(live.trajectory, "#e03131", 2.5, null);
    if (shown.movers) {
      for (const mv of live.movers) {
        const moving = mv.state === "dynamic";
        dot(mv.x, mv.y, Math.max(3, 0.5 * Math.max(mv.l, mv.w) * view.scale), moving ? "rgba(224,49,49,0.35)" : "rgba(120,120,120,0.35)", moving ? "#e03131" : "#777");
        if (moving) polyline([[mv.x, mv.y], [mv.x + 2 * mv.vx, mv.y + 2 * mv.vy]], "#e03131", 1.5, null);  // 2 s ahead
      }
    }
    if (state.answer) state.answer.hits.forEach((hit, i) => { if (hit.x != null) dot(hit.x, hit.y, i ? 5 : 7, i ? "rgba(255,212,59,0.6)" : "#fcc419", "#e67700"); });
    if (live.goal) {
      const [u, v] = px(live.goal.x, live.goal.y);
      ctx.font = "22px system-ui";
      ctx.fillStyle = "#c92a2a";
      ctx.fillText("★", u - 8, v + 8);
    }
    if (live.robot) {
      const r = live.robot, [u, v] = px(r.x, r.y);
      ctx.save();
      ctx.translate(u, v);
      ctx.rotate(-r.yaw);  // yaw is counter-clockwise from east; the canvas turns clockwise
      ctx.beginPath();
      ctx.moveTo(12, 0); ctx.lineTo(-7, 7); ctx.lineTo(-3, 0); ctx.lineTo(-7, -7); ctx.closePath();
      ctx.fillStyle = "#2b8a3e";
      ctx.fill();
      ctx.restore();
    }
  }
}

// --- hover ---------------------------------------------------------------------------------
function hover(u, v) {
  let best = null, bestD = 12;  // pixels
  const consider = (d, text) => { if (d < bestD) { bestD = d; best = text; } };
  if (state.graph) {
    for (const n of state.graph.nodes) {
      const visible = n.kind === "object" ? shown.objects : n.kind === "cluster" ? shown[clusterLayer(n.level)]
        : n.kind === "place" ? shown.places : false;
      if (!visible) continue;
      const [a, b] = px(n.x, n.y);
      const what = n.kind === "cluster" ? `cluster (level ${n.level}, ${n.members} members): ${n.label}`
        : n.kind === "place" ? `${n.label} (${n.place_kind}${n.routes ? "; " + n.routes.join(", ") : ""})`
        : `${n.label} (${n.observations} observations)`;
      consider(Math.hypot(a - u, b - v), what);
    }
  }
  if (state.live) {
    for (const mv of state.live.movers) {
      const [a, b] = px(mv.x, mv.y);
      consider(Math.hypot(a - u, b - v), `${mv.label} #${mv.id}: ${mv.state}, ${Math.hypot(mv.vx, mv.vy).toFixed(1)} m/s`);
    }
  }
  if (best) {
    tooltip.hidden = false;
    tooltip.textContent = best;
    tooltip.style.left = `${u + 14}px`;
    tooltip.style.top = `${v + 10}px`;
  } else {
    tooltip.hidden = true;
  }
}

// --- data ----------------------------------------------------------------------------------
async function loadMap() {
  for (;;) {
    try {
      const r = await fetch("/v1/map");
      if (r.ok) {
        state.map = await r.json();
        if (!view.fitted && !state.live?.robot) { const b = state.map.bounds; fitTo(b[0], b[1], b[2], b[3]); }
        draw();
        return;
      }
    } catch (e) { /* the service restarts: try again */ }
    await new Promise((ok) => setTimeout(ok, 2000));
  }
}

async function loadGraph() {
  state.graphFetchedAt = Date.now();
  try {
    const r = await fetch("/v1/live/graph");
    if (r.ok) { state.graph = await r.json(); draw(); }
  } catch (e) { /* next change tries again */ }
}

function showGoal(goal) {
  const el = $("goal");
  if (!goal) { el.innerHTML = ""; $("cancel").disabled = true; return; }
  const left = goal.remaining_m != null ? `, ${goal.remaining_m} m left` : "";
  el.innerHTML = `<div><b>Goal:</b> ${escapeHtml(goal.instruction)} → ${escapeHtml(goal.label)}</div>` +
    `<div>state: <span class="state ${goal.state}" id="goal-state">${goal.state}</span>${left}` +
    `${goal.reason ? ` <span class="muted">(${escapeHtml(goal.reason)})</span>` : ""}</div>` +
    (goal.explanation ? `<div class="muted">${escapeHtml(goal.explanation)}</div>` : "");
  const active = !["reached", "failed", "cancelled"].includes(goal.state);
  $("cancel").disabled = !active;
  state.goalId = goal.goal_id;
}

function onFrame(frame) {
  state.live = frame;
  state.frames += 1;
  if (frame.robot && !view.fitted) {  // follow the robot until the user pans or zooms
    view.cx = frame.robot.x;
    view.cy = frame.robot.y;
    if (view.scale < 1.5) view.scale = 3;
  }
  $("robot").textContent = frame.robot
    ? `robot: (${frame.robot.x.toFixed(1)}, ${frame.robot.y.toFixed(1)}) m, ${frame.robot.speed.toFixed(1)} m/s, t = ${frame.robot.stamp.toFixed(1)} s`
    : "robot: waiting for its position…";
  $("robot").dataset.x = frame.robot ? frame.robot.x : "";
  $("robot").dataset.y = frame.robot ? frame.robot.y : "";
  showGoal(frame.goal);
  if (frame.graph_seq !== state.graphSeq && Date.now() - state.graphFetchedAt > 2000) {
    state.graphSeq = frame.graph_seq;
    loadGraph();
  }
  draw();
}

function connect() {
  const events = new EventSource("/v1/live?period=0.25");
  events.addEventListener("state", (e) => { $("connection").textContent = `live (${state.frames} frames)`; onFrame(JSON.parse(e.data)); });
  events.onerror = () => { $("connection").textContent = "reconnecting…"; };  // EventSource retries by itself
}

// --- the goal box --------------------------------------------------------------------------
function headers() {
  const token = $("token").value.trim();
  const h = { "Content-Type": "application/json" };
  if (token) h.Authorization = `Bearer ${token}`;
  return h;
}

async function reason(r) {
  try { const body = await r.json(); return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail); } catch (e) { return r.statusText; }
}

$("goal-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  const text = $("instruction").value.trim();
  if (!text) return;
  $("answer").textContent = "looking…";
  const r = await fetch("/v1/query", { method: "POST", headers: headers(), body: JSON.stringify({ text, k: 3 }) });
  if (!r.ok) { $("answer").textContent = `refused: ${await reason(r)}`; $("go").disabled = true; return; }
  state.answer = await r.json();
  const hits = state.answer.hits || [];
  $("answer").innerHTML = hits.length
    ? `<ol id="hits">${hits.map((h) => `<li>${escapeHtml(h.label)} <span class="muted">(${h.kind}, ${Number(h.score).toFixed(2)})</span></li>`).join("")}</ol>`
    : "nothing in the graph matches";
  $("go").disabled = !hits.length;
  if (hits.length && hits[0].x != null) { view.cx = hits[0].x; view.cy = hits[0].y; view.fitted = true; }
  draw();
});

$("go").addEventListener("click", async () => {
  const text = $("instruction").value.trim();
  const r = await fetch("/v1/goals", { method: "POST", headers: headers(), body: JSON.stringify({ instruction: text }) });
  if (!r.ok) { $("answer").textContent = `refused: ${await reason(r)}`; return; }
  const goal = await r.json();
  state.goalId = goal.goal_id;
  view.fitted = false;  // follow the robot again
  $("answer").innerHTML = `<div>sent: ${escapeHtml(goal.target.label)}</div>`;
});

$("cancel").addEventListener("click", async () => {
  if (!state.goalId) return;
  const r = await fetch(`/v1/goals/${state.goalId}`, { method: "DELETE", headers: headers() });
  if (!r.ok) $("answer").textContent = `cancel refused: ${await reason(r)}`;
});

$("token").value = localStorage.getItem("causalnav-token") || "";
$("token").addEventListener("change", () => localStorage.setItem("causalnav-token", $("token").value));

resize();
loadMap();
loadGraph();
connect();
