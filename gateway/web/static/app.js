// The web view: listens to the gateway's event stream (/events) and draws what it says.
// It sends nothing back; the right-hand estimator is chosen by the stream's URL, for this page only.
import * as THREE from './vendor/three/three.module.js';

const $ = (id) => document.getElementById(id);
const COLORS = { fused: '#1f6fd1', right: '#d9480f', x: '#1f6fd1', y: '#2b8a3e', z: '#d9480f', gyro: '#7048e8' };
const DEG = Math.PI / 180;
const STALE_MS = 4000;          // no event for this long (health comes every second): reconnect
const RETRY_MS = 1000;

let info = null;
let stream = null;
let retryTimer = null;
let live = false;
let lastEventMs = 0;
const eventTimes = [];
let rightName = new URLSearchParams(location.search).get('right') || 'accel-only';

// ---- 3-D models -------------------------------------------------------------------------------

// A helicopter in body axes FRD (x forward, y right, z down), from three.js primitives.
function helicopter(color) {
  const body = new THREE.MeshLambertMaterial({ color });
  const dark = new THREE.MeshLambertMaterial({ color: 0x30343a });
  const glass = new THREE.MeshLambertMaterial({ color: 0x9fc6e8 });
  const heli = new THREE.Group();
  const add = (geometry, material, [x, y, z], turn) => {
    const mesh = new THREE.Mesh(geometry, material);
    mesh.position.set(x, y, z);
    if (turn) mesh.rotation.set(...turn);
    heli.add(mesh);
    return mesh;
  };
  const alongX = [0, 0, Math.PI / 2];   // three's capsules and cylinders stand along y
  const alongZ = [Math.PI / 2, 0, 0];
  add(new THREE.CapsuleGeometry(0.32, 0.8, 6, 16), body, [0, 0, 0], alongX);
  add(new THREE.SphereGeometry(0.26, 16, 12), glass, [0.42, 0, -0.06]);
  add(new THREE.CylinderGeometry(0.05, 0.1, 1.6, 10), body, [-1.2, 0, -0.08], alongX);
  add(new THREE.BoxGeometry(0.32, 0.04, 0.42), body, [-1.95, 0, -0.26]);
  add(new THREE.BoxGeometry(0.05, 0.03, 0.62), dark, [-1.98, 0.08, -0.18]);
  add(new THREE.BoxGeometry(0.62, 0.03, 0.05), dark, [-1.98, 0.08, -0.18]);
  add(new THREE.CylinderGeometry(0.04, 0.04, 0.3, 8), dark, [0, 0, -0.45], alongZ);
  add(new THREE.BoxGeometry(3.6, 0.12, 0.02), dark, [0, 0, -0.6]);
  add(new THREE.BoxGeometry(0.12, 3.6, 0.02), dark, [0, 0, -0.6]);
  for (const side of [-0.32, 0.32]) {
    add(new THREE.CylinderGeometry(0.025, 0.025, 1.4, 8), dark, [0, side, 0.52], alongX);
    for (const x of [-0.3, 0.3]) add(new THREE.BoxGeometry(0.03, 0.03, 0.3), dark, [x, side * 0.8, 0.38]);
  }
  return heli;
}

class ModelView {
  constructor(canvas, color) {
    this.canvas = canvas;
    this.dirty = true;
    try {
      this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    } catch (error) {
      this.renderer = null;
      const note = document.createElement('p');
      note.className = 'note';
      note.textContent = '3-D view needs WebGL; the readouts below still follow the gateway.';
      canvas.after(note);
      return;
    }
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xeef2f6);
    this.camera = new THREE.PerspectiveCamera(38, 1, 0.1, 100);
    this.camera.position.set(3.4, 2.0, 5.0);   // south-east of the helicopter, above it
    this.camera.lookAt(0, -0.2, 0);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x66707a, 2.0));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, 2);
    this.scene.add(sun);
    const ground = new THREE.GridHelper(8, 16, 0x8f9aa5, 0xc8cfd6);
    ground.position.y = -1.1;
    this.scene.add(ground);
    const north = new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(0, -1.1, 1.5), 3, 0x8f9aa5);
    this.scene.add(north);
    // NED → three's axes (x east, y up, z south): columns are where north, east and down go
    this.ned = new THREE.Group();
    this.ned.matrixAutoUpdate = false;
    this.ned.matrix.makeBasis(new THREE.Vector3(0, 0, -1), new THREE.Vector3(1, 0, 0), new THREE.Vector3(0, -1, 0));
    this.body = helicopter(color);
    this.ned.add(this.body);
    this.scene.add(this.ned);
  }

  // ZYX Euler angles (degrees) of body FRD in NED, as MAVLink ATTITUDE.
  set(rollDeg, pitchDeg, yawDeg) {
    this.canvas.dataset.attitude = [rollDeg, pitchDeg, yawDeg].map((v) => v.toFixed(1)).join(' ');
    if (!this.renderer) return;
    this.body.rotation.set(rollDeg * DEG, pitchDeg * DEG, yawDeg * DEG, 'ZYX');
    this.dirty = true;
  }

  render() {
    if (!this.renderer || !this.dirty) return;
    const { clientWidth: w, clientHeight: h } = this.canvas;
    if (this.canvas.width !== Math.round(w * devicePixelRatio) || this.canvas.height !== Math.round(h * devicePixelRatio)) {
      this.renderer.setPixelRatio(devicePixelRatio);
      this.renderer.setSize(w, h, false);
      this.camera.aspect = w / Math.max(h, 1);
      this.camera.updateProjectionMatrix();
    }
    this.renderer.render(this.scene, this.camera);
    this.dirty = false;
  }
}

// ---- traces (plain canvas: four line charts need no library) --------------------------------

function niceStep(span) {
  const raw = span / 4;
  const power = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 5, 10].map((k) => k * power).find((s) => s >= raw) || power * 10;
}

class Trace {
  constructor(canvas, legend, series, { minSpan, symmetric = false, fromZero = false, digits = 0 }) {
    Object.assign(this, { canvas, legend, series, minSpan, symmetric, fromZero, digits });
    this.times = [];
    this.values = series.map(() => []);
    this.dirty = true;
    this.labels(series.map((s) => s.label));
  }

  labels(names) {
    this.legend.replaceChildren(...names.map((name, i) => {
      const item = document.createElement('li');
      item.style.setProperty('--swatch', this.series[i].color);
      item.textContent = name;
      return item;
    }));
  }

  clear() {
    this.times = [];
    this.values = this.series.map(() => []);
    this.dirty = true;
  }

  push(t, values, historyS) {
    this.times.push(t);
    values.forEach((v, i) => this.values[i].push(v));
    while (this.times.length && this.times[0] < t - historyS) {
      this.times.shift();
      this.values.forEach((column) => column.shift());
    }
    this.dirty = true;
  }

  draw(historyS) {
    if (!this.dirty) return;
    this.dirty = false;
    const c = this.canvas;
    const ratio = devicePixelRatio;
    // a canvas given its size again reallocates its pixels: only when the layout changed it
    const width = Math.round(c.clientWidth * ratio), height = Math.round(c.clientHeight * ratio);
    if (c.width !== width || c.height !== height) { c.width = width; c.height = height; }
    const g = c.getContext('2d');
    g.setTransform(ratio, 0, 0, ratio, 0, 0);
    g.clearRect(0, 0, c.clientWidth, c.clientHeight);
    const w = c.clientWidth, h = c.clientHeight, left = 44, bottom = 18;
    const plotW = w - left - 6, plotH = h - bottom - 6;
    let lo = Infinity, hi = -Infinity;
    for (const column of this.values) for (const v of column) if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    if (!isFinite(lo)) { lo = 0; hi = this.minSpan; }
    if (this.symmetric) { hi = Math.max(Math.abs(lo), Math.abs(hi), this.minSpan / 2); lo = -hi; }
    if (this.fromZero) lo = 0;
    if (hi - lo < this.minSpan) hi = lo + this.minSpan;
    const step = niceStep(hi - lo);
    lo = Math.floor(lo / step) * step;
    hi = Math.ceil(hi / step) * step;
    const tEnd = this.times.length ? this.times[this.times.length - 1] : 0;
    const x = (t) => left + plotW * (1 - (tEnd - t) / historyS);
    const y = (v) => 6 + plotH * (1 - (v - lo) / (hi - lo));
    g.font = '11px system-ui, sans-serif';
    g.fillStyle = '#5b6570';
    g.strokeStyle = '#e3e7eb';
    g.lineWidth = 1;
    g.textAlign = 'right';
    g.textBaseline = 'middle';
    for (let v = lo; v <= hi + step / 2; v += step) {
      g.beginPath(); g.moveTo(left, y(v)); g.lineTo(left + plotW, y(v)); g.stroke();
      g.fillText(v.toFixed(this.digits), left - 4, y(v));
    }
    g.textAlign = 'center';
    g.textBaseline = 'top';
    for (let s = 0; s <= historyS; s += 5) {
      g.textAlign = s === 0 ? 'right' : s >= historyS ? 'left' : 'center';
      g.fillText(s ? `−${s} s` : 'now', x(tEnd - s), 6 + plotH + 3);
    }
    // the last series first: the configured estimator's line stays on top of the noisier ones
    [...this.series.keys()].reverse().forEach((i) => {
      g.strokeStyle = this.series[i].color;
      g.lineWidth = 1.4;
      g.beginPath();
      let pen = false;
      this.values[i].forEach((v, k) => {
        if (v === null) { pen = false; return; }
        if (pen) g.lineTo(x(this.times[k]), y(v)); else g.moveTo(x(this.times[k]), y(v));
        pen = true;
      });
      g.stroke();
    });
  }
}

// ---- the page ---------------------------------------------------------------------------------

const models = { fused: new ModelView($('model-fused'), COLORS.fused), right: new ModelView($('model-raw'), COLORS.right) };
const traces = {
  roll: new Trace($('trace-roll'), $('legend-roll'), [{ label: 'configured', color: COLORS.fused }, { label: 'right', color: COLORS.right }], { minSpan: 10, symmetric: true }),
  pitch: new Trace($('trace-pitch'), $('legend-pitch'), [{ label: 'configured', color: COLORS.fused }, { label: 'right', color: COLORS.right }], { minSpan: 10, symmetric: true }),
  vibration: new Trace($('trace-vibration'), $('legend-vibration'), [{ label: 'x', color: COLORS.x }, { label: 'y', color: COLORS.y }, { label: 'z', color: COLORS.z }], { minSpan: 0.1, fromZero: true, digits: 2 }),
  clipping: new Trace($('trace-clipping'), $('legend-clipping'), [{ label: 'accelerometer', color: COLORS.right }, { label: 'gyro', color: COLORS.gyro }], { minSpan: 10, fromZero: true }),
};

const historyS = () => (info ? info.history_s : 30);
const fixed = (v) => (v === null || v === undefined ? '–' : v.toFixed(1));
const sum = (values) => values.reduce((a, b) => a + b, 0);

function rightOf(point) {
  if (info && rightName === info.estimator) return point.fused;
  return point.est[rightName] || null;
}

function setConnection(state, text) {
  live = state === 'live';
  const el = $('connection');
  el.className = `connection ${state}`;
  el.textContent = text;
}

function labelRight() {
  const label = rightName === 'accel-only' ? 'Accelerometer only (yaw from the gyro)' : `Compared: ${rightName}`;
  $('right-label').textContent = label;
  for (const name of ['roll', 'pitch']) traces[name].labels([info ? info.estimator : 'configured', rightName]);
}

function onHello(event) {
  info = JSON.parse(event.data);
  $('estimator-name').textContent = info.estimator;
  $('estimator').textContent = `${info.estimator} (configured); ${rightName} on the right`;
  $('board').textContent = `${info.board} at ${info.accel_range}, gyro ±${info.gyro_range_dps ?? '?'} °/s`;
  $('link-source').textContent = `${info.source} at ${info.rate_hz} Hz`;
  const select = $('right-estimator');
  if (select.options.length !== info.estimators.length) {
    select.replaceChildren(...info.estimators.map((name) => new Option(name, name)));
  }
  if (!info.estimators.includes(rightName)) rightName = info.right_default;
  select.value = rightName;
  labelRight();
  // the stream starts with the whole history: the traces are rebuilt from it
  Object.values(traces).forEach((trace) => trace.clear());
}

function showPoint(p) {
  const right = rightOf(p);
  [['roll', 0], ['pitch', 1], ['yaw', 2]].forEach(([axis, i]) => {
    $(`fused-${axis}`).textContent = fixed(p.fused[i]);
    $(`raw-${axis}`).textContent = right ? fixed(right[i]) : '–';
  });
  $('sample-time').textContent = p.t.toFixed(3);
  models.fused.set(...p.fused);
  if (right) models.right.set(...right);
  $('vibration').textContent = `x ${p.vib[0].toFixed(3)}, y ${p.vib[1].toFixed(3)}, z ${p.vib[2].toFixed(3)} g RMS`;
  const [ax, ay, az, gx, gy, gz] = p.clip;
  $('clipping').textContent = `accelerometer x ${ax}, y ${ay}, z ${az}; gyro x ${gx}, y ${gy}, z ${gz} samples`;
}

function showHealth(h) {
  $('link-rate').textContent = h.frames_per_s.toFixed(0);
  $('link-frames').textContent = h.frames;
  $('link-dropped').textContent = h.dropped;
  const kinds = Object.entries(h.errors).filter(([, n]) => n).map(([kind, n]) => `${kind.replace('_', ' ')} ${n}`);
  const garbage = h.garbage_bytes ? `; ${h.garbage_bytes} garbage bytes` : '';
  $('link-errors').textContent = (h.error_total ? `${h.error_total} (${kinds.join(', ')})` : 'none') + garbage;
  const r = h.recording;
  $('recording').textContent = !r ? 'not recording' : r.failed ? `${r.path}: FAILED, no longer recording` : `recording to ${r.path} (${r.chunks} chunks)`;
}

function onData(event) {
  lastEventMs = performance.now();
  eventTimes.push(lastEventMs);
  if (!live) setConnection('live', 'connected');
  const message = JSON.parse(event.data);
  for (const p of message.points) {
    const right = rightOf(p);
    traces.roll.push(p.t, [p.fused[0], right ? right[0] : null], historyS());
    traces.pitch.push(p.t, [p.fused[1], right ? right[1] : null], historyS());
    traces.vibration.push(p.t, p.vib, historyS());
    traces.clipping.push(p.t, [sum(p.clip.slice(0, 3)), sum(p.clip.slice(3))], historyS());
  }
  if (message.points.length) showPoint(message.points[message.points.length - 1]);
  if (message.health) showHealth(message.health);
}

function connect() {
  clearTimeout(retryTimer);
  if (stream) stream.close();
  lastEventMs = performance.now();
  stream = new EventSource(`/events?right=${encodeURIComponent(rightName)}`);
  stream.addEventListener('hello', onHello);
  stream.onmessage = onData;
  stream.onerror = () => {
    setConnection('lost', 'gateway not reachable: reconnecting…');
    // EventSource retries by itself after a network error, not after an HTTP error
    if (stream.readyState === EventSource.CLOSED) retryTimer = setTimeout(connect, RETRY_MS);
  };
}

$('right-estimator').addEventListener('change', (event) => {
  rightName = event.target.value;
  history.replaceState(null, '', `?right=${encodeURIComponent(rightName)}`);
  labelRight();
  connect();
});

setInterval(() => {
  const now = performance.now();
  while (eventTimes.length && eventTimes[0] < now - 5000) eventTimes.shift();
  $('update-rate').textContent = (eventTimes.length / 5).toFixed(1);
  if (now - lastEventMs > STALE_MS) {
    setConnection('lost', 'no data from the gateway: reconnecting…');
    connect();
  }
}, 1000);

function frame() {
  models.fused.render();
  models.right.render();
  Object.values(traces).forEach((trace) => trace.draw(historyS()));
  requestAnimationFrame(frame);
}

setConnection('waiting', 'connecting…');
connect();
requestAnimationFrame(frame);
