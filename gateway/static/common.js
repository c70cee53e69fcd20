// The pages' shared code: the token from the page's own URL, a WebSocket that
// reconnects (a reload or a dropped connection shows the current state again), and
// small helpers. No build step, no library.
"use strict";
const TOKEN = new URLSearchParams(location.search).get("t") || "";

function connect(role, onText, onBinary, onStatus) {
  let ws = null;
  let wait = 250;
  function open() {
    ws = new WebSocket(`ws://${location.host}/ws/${role}?t=${encodeURIComponent(TOKEN)}`);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => { wait = 250; onStatus(true); };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") onText(JSON.parse(ev.data));
      else if (onBinary) onBinary(ev.data);
    };
    ws.onclose = () => { onStatus(false); setTimeout(open, wait); wait = Math.min(wait * 2, 4000); };
  }
  open();
  return { send: (obj) => { if (ws && ws.readyState === 1) ws.send(JSON.stringify(obj)); } };
}

function clock(s) {
  if (s === null || s === undefined || !isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor(s / 60) % 60, sec = s % 60;
  if (h > 0) return `${h} h ${String(m).padStart(2, "0")} min`;
  if (m > 0) return `${m} min ${String(sec).padStart(2, "0")} s`;
  return `${sec} s`;
}

// "M:SS" (minutes may exceed 59).
function minSec(s) {
  s = Math.max(0, Math.round(s));
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}

function $(id) { return document.getElementById(id); }

// Write an element's text (or HTML) only when it changed: an unchanged page is neither
// laid out nor painted again, which on the study's own machine leaves the CPU to the
// session (up to ten snapshots a second reach a page).
function put(id, text) {
  const e = $(id);
  text = String(text);
  if (e.textContent !== text) e.textContent = text;
}
const written = new Map();
function putHtml(id, html) {
  if (written.get(id) !== html) { written.set(id, html); $(id).innerHTML = html; }
}
function putStyle(id, prop, value) {
  const k = `${id}.${prop}`;
  if (written.get(k) !== value) { written.set(k, value); $(id).style[prop] = value; }
}

// How long before the feedback counts the participant is told to get ready (s).
const READY_S = 5;

// The participant's banner for a state snapshot, as [class, text]: held, watching (a
// paced social step), getting ready (the feedback counts within READY_S), exploring.
function participantBanner(m) {
  const s = m.step;
  if (m.hold !== "release") {
    return ["held", m.hold === "pause" ? "Paused by the experimenter"
      : m.hold === "no face" ? "Waiting: the camera cannot see your face" : "Waiting for you"];
  }
  if (s && s.social_on && s.in_social) {
    return ["watch", "Watch now: show the robot how you feel about what it does"];
  }
  const f = m.next_feedback;
  if (f && f.s !== null && f.s !== undefined && f.s <= READY_S) {
    return ["ready", `Get ready: your feedback counts from trial ${f.trial}, in ${Math.max(1, Math.ceil(f.s))} s`];
  }
  return ["explore", "The robot is exploring"];
}

// The calibration's meter: how strongly the camera reads the expression asked for
// (0 while it reads another one or no face), against the least that counts.
function calibrationMeter(phase, c) {
  const asked = phase === "calibrate_smile" ? "happy" : "fear";
  const r = c.reading;
  const value = r && r.name === asked ? r.value : 0;
  const what = asked === "happy" ? "smile" : "fearful face";
  return { asked, value, min: c.min,
    hint: `Your ${what} counts once the camera reads ${asked} at ${c.min.toFixed(2)} or more (the line on the bar).` };
}

// The maze and the robot on a canvas: cells of `px` pixels, the robot's disc and a
// heading line; the social cells shaded while feedback counts. The maze is drawn once
// into a canvas of its own (again only when the world or the shading changes); a new
// pose then copies back from it just the square the robot covered before and draws the
// robot anew, so a draw rasterizes a few hundred pixels, not the whole maze.
const mazes = new WeakMap();
function drawWorld(canvas, world, pose, feedbackOn) {
  const ctx = canvas.getContext("2d");
  const rows = world.rows, cs = world.cell_size;
  const px = Math.floor(Math.min(canvas.width / rows[0].length, canvas.height / rows.length));
  let m = mazes.get(canvas);
  if (!m || m.world !== world || m.feedbackOn !== feedbackOn) {
    const maze = m && m.world === world ? m.maze : document.createElement("canvas");
    maze.width = canvas.width;
    maze.height = canvas.height;
    const mctx = maze.getContext("2d");
    mctx.clearRect(0, 0, maze.width, maze.height);
    for (let r = 0; r < rows.length; r++) {
      for (let c = 0; c < rows[r].length; c++) {
        const ch = rows[r][c];
        let color = "#ffffff";
        if (ch === "#") color = "#444444";
        else if (ch === "F") color = "#2e9d3a";
        else if (ch === "E") color = feedbackOn ? "#ffd633" : "#f2ecd0";
        mctx.fillStyle = color;
        mctx.fillRect(c * px, r * px, px, px);
      }
    }
    m = { world, feedbackOn, maze, dirty: null };
    mazes.set(canvas, m);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.drawImage(maze, 0, 0);
  } else if (m.dirty) {
    const [x0, y0, w, h] = m.dirty;
    ctx.clearRect(x0, y0, w, h);
    ctx.drawImage(m.maze, x0, y0, w, h, x0, y0, w, h);
  }
  m.dirty = null;
  if (!pose) return px;
  const scale = px / cs;
  const x = pose.x * scale, y = pose.y * scale;
  const radius = Math.max(4, world.body_radius * scale);
  ctx.fillStyle = "#d22020";
  ctx.beginPath();
  ctx.arc(x, y, radius, 0, 2 * Math.PI);
  ctx.fill();
  const a = pose.heading * Math.PI / 8;
  ctx.strokeStyle = "#000000";
  ctx.lineWidth = 3;
  ctx.beginPath();
  ctx.moveTo(x, y);
  ctx.lineTo(x + Math.cos(a) * radius * 1.6, y - Math.sin(a) * radius * 1.6);
  ctx.stroke();
  // What the disc and its heading line covered (the line reaches 1.6 radii out, 3 px
  // wide), in whole pixels within the canvas: the next draw restores it.
  const reach = Math.ceil(radius * 1.6 + 4);
  const x0 = Math.max(0, Math.floor(x) - reach), y0 = Math.max(0, Math.floor(y) - reach);
  const x1 = Math.min(canvas.width, Math.ceil(x) + reach), y1 = Math.min(canvas.height, Math.ceil(y) + reach);
  if (x1 > x0 && y1 > y0) m.dirty = [x0, y0, x1 - x0, y1 - y0];
  return px;
}
