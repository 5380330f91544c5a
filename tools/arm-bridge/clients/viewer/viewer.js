// Our browser client for arm-bridge's Foxglove WebSocket server, on Foxglove's own client
// library (@foxglove/ws-protocol): a top view of the planar arm from /tf, and strip charts of
// the link angles against the reference, the link-1 disturbance against the NDO's estimate,
// and the loop latency. esbuild bundles it into dist/viewer.js (see scripts/bridge-screenshot.sh).
//
// The page is index.html?url=ws://HOST:PORT (default ws://127.0.0.1:8765). It reconnects
// until a server answers, and starts afresh on each new connection. `window.viewer` is the
// live state, for scripts that drive the page (shoot.mjs waits on its `simTime`).
import { FoxgloveClient } from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const URL_ = new URLSearchParams(location.search).get("url") ?? "ws://127.0.0.1:8765";
const WINDOW_S = 5; // strip charts: the last 5 s of sim time
const TRACE_S = 30; // tip path: the last 30 s
const REDRAW_MS = 50; // 20 Hz is smooth enough and leaves the CPU to the loop
const COLOR = {
  joint: ["#1f77b4", "#e6751a"],
  link: "#3373d9", // the bridge's /arm/scene colours
  motor: "#d95933",
  tip: "#8e44ad",
  truth: "#333333",
  estimate: "#2ca02c",
  latency: "#8e44ad",
  grid: "#e8e8e8",
  frame: "#999999",
  text: "#222222",
  muted: "#666666",
};
const FONT = '"DejaVu Sans", "Liberation Sans", Arial, sans-serif';

class Series {
  t = [];
  y = [];
  push(t, y) {
    this.t.push(t);
    this.y.push(y);
  }
  // One splice per redraw rather than one shift per sample.
  trim(t0) {
    let i = 0;
    while (i < this.t.length && this.t[i] < t0) i++;
    this.t.splice(0, i);
    this.y.splice(0, i);
  }
}

function freshState() {
  return {
    connected: false,
    channels: 0,
    subscribed: 0,
    messages: 0,
    simTime: 0,
    frames: new Map(), // child frame → { parent, x, y, theta } of the latest /tf
    tipPath: new Series(), // y holds [x, y] of the tip in the world frame [m]
    sensor: null,
    command: null,
    qL: [new Series(), new Series()],
    qd: [new Series(), new Series()],
    fL1: new Series(),
    fHatL1: new Series(),
    latency: new Series(),
  };
}
let state = freshState();
window.viewer = state;

// --- Foxglove WebSocket client -------------------------------------------------------------

function base64Bytes(b64) {
  return Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
}

// JSON channels, or protobuf ones with the FileDescriptorSet the server sent as the schema.
function decoderOf(ch) {
  if (ch.encoding === "json") {
    const text = new TextDecoder();
    return (bytes) => JSON.parse(text.decode(bytes));
  }
  const fds = descriptor.FileDescriptorSet.decode(base64Bytes(ch.schema));
  const type = protobuf.Root.fromDescriptor(fds).lookupType(ch.schemaName);
  return (bytes) => type.toObject(type.decode(bytes), { longs: Number, defaults: true });
}

// Frames relative to their parent; the plane's angle from the quaternion about z.
function onTf(m) {
  for (const tf of m.transforms) {
    const q = tf.rotation;
    state.frames.set(tf.child_frame_id, {
      parent: tf.parent_frame_id,
      x: tf.translation.x,
      y: tf.translation.y,
      theta: 2 * Math.atan2(q.z, q.w),
    });
  }
  if (state.frames.has("tip")) {
    const tip = worldPose("tip");
    state.tipPath.push(state.simTime, [tip.x, tip.y]);
  }
}

const handlers = {
  "/tf": onTf,
  "/arm/sensor": (m) => {
    state.simTime = m.sim_time_s;
    state.sensor = m;
    m.link_pos_rad.slice(0, 2).forEach((q, i) => state.qL[i].push(m.sim_time_s, q));
    state.fL1.push(m.sim_time_s, m.f_link_nm[0]);
  },
  "/arm/estimate": (m) => state.fHatL1.push(m.sim_time_s, m.f_hat_link_nm[0]),
  "/arm/command": (m) => {
    state.command = m;
    m.reference_rad.slice(0, 2).forEach((q, i) => state.qd[i].push(m.sim_time_s, q));
    state.latency.push(m.sim_time_s, m.sensor_to_command_us);
  },
};

function connect() {
  // The SDK's server speaks `foxglove.sdk.v1`, the ws-protocol spec under its current name.
  const client = new FoxgloveClient({ ws: new WebSocket(URL_, ["foxglove.sdk.v1"]) });
  const subs = new Map();
  client.on("open", () => {
    state = freshState();
    window.viewer = state;
    state.connected = true;
  });
  client.on("error", () => {});
  client.on("close", () => {
    state.connected = false;
    setTimeout(connect, 500);
  });
  client.on("advertise", (channels) => {
    state.channels += channels.length;
    for (const ch of channels.filter((c) => c.topic in handlers)) {
      subs.set(client.subscribe(ch.id), { handle: handlers[ch.topic], decode: decoderOf(ch) });
      state.subscribed++;
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const s = subs.get(subscriptionId);
    if (!s) return;
    s.handle(s.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength)));
    state.messages++;
  });
}

// A frame's pose in the root frame (world), composing the planar transforms up the tree.
function worldPose(name) {
  const f = state.frames.get(name);
  if (!f) return { x: 0, y: 0, theta: 0 };
  const p = worldPose(f.parent);
  const c = Math.cos(p.theta);
  const s = Math.sin(p.theta);
  return { x: p.x + c * f.x - s * f.y, y: p.y + s * f.x + c * f.y, theta: p.theta + f.theta };
}

// --- drawing helpers ---------------------------------------------------------------------

function canvas(id) {
  const cv = document.getElementById(id);
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth;
  const h = cv.clientHeight;
  if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
    cv.width = Math.round(w * dpr);
    cv.height = Math.round(h * dpr);
  }
  const ctx = cv.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  return { ctx, w, h };
}

function font(px, weight = "normal") {
  return `${weight} ${px}px ${FONT}`;
}

// Text with `_{…}` as subscripts (q_{L1}) and `^{…}` under a hat (^{f} for f̂, whose
// combining circumflex is too small to see at these sizes); returns its width.
function rich(ctx, s, x, y, align = "left") {
  const base = ctx.font;
  const size = Number(base.match(/([\d.]+)px/)[1]);
  const sub = base.replace(/[\d.]+px/, `${(0.72 * size).toFixed(1)}px`);
  const parts = s.split(/([_^])\{([^}]*)\}/); // text, then (mark, text, text) repeated
  const runs = parts.map((text, i) => {
    const mark = i % 3 === 2 ? parts[i - 1] : "";
    return { text: i % 3 === 1 ? "" : text, font: mark === "_" ? sub : base, mark };
  });
  for (const r of runs) {
    ctx.font = r.font;
    r.metrics = ctx.measureText(r.text);
  }
  const total = runs.reduce((a, r) => a + r.metrics.width, 0);
  let cx = x - (align === "right" ? total : align === "center" ? total / 2 : 0);
  ctx.textAlign = "left";
  for (const r of runs) {
    ctx.font = r.font;
    ctx.fillText(r.text, cx, y + (r.mark === "_" ? 0.3 * size : 0));
    if (r.mark === "^") {
      const mid = cx + r.metrics.width / 2;
      const top = y - r.metrics.actualBoundingBoxAscent - 0.12 * size;
      ctx.strokeStyle = ctx.fillStyle;
      ctx.lineWidth = 1.1;
      ctx.setLineDash([]);
      ctx.beginPath();
      ctx.moveTo(mid - 0.24 * size, top + 0.16 * size);
      ctx.lineTo(mid, top - 0.06 * size);
      ctx.lineTo(mid + 0.24 * size, top + 0.16 * size);
      ctx.stroke();
    }
    cx += r.metrics.width;
  }
  ctx.font = base;
  return total;
}

// A legend from (x, y) rightwards (items: { label, color, dash }).
function legend(ctx, items, x, y) {
  ctx.font = font(12);
  ctx.textBaseline = "middle";
  for (const it of items) {
    ctx.strokeStyle = it.color;
    ctx.lineWidth = 2;
    ctx.setLineDash(it.dash ?? []);
    ctx.beginPath();
    ctx.moveTo(x, y);
    ctx.lineTo(x + 24, y);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = COLOR.text;
    x += 30 + rich(ctx, it.label, x + 30, y) + 20;
  }
}

// Round tick steps (1, 2, 5 × 10^k) giving about n ticks over [lo, hi].
function ticks(lo, hi, n) {
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) out.push(v);
  return { step, values: out };
}

function tickLabel(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return (Math.abs(v) < step / 2 ? 0 : v).toFixed(digits).replace("-", "−");
}

// A line through (t, y) with one min..max stroke per pixel column: up to 1 kHz over a few
// hundred pixels, so spikes stay visible and the line keeps its weight.
function trace(ctx, s, t0, xOf, yOf) {
  ctx.beginPath();
  let col = null;
  let lo = 0;
  let hi = 0;
  const flush = () => {
    ctx.lineTo(col, yOf(lo));
    if (hi !== lo) ctx.lineTo(col, yOf(hi));
  };
  for (let i = 0; i < s.t.length; i++) {
    if (s.t[i] < t0) continue;
    const c = Math.round(xOf(s.t[i]));
    const v = s.y[i];
    if (c !== col) {
      if (col === null) ctx.moveTo(c, yOf(v));
      else flush();
      col = c;
      lo = hi = v;
    } else {
      lo = Math.min(lo, v);
      hi = Math.max(hi, v);
    }
  }
  if (col !== null) flush();
  ctx.stroke();
}

function visible(series, t0) {
  const out = [];
  for (const s of series) s.t.forEach((t, i) => t >= t0 && out.push(s.y[i]));
  return out;
}

// A strip chart of the last WINDOW_S seconds. lines: { series, color, label, dash, width };
// range maps the visible values to [lo, hi] (default: their extent, padded); note: text on
// the legend's row, at the right.
function stripChart(id, { title, yLabel, lines, range = extent, note = "" }) {
  const { ctx, w, h } = canvas(id);
  const m = { l: 62, r: 12, t: 44, b: 36 };
  const pw = w - m.l - m.r;
  const ph = h - m.t - m.b;
  const t1 = Math.max(state.simTime, WINDOW_S);
  const t0 = t1 - WINDOW_S;
  const ys = visible(lines.map((l) => l.series), t0);
  let [lo, hi] = ys.length ? range(ys) : [0, 1];
  if (hi - lo < 1e-9) [lo, hi] = [lo - 0.5, hi + 0.5];
  const { step } = ticks(lo, hi, 4);
  lo = Math.floor(lo / step) * step;
  hi = Math.ceil(hi / step) * step;
  const xOf = (t) => m.l + ((t - t0) / WINDOW_S) * pw;
  const yOf = (v) => m.t + ph - ((v - lo) / (hi - lo)) * ph;

  ctx.font = font(14, "600");
  ctx.textBaseline = "middle";
  ctx.fillStyle = COLOR.text;
  rich(ctx, title, m.l, 12);
  legend(ctx, lines, m.l, 31);
  ctx.font = font(12);
  ctx.fillStyle = COLOR.muted;
  rich(ctx, note, w - m.r, 31, "right");

  ctx.lineWidth = 1;
  ctx.strokeStyle = COLOR.grid;
  for (let v = lo; v <= hi + 1e-9 * step; v += step) {
    const y = Math.round(yOf(v)) + 0.5;
    ctx.beginPath();
    ctx.moveTo(m.l, y);
    ctx.lineTo(m.l + pw, y);
    ctx.stroke();
    ctx.textAlign = "right";
    ctx.fillText(tickLabel(v, step), m.l - 6, y);
  }
  ctx.textAlign = "center";
  for (let t = Math.ceil(t0); t <= t1 + 1e-9; t++) {
    const x = Math.round(xOf(t)) + 0.5;
    ctx.beginPath();
    ctx.moveTo(x, m.t);
    ctx.lineTo(x, m.t + ph);
    ctx.stroke();
    ctx.fillText(t.toFixed(0), x, m.t + ph + 12);
  }
  ctx.fillStyle = COLOR.text;
  ctx.fillText("sim time [s]", m.l + pw / 2, h - 9);
  ctx.save();
  ctx.translate(16, m.t + ph / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText(yLabel, 0, 0);
  ctx.restore();
  ctx.strokeStyle = COLOR.frame;
  ctx.strokeRect(m.l + 0.5, m.t + 0.5, pw, ph);

  ctx.save();
  ctx.beginPath();
  ctx.rect(m.l, m.t, pw, ph);
  ctx.clip();
  ctx.lineJoin = "round";
  for (const l of lines) {
    ctx.strokeStyle = l.color;
    ctx.lineWidth = l.width ?? 1.8;
    ctx.setLineDash(l.dash ?? []);
    trace(ctx, l.series, t0, xOf, yOf);
  }
  ctx.restore();
}

function extent(ys) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of ys) {
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
  }
  const pad = 0.08 * (hi - lo);
  return [lo - pad, hi + pad];
}

function quantile(ys, q) {
  const s = Float64Array.from(ys).sort();
  return s[Math.min(s.length - 1, Math.floor(q * s.length))];
}

// --- the panels ----------------------------------------------------------------------------

// Top view from /tf: each link a bar from its frame to the next frame along the chain, each
// motor a disc on its joint with a marker along the motor frame's x (its angle), the tip path.
function armView() {
  const { ctx, w } = canvas("arm");
  const chain = [...state.frames].filter(([name]) => !name.startsWith("motor"));
  const reach = chain.reduce((r, [, f]) => r + Math.hypot(f.x, f.y), 0) || 4; // 4 m until /tf
  const half = Math.ceil(1.1 * reach * 2) / 2;
  const side = w - 62;
  const ox = 48 + side / 2;
  const oy = 40 + side / 2;
  const k = side / (2 * half);
  const px = (p) => [ox + k * p.x, oy - k * p.y];

  ctx.font = font(14, "600");
  ctx.textBaseline = "middle";
  ctx.fillStyle = COLOR.text;
  ctx.fillText("Top view from /tf (world → link1 → link2 → tip)", 12, 14);

  ctx.lineWidth = 1;
  ctx.font = font(12);
  ctx.fillStyle = COLOR.muted;
  ctx.strokeStyle = COLOR.grid;
  const gt = ticks(-half, half, 8);
  for (const v of gt.values) {
    const [x, y] = px({ x: v, y: v });
    ctx.beginPath();
    ctx.moveTo(Math.round(x) + 0.5, oy - side / 2);
    ctx.lineTo(Math.round(x) + 0.5, oy + side / 2);
    ctx.moveTo(ox - side / 2, Math.round(y) + 0.5);
    ctx.lineTo(ox + side / 2, Math.round(y) + 0.5);
    ctx.stroke();
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.fillText(tickLabel(v, gt.step), x, oy + side / 2 + 5);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.fillText(tickLabel(v, gt.step), ox - side / 2 - 6, y);
  }
  ctx.fillStyle = COLOR.text;
  ctx.textAlign = "center";
  ctx.fillText("x [m]", ox, oy + side / 2 + 30);
  ctx.save();
  ctx.translate(12, oy);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText("y [m]", 0, 0);
  ctx.restore();
  ctx.strokeStyle = COLOR.frame;
  ctx.strokeRect(ox - side / 2 + 0.5, oy - side / 2 + 0.5, side, side);

  ctx.save();
  ctx.beginPath();
  ctx.rect(ox - side / 2, oy - side / 2, side, side);
  ctx.clip();
  ctx.strokeStyle = "#bbbbbb";
  ctx.setLineDash([5, 5]);
  ctx.beginPath();
  ctx.arc(ox, oy, k * reach, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.setLineDash([]);

  const path = state.tipPath.y;
  ctx.strokeStyle = COLOR.tip;
  ctx.lineWidth = 2;
  ctx.lineJoin = "round";
  ctx.beginPath();
  path.forEach((p, i) => ctx[i ? "lineTo" : "moveTo"](...px({ x: p[0], y: p[1] })));
  ctx.stroke();

  ctx.lineCap = "round";
  for (const [name, f] of chain) {
    if (!state.frames.has(f.parent)) continue; // the first link starts at the root
    ctx.strokeStyle = COLOR.link;
    ctx.lineWidth = 14;
    ctx.beginPath();
    ctx.moveTo(...px(worldPose(f.parent)));
    ctx.lineTo(...px(worldPose(name)));
    ctx.stroke();
  }
  ctx.fillStyle = "#555555";
  ctx.fillRect(ox - 14, oy - 14, 28, 28); // the base
  for (const name of state.frames.keys()) {
    if (!name.startsWith("motor")) continue;
    const p = worldPose(name);
    const [x, y] = px(p);
    ctx.fillStyle = COLOR.motor;
    ctx.beginPath();
    ctx.arc(x, y, 12, 0, 2 * Math.PI);
    ctx.fill();
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.moveTo(x, y);
    ctx.lineTo(x + 11 * Math.cos(p.theta), y - 11 * Math.sin(p.theta));
    ctx.stroke();
  }
  if (state.frames.has("tip")) {
    const [x, y] = px(worldPose("tip"));
    ctx.fillStyle = COLOR.tip;
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(x, y, 6, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }
  ctx.restore();

  armLegend(ctx, 12, oy + side / 2 + 58);
  readouts(ctx, 12, oy + side / 2 + 128);
}

function armLegend(ctx, x, y) {
  const items = [
    ["bar", COLOR.link, "links (frames link1, link2)"],
    ["disc", COLOR.motor, "motors (frames motor1, motor2); white marker: motor angle"],
    ["line", COLOR.tip, `tip path, last ${TRACE_S} s; dot: tip`],
    ["dash", "#bbbbbb", "reach"],
  ];
  ctx.font = font(12);
  ctx.textBaseline = "middle";
  ctx.textAlign = "left";
  items.forEach(([kind, color, label], i) => {
    const yy = y + 17 * i;
    ctx.strokeStyle = ctx.fillStyle = color;
    ctx.lineCap = "round";
    if (kind === "disc") {
      ctx.beginPath();
      ctx.arc(x + 14, yy, 6, 0, 2 * Math.PI);
      ctx.fill();
    } else {
      ctx.lineWidth = kind === "bar" ? 7 : 2;
      ctx.setLineDash(kind === "dash" ? [5, 5] : []);
      ctx.beginPath();
      ctx.moveTo(x + 4, yy);
      ctx.lineTo(x + 24, yy);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.fillStyle = COLOR.text;
    ctx.fillText(label, x + 34, yy);
  });
}

// The latest numbers: joint angles, reference and spring twist, and the tip's position.
function readouts(ctx, x, y) {
  const s = state.sensor;
  const c = state.command;
  const cols = [x + 190, x + 270];
  const row = (i, label, values) => {
    ctx.textAlign = "left";
    ctx.fillStyle = COLOR.text;
    rich(ctx, label, x, y + 18 * i);
    values.forEach((v, j) => rich(ctx, v, cols[j] + 60, y + 18 * i, "right"));
  };
  ctx.font = font(12);
  ctx.textBaseline = "middle";
  row(0, "", ["joint 1", "joint 2"]);
  const fmt = (a, scale = 1, digits = 3) =>
    a ? a.slice(0, 2).map((v) => (scale * v).toFixed(digits).replace("-", "−")) : ["–", "–"];
  row(1, "link angle q_{L} [rad]", fmt(s?.link_pos_rad));
  row(2, "reference q_{d} [rad]", fmt(c?.reference_rad));
  const twist = s && s.motor_pos_rad.map((q, i) => q - s.link_pos_rad[i]);
  row(3, "spring twist q_{a} − q_{L} [mrad]", fmt(twist, 1000, 2));
  const tip = state.frames.has("tip") ? worldPose("tip") : null;
  row(4, "tip (x, y) [m]", tip ? fmt([tip.x, tip.y]) : ["–", "–"]);
}

function draw() {
  const t = state.simTime;
  for (const s of [...state.qL, ...state.qd, state.fL1, state.fHatL1, state.latency]) {
    s.trim(t - WINDOW_S - 0.1);
  }
  state.tipPath.trim(t - TRACE_S);

  // Samples per second of sim time: the bridge's --rate, or the loop's if it forwards all.
  const sensorHz = state.qL[0].t.filter((ts) => ts > t - 1).length;
  document.getElementById("status").textContent =
    `${URL_} · ${state.connected ? "connected" : "not connected"} · sim time ${t.toFixed(2)} s · ` +
    `${state.subscribed}/${state.channels} channels · /arm/sensor ${sensorHz} Hz · ` +
    `${state.messages.toLocaleString("en-US")} messages`;

  armView();
  stripChart("joints", {
    title: "Link angles (/arm/sensor) and reference (/arm/command)",
    yLabel: "angle [rad]",
    lines: [0, 1].flatMap((i) => [
      { series: state.qL[i], color: COLOR.joint[i], label: `q_{L${i + 1}}` },
      {
        series: state.qd[i],
        color: COLOR.joint[i],
        label: `q_{d${i + 1}} (ref.)`,
        dash: [6, 4],
        width: 1.4,
      },
    ]),
  });
  stripChart("disturbance", {
    title: "Link-1 disturbance (/arm/sensor) and NDO estimate (/arm/estimate)",
    yLabel: "torque [N m]",
    lines: [
      { series: state.fL1, color: COLOR.truth, label: "f_{L1} applied" },
      { series: state.fHatL1, color: COLOR.estimate, label: "^{f}_{L1} NDO estimate", dash: [6, 3] },
    ],
  });
  const lat = visible([state.latency], t - WINDOW_S);
  stripChart("latency", {
    title: "Loop latency, sensor → command (/arm/command)",
    yLabel: "latency [µs]",
    lines: [{ series: state.latency, color: COLOR.latency, label: "sensor_to_command_us", width: 1.2 }],
    // Up to a little over the p99, so the typical cycle is readable; the max is in the note.
    range: (ys) => [0, 1.5 * quantile(ys, 0.99)],
    note: lat.length
      ? `last ${WINDOW_S} s, ${lat.length} samples: p50 ${quantile(lat, 0.5).toFixed(0)} µs · p99 ${quantile(lat, 0.99).toFixed(0)} µs · max ${quantile(lat, 1).toFixed(0)} µs`
      : "",
  });
}

let last = 0;
function frame(now) {
  if (now - last >= REDRAW_MS) {
    last = now;
    draw();
  }
  requestAnimationFrame(frame);
}

connect();
requestAnimationFrame(frame);
