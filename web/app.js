// ude2-serve's page: generate motion through the HTTP API (/v1/models, /v1/generate, /v1/jobs) and show every sample
// side by side on one clock, or stream the microphone to /v1/stream and pose a live skeleton from its frames.
// window.ude2 holds the hooks the headless test drives (state, job, counters, seek, hideFigures).
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token");
const authHeaders = token ? { Authorization: `Bearer ${token}` } : {};
const SPACING = 1.2;  // metres between samples placed side by side (arms spread wider than 1 m)
const POLL_MS = 250;

// ---- test hooks and page state ----------------------------------------------------------------------------------

const ude2 = (window.ude2 = {
  state: "idle",           // idle | generating | ready | streaming | error
  error: null,             // last error line
  models: null,            // /v1/models' list once loaded
  job: null,               // last /v1/jobs/{id} answer
  duration: 0,             // seconds of the longest loaded sample
  figures: 0,              // samples loaded into the scene
  framesReceived: 0,       // stream frames that arrived
  framesShown: 0,          // stream frames applied to the skeleton
  windows: 0,              // stream window messages
  lastWindow: null,
  lastEnd: null,           // the stream's end message
  renderedFrames: 0,       // renderer.render calls
  seek,
  hideFigures,
  // The motion's clock beside the <audio> element's, read in one go (the test of their sync).
  clock: () => ({ t: clock.t, audio: audio.currentTime, paused: audio.paused, src: Boolean(audio.src) }),
});

function setState(s) { ude2.state = s; document.body.dataset.state = s; }

function setStatus(text, isError = false) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", isError);
}

// Every failure ends here: shown in #status, kept in ude2.error, state "error".
function fail(err) {
  const msg = String(err && err.message ? err.message : err);
  ude2.error = msg;
  setState("error");
  setStatus(`error: ${msg}`, true);
  $("progress").hidden = true;
  updateButtons();
  console.error(msg);
}

window.addEventListener("error", (e) => fail(e.message));
window.addEventListener("unhandledrejection", (e) => fail(e.reason));

// JSON API call; a 4xx/5xx answer throws its one-line `error` (with `limit` when given).
async function api(path, opts = {}) {
  let res;
  try {
    res = await fetch(path, { ...opts, headers: { ...authHeaders, ...(opts.headers || {}) } });
  } catch (e) {
    throw new Error(`${opts.method || "GET"} ${path}: ${e.message}`);
  }
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { /* not JSON: reported below */ }
  if (!res.ok) {
    const line = body && body.error ? body.error : `${res.status} ${res.statusText}`;
    const extra = [`HTTP ${res.status}`];
    if (body && body.limit) extra.push(`limit ${body.limit}`);
    throw new Error(`${line} (${extra.join(", ")})`);
  }
  if (body === null) throw new Error(`${opts.method || "GET"} ${path}: the answer is not JSON`);
  return body;
}

const sleep = (ms) => new Promise((ok) => setTimeout(ok, ms));
let dirty = true;  // the scene changed since the last frame was drawn

// ---- scene ------------------------------------------------------------------------------------------------------

const view = $("view");
// preserveDrawingBuffer: the canvas can be read back (screenshots, pixel checks) after a frame was drawn.
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
view.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0xf4f4f2);
scene.add(new THREE.HemisphereLight(0xffffff, 0x707070, 2.0));
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.position.set(2, 4, 3);
scene.add(sun);
// The floor: a plane at y = 0 under a grid of 0.5 m cells, every grid line cut into cell-long segments (SwiftShader,
// the headless renderer, drops a whole line that crosses the near plane, so GridHelper's long lines vanish near the
// camera).
function makeGround(cells = 40, cell = 0.5) {
  const half = (cells * cell) / 2;
  const minor = [], major = [];
  for (let i = 0; i <= cells; i++) {
    const a = i * cell - half;
    const out = 2 * i === cells ? major : minor;  // the lines through the origin are darker
    for (let j = 0; j < cells; j++) {
      const b = j * cell - half;
      out.push(a, 0, b, a, 0, b + cell);  // along z
      out.push(b, 0, a, b + cell, 0, a);  // along x
    }
  }
  const lines = (pts, color) => {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.Float32BufferAttribute(pts, 3));
    const l = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color }));
    l.position.y = 0.002;  // just above the plane
    return l;
  };
  const plane = new THREE.Mesh(new THREE.PlaneGeometry(2 * half, 2 * half).rotateX(-Math.PI / 2),
                               new THREE.MeshStandardMaterial({ color: 0xe8e8e4, roughness: 1 }));
  const group = new THREE.Group();
  group.add(plane, lines(minor, 0xc9c9c4), lines(major, 0x8a8a8a));
  return group;
}
const grid = makeGround();  // follows the figures' centre (frameBox)
scene.add(grid);

const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 200);
camera.position.set(1.2, 2.2, 4.5);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0, 0.9, 0);
controls.update();

// The scene's objects, for poking at from the console.
ude2.three = { THREE, scene, camera, renderer, controls, grid };

// figures holds both kinds of figure, so hideFigures can empty the scene in one switch.
const figures = new THREE.Group();
const jobGroup = new THREE.Group();   // the job's samples
const liveGroup = new THREE.Group();  // the streamed skeleton
figures.add(jobGroup, liveGroup);
scene.add(figures);

function resize() {
  const w = Math.max(1, view.clientWidth);
  const h = Math.max(1, view.clientHeight);
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  renderNow();
}
new ResizeObserver(resize).observe(view);

function renderNow() {
  controls.update();
  dirty = false;
  renderer.render(scene, camera);
  ude2.renderedFrames += 1;
}

// A text label drawn into a canvas texture, so it is part of the WebGL image.
function makeLabel(text) {
  const c = document.createElement("canvas");
  c.width = 256;
  c.height = 64;
  const g = c.getContext("2d");
  g.fillStyle = "rgba(255,255,255,0.85)";
  g.fillRect(0, 8, 256, 48);
  g.fillStyle = "#1d1d1f";
  g.font = "600 30px system-ui, sans-serif";
  g.textAlign = "center";
  g.textBaseline = "middle";
  g.fillText(text, 128, 33);
  const tex = new THREE.CanvasTexture(c);
  tex.colorSpace = THREE.SRGBColorSpace;
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: tex, transparent: true, depthWrite: false }));
  sprite.scale.set(0.6, 0.15, 1);
  return sprite;
}

// Points the camera at a box of points (world), fitting its width and height.
function frameBox(box) {
  if (box.isEmpty()) return;
  const centre = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3());
  const tan = Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
  const dist = 1.45 * Math.max(size.y / 2 / tan, size.x / 2 / (tan * camera.aspect), 1.0);
  const dir = new THREE.Vector3(0.25, 0.3, 1).normalize();
  camera.position.copy(centre).addScaledVector(dir, dist + size.z / 2);
  controls.target.copy(centre);
  grid.position.set(centre.x, 0, centre.z);
  controls.update();
  dirty = true;
}

function boneBox(root) {
  root.updateMatrixWorld(true);
  const box = new THREE.Box3();
  const p = new THREE.Vector3();
  root.traverse((o) => { if (o.isBone) box.expandByPoint(o.getWorldPosition(p)); });
  return box;
}

function disposeTree(root) {
  root.traverse((o) => {
    if (o.geometry) o.geometry.dispose();
    const mats = o.material ? (Array.isArray(o.material) ? o.material : [o.material]) : [];
    for (const m of mats) { if (m.map) m.map.dispose(); m.dispose(); }
  });
}

function clearGroup(group) {
  for (const child of [...group.children]) { group.remove(child); disposeTree(child); }
  dirty = true;
}

// ---- the shared clock and the timeline --------------------------------------------------------------------------

// Samples: [{root, mixer, action, duration}] for the current job; the clock drives all of them. When the job has
// audio, the clock is the <audio> element's currentTime, so motion and sound stay together.
let samples = [];
const clock = { t: 0, playing: false, fps: 30 };
const audio = $("audio");
const audioDriven = () => Boolean(audio.getAttribute("src"));

function poseAt(t) {
  for (const s of samples) {
    // The action's own time, then a zero step: exact posing at t, held at the clip's end for shorter samples.
    s.action.time = Math.min(Math.max(t, 0), s.duration);
    s.mixer.update(0);
  }
}

function showTime(t) {
  const d = ude2.duration;
  $("time").textContent = `${t.toFixed(2)} / ${d.toFixed(2)} s · frame ${Math.round(t * clock.fps)}`;
  if (!scrubbing) $("scrub").value = String(t);
}

function setPlaying(on) {
  if (!samples.length) on = false;
  if (audioDriven()) {
    // A refused autoplay (no recent click) just leaves the clock paused; the play button starts it.
    if (on) audio.play().catch(() => { clock.playing = false; $("play").textContent = "▶"; });
    else audio.pause();
  }
  clock.playing = on;
  $("play").textContent = on ? "❚❚" : "▶";
}

// Poses every figure at t seconds and draws the frame now (the test's hook; also the scrub slider's).
function seek(t) {
  setPlaying(false);
  clock.t = Math.min(Math.max(Number(t) || 0, 0), ude2.duration);
  if (audioDriven()) audio.currentTime = clock.t;
  poseAt(clock.t);
  showTime(clock.t);
  renderNow();
  return clock.t;
}

function hideFigures(hidden) {
  figures.visible = !hidden;
  renderNow();
  return figures.visible;
}

$("play").addEventListener("click", () => {
  if (!clock.playing && !audioDriven() && clock.t >= ude2.duration) clock.t = 0;
  setPlaying(!clock.playing);
});
// While the slider is held, the clock follows it, not the other way round.
let scrubbing = false;
$("scrub").addEventListener("pointerdown", () => { scrubbing = true; });
window.addEventListener("pointerup", () => { scrubbing = false; });
$("scrub").addEventListener("input", (e) => seek(Number(e.target.value)));
audio.addEventListener("pause", () => { if (clock.playing) setPlaying(false); });
// A seek through the <audio> element's own controls while paused moves the figures too.
audio.addEventListener("seeked", () => {
  if (!samples.length) return;
  clock.t = Math.min(audio.currentTime, ude2.duration);
  poseAt(clock.t);
  showTime(clock.t);
  dirty = true;
});
audio.addEventListener("play", () => { if (!clock.playing) { clock.playing = true; $("play").textContent = "❚❚"; } });

// Each animation frame: advance the clock, pose, draw. Nothing moving (paused, no stream, camera still) draws
// nothing, which spares the CPU under a software renderer.
let lastTick = performance.now();
controls.addEventListener("change", () => { dirty = true; });
function tick(now) {
  const dt = Math.min(0.1, (now - lastTick) / 1000);
  lastTick = now;
  let draw = dirty;
  if (samples.length && (clock.playing || (audioDriven() && !audio.paused))) {
    if (audioDriven()) {
      clock.t = Math.min(audio.currentTime, ude2.duration);
    } else {
      clock.t += dt;
      if (clock.t > ude2.duration) clock.t = ude2.duration > 0 ? clock.t % ude2.duration : 0;  // loop
    }
    poseAt(clock.t);
    showTime(clock.t);
    draw = true;
  }
  if (live && playLive(dt)) draw = true;
  if (draw) renderNow();
}
renderer.setAnimationLoop(tick);

// ---- models and the form ----------------------------------------------------------------------------------------

const FORMAT_DEFAULTS = ["glb", "bvh", "npz", "mp4"];
const currentModel = () => (ude2.models || []).find((m) => m.name === $("model").value) || null;

async function loadModels() {
  setStatus("loading models…");
  const { models } = await api("/v1/models");
  if (!Array.isArray(models) || models.length === 0) throw new Error("the server has no models (/v1/models is empty)");
  ude2.models = models;
  const sel = $("model");
  sel.replaceChildren(...models.map((m) => {
    const o = document.createElement("option");
    o.value = m.name;
    o.textContent = m.step != null ? `${m.name} (step ${m.step})` : m.name;
    return o;
  }));
  sel.disabled = false;
  onModelChange();
  setState("idle");
  setStatus(`${models.length} model${models.length > 1 ? "s" : ""} ready`);
}

function onModelChange() {
  const m = currentModel();
  if (!m) return;
  const sk = m.skeleton || {};
  $("model-info").textContent = [
    `domains: ${(m.domains || []).join(", ") || "none"}`,
    `speakers: ${m.speakers || 0}`,
    sk.joints ? `${sk.name || "skeleton"}: ${sk.joints} joints @ ${sk.fps} fps` : "",
  ].filter(Boolean).join(" · ");
  // Only the model's domains can be chosen; move off one it lacks.
  const mod = $("modality");
  for (const o of mod.options) o.disabled = !(m.domains || []).includes(o.value);
  if (mod.selectedOptions[0] && mod.selectedOptions[0].disabled) {
    const first = [...mod.options].find((o) => !o.disabled);
    if (first) mod.value = first.value;
  }
  // Format checkboxes from what the model writes; glb is always asked for (the viewport needs it).
  const box = $("formats");
  const before = new Set([...box.querySelectorAll("input:checked")].map((i) => i.value));
  const formats = m.formats && m.formats.length ? m.formats : FORMAT_DEFAULTS;
  box.replaceChildren(...formats.map((f) => {
    const label = document.createElement("label");
    const input = document.createElement("input");
    input.type = "checkbox";
    input.value = f;
    input.checked = f === "glb" || (before.size ? before.has(f) : FORMAT_DEFAULTS.includes(f));
    input.disabled = f === "glb";
    label.append(input, f);
    return label;
  }));
  onModalityChange();
}

function onModalityChange() {
  const m = currentModel();
  const mod = $("modality").value;
  const audioIn = mod !== "text";
  $("caption-row").hidden = audioIn;
  $("audio-row").hidden = !audioIn;
  const speakers = (m && m.speakers) || 0;
  const sp = $("speaker");
  sp.disabled = !(mod === "speech" && speakers > 0);
  sp.max = String(Math.max(0, speakers - 1));
  sp.title = speakers > 0 ? `0 … ${speakers - 1}` : "this model has no speaker ids";
  updateButtons();
}

$("model").addEventListener("change", onModelChange);
$("modality").addEventListener("change", onModalityChange);

function updateButtons() {
  const busy = ude2.state === "generating" || ude2.state === "streaming";
  const m = currentModel();
  const audioDomains = m ? (m.domains || []).filter((d) => d !== "text") : [];
  $("generate").disabled = busy || !m;
  $("cancel").disabled = ude2.state !== "generating";
  $("mic").disabled = busy || audioDomains.length === 0;
  $("mic").title = audioDomains.length ? "" : "this model has no music or speech domain";
  $("stop").disabled = ude2.state !== "streaming";
  $("mic").classList.toggle("on", ude2.state === "streaming");
}

function intField(id, min) {
  const raw = $(id).value.trim();
  const v = Number(raw);
  if (raw === "" || !Number.isInteger(v) || v < min) throw new Error(`${id}: a whole number >= ${min}, please`);
  return v;
}

function numField(id, min) {
  const raw = $(id).value.trim();
  if (raw === "") return null;
  const v = Number(raw);
  if (!Number.isFinite(v) || v < min) throw new Error(`${id}: a number >= ${min}, please`);
  return v;
}

// The /v1/generate JSON from the form (throws a one-line reason on bad input).
function buildRequest() {
  const m = currentModel();
  if (!m) throw new Error("no model selected");
  const modality = $("modality").value;
  const req = { checkpoint: m.name, modality, seed: intField("seed", 0), num: intField("num", 1) };
  if (modality === "text") {
    req.text = $("caption").value.trim();
    if (!req.text) throw new Error("type a caption first");
  } else if (!$("audio-file").files[0]) {
    throw new Error(`choose an audio file for ${modality}`);
  }
  const seconds = numField("seconds", 0);
  if (seconds !== null) req.seconds = seconds;
  if (modality === "speech" && m.speakers > 0) req.speaker = intField("speaker", 0);
  const sampling = {};
  if ($("sampling").value) sampling.kind = $("sampling").value;
  const temperature = numField("temperature", 0);
  if (temperature !== null) sampling.temperature = temperature;
  const topK = numField("top-k", 0);
  if (topK !== null) sampling.top_k = Math.round(topK);
  if (Object.keys(sampling).length) req.sampling = sampling;
  req.formats = [...$("formats").querySelectorAll("input:checked")].map((i) => i.value);
  return req;
}

// ---- generation -------------------------------------------------------------------------------------------------

let jobId = null;

async function generate() {
  const req = buildRequest();
  let opts;
  if (req.modality === "text") {
    opts = { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(req) };
  } else {
    // multipart: the JSON in "request", the file in "audio" (the browser sets the boundary).
    const form = new FormData();
    form.append("request", JSON.stringify(req));
    const file = $("audio-file").files[0];
    form.append("audio", file, file.name);
    opts = { method: "POST", body: form };
  }
  ude2.error = null;
  ude2.job = null;
  setState("generating");
  updateButtons();
  const bar = $("progress");
  bar.hidden = false;
  bar.value = 0;
  setStatus("submitting…");
  const queued = await api("/v1/generate", opts);
  jobId = queued.id;
  setStatus(`job ${jobId} queued${queued.position ? ` (position ${queued.position})` : ""}`);
  let job;
  for (;;) {
    await sleep(POLL_MS);
    job = await api(`/v1/jobs/${encodeURIComponent(jobId)}`);
    ude2.job = job;
    if (job.status === "done") break;
    if (job.status === "failed") throw new Error(`job ${job.id} failed: ${job.error || "no reason given"}`);
    if (job.status === "cancelled") {
      bar.hidden = true;
      setState("idle");
      updateButtons();
      setStatus(`job ${job.id} cancelled`);
      return;
    }
    bar.value = Number(job.progress) || 0;
    const pct = Math.round(100 * (Number(job.progress) || 0));
    setStatus(`job ${job.id} ${job.status}${job.status === "running" ? ` ${pct}%` : ""}` +
              (job.position ? ` (position ${job.position})` : ""));
  }
  bar.value = 1;
  setStatus(`job ${job.id} done; loading ${job.samples} sample(s)…`);
  await showJob(job);
  bar.hidden = true;
  setState("ready");
  updateButtons();
  const took = job.took_s != null ? ` in ${Number(job.took_s).toFixed(2)} s` : "";
  const expires = job.expires_in_s != null ? ` · files kept ${Math.round(job.expires_in_s)} s` : "";
  setStatus(`job ${job.id} done${took}: ${samples.length} sample(s), ${ude2.duration.toFixed(2)} s of ${job.modality}` +
            expires);
}

$("generate").addEventListener("click", () => generate().catch(fail));
$("cancel").addEventListener("click", () => {
  if (!jobId) return;
  api(`/v1/jobs/${encodeURIComponent(jobId)}`, { method: "DELETE" }).catch(fail);
});

// Loads each sample's glTF, places them side by side with a label, sets up audio and downloads.
async function showJob(job) {
  stopLive(true);
  clearGroup(jobGroup);
  clearGroup(liveGroup);
  jobGroup.visible = true;
  samples = [];
  const files = Array.isArray(job.files) ? job.files : [];
  renderDownloads(job, files);
  const n = Math.max(1, Number(job.samples) || 0);
  const loader = new GLTFLoader();
  if (token) loader.setRequestHeader(authHeaders);
  const loaded = await Promise.all(Array.from({ length: n }, async (_, i) => {
    const f = files.find((x) => x.sample === i && x.format === "glb") ||
              files.find((x) => x.sample === i && x.format === "gltf");
    if (!f) throw new Error(`job ${job.id}: sample ${i} has no glb file to show`);
    try {
      return { i, gltf: await loader.loadAsync(f.url) };
    } catch (e) {
      throw new Error(`${f.name}: ${e.message || e}`);
    }
  }));
  for (const { i, gltf } of loaded) {
    const root = new THREE.Group();
    root.name = `sample_${i}`;
    root.position.x = (i - (n - 1) / 2) * SPACING;
    root.add(gltf.scene);
    const clip = gltf.animations[0];
    if (!clip) throw new Error(`sample ${i}: the glTF has no animation`);
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(clip);
    action.play();
    const label = makeLabel(`sample ${i}`);
    label.position.set(0, 2.05, 0);
    root.add(label);
    jobGroup.add(root);
    samples.push({ root, mixer, action, duration: clip.duration });
  }
  ude2.figures = samples.length;
  ude2.duration = Math.max(0, ...samples.map((s) => s.duration));
  clock.fps = Number(job.fps) || 30;
  const scrub = $("scrub");
  scrub.max = String(ude2.duration);
  scrub.disabled = false;
  $("play").disabled = false;
  // Audio jobs: the <audio> element is the clock. The file is fetched whole into a blob: seeking then works
  // whether or not the server answers range requests.
  audio.pause();
  if (audio.src.startsWith("blob:")) URL.revokeObjectURL(audio.src);
  audio.removeAttribute("src");
  audio.load();
  audio.hidden = !job.audio;
  if (job.audio) {
    const res = await fetch(job.audio, { headers: authHeaders });
    if (!res.ok) throw new Error(`GET ${job.audio}: HTTP ${res.status}`);
    audio.src = URL.createObjectURL(await res.blob());
  }
  // Frame the whole clip, not its first pose: the figures' bones at nine times across it (a walk moves far).
  const whole = new THREE.Box3();
  for (let k = 0; k <= 8; ++k) {
    poseAt((k / 8) * ude2.duration);
    whole.union(boneBox(jobGroup));
  }
  whole.expandByPoint(new THREE.Vector3(whole.min.x, 0, whole.min.z)).expandByPoint(new THREE.Vector3(whole.max.x, 2.1, whole.max.z));
  clock.t = 0;
  poseAt(0);
  frameBox(whole);
  seek(0);
  setPlaying(true);
}

function renderDownloads(job, files) {
  const box = $("downloads");
  box.replaceChildren();
  box.classList.remove("hint");
  const bySample = new Map();
  for (const f of files) {
    if (!bySample.has(f.sample)) bySample.set(f.sample, []);
    bySample.get(f.sample).push(f);
  }
  const link = (href, text, format, sample, bytes) => {
    const a = document.createElement("a");
    a.href = href;
    a.download = href.split("/").pop();
    a.textContent = text;
    a.dataset.format = format;
    a.dataset.sample = String(sample);
    a.id = `dl-${sample}-${format}`;
    if (bytes != null) a.title = `${a.download}, ${(bytes / 1024).toFixed(1)} KiB`;
    return a;
  };
  for (const [sample, list] of [...bySample].sort((a, b) => a[0] - b[0])) {
    const row = document.createElement("div");
    row.className = "sample";
    row.append(`sample ${sample}: `);
    for (const f of list) row.append(link(f.url, f.format, f.format, sample, f.bytes));
    box.append(row);
  }
  if (job.audio) {
    const row = document.createElement("div");
    row.className = "sample";
    row.append("input: ");
    row.append(link(job.audio, "audio", "audio", "input", null));
    box.append(row);
  }
  if (!box.children.length) { box.textContent = "the job wrote no files"; box.classList.add("hint"); }
}

// ---- live streaming from the microphone -------------------------------------------------------------------------

let live = null;  // {ws, stream, ctx, node, bones, fps, frameBytes, queue, budget, pending, ...}

// Milliseconds since the microphone click at which a stream step happened (ude2.streamMarks: open, skeleton, mic,
// chunk, frame), for judging where the first frame's delay goes.
function mark(L, name) {
  L.marks[name] = Math.round(10 * (performance.now() - L.t0)) / 10;
  ude2.streamMarks = { ...L.marks };
  return L.marks[name];
}

function liveInfo() {
  const w = ude2.lastWindow;
  const parts = [`frames ${ude2.framesReceived}`, `windows ${ude2.windows}`];
  if (w && w.latency_ms) parts.push(`latency ${fmtMs(w.latency_ms.median)} median, ${fmtMs(w.latency_ms.max)} max`);
  if (w && w.compute_ms != null) parts.push(`compute ${fmtMs(w.compute_ms)}`);
  const e = ude2.lastEnd;
  if (e && e.rtf != null) parts.push(`rtf ${Number(e.rtf).toFixed(3)}`);
  $("live").textContent = parts.join(" · ");
}
const fmtMs = (v) => (v == null ? "–" : `${Number(v).toFixed(0)} ms`);

function startMic() {
  const m = currentModel();
  if (!m) throw new Error("no model selected");
  const chosen = $("modality").value;
  const domains = m.domains || [];
  const modality = chosen !== "text" ? chosen : (domains.includes("speech") ? "speech" : "music");
  if (!domains.includes(modality)) throw new Error(`${m.name} has no ${modality} domain`);
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    throw new Error("no microphone access here (the page needs https or localhost)");
  }
  // speaker only for speech with a model that has speaker ids (ude2-serve refuses one for music, even 0).
  const start = { type: "start", checkpoint: m.name, modality, seed: intField("seed", 0), stream_tokens: 2 };
  if (modality === "speech" && m.speakers > 0) start.speaker = intField("speaker", 0);

  stopLive(true);
  setPlaying(false);
  jobGroup.visible = false;
  clearGroup(liveGroup);
  Object.assign(ude2, { error: null, framesReceived: 0, framesShown: 0, windows: 0, lastWindow: null, lastEnd: null });
  liveInfo();
  setState("streaming");
  updateButtons();
  setStatus(`connecting to /v1/stream (${modality})…`);

  const L = (live = { ws: null, stream: null, ctx: null, node: null, bones: null, fps: 30, frameBytes: 0, queue: [],
                      budget: 1, pending: [], skeleton: false, ending: false, ended: false, failed: false,
                      framed: false, t0: performance.now(), marks: {} });

  const ws = (L.ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/v1/stream`));
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { mark(L, "open"); ws.send(JSON.stringify(start)); };
  ws.onmessage = (e) => {
    if (live !== L) return;
    try {
      if (typeof e.data === "string") onLiveText(L, JSON.parse(e.data));
      else onLiveFrame(L, e.data);
    } catch (err) {
      liveFail(L, err);
    }
  };
  ws.onclose = (e) => {
    if (live !== L) return;
    stopAudio(L);
    if (!L.ended && !L.failed) {
      liveFail(L, `the stream closed before its end (code ${e.code}${e.reason ? `: ${e.reason}` : ""})`);
    }
  };

  // A failure of the microphone's side ends the stream, unless the stream already ended or failed itself (its
  // own error, say, closed the audio context under a pending step and is the one worth showing).
  openMic(L).catch((e) => { if (live === L && !L.failed && !L.ended) liveFail(L, e); });
}

// The audio graph first (the context is made within the click, so it may start), then the microphone, wired in at
// once so its first samples are not lost while the worklet's module loads. Chunks wait in L.pending until the
// skeleton arrives.
async function openMic(L) {
  const gone = () => live !== L || L.ending || L.failed;  // stopped, failed or replaced while awaiting
  const ctx = (L.ctx = new AudioContext({ sampleRate: 16000 }));
  if (ctx.sampleRate !== 16000) throw new Error(`the audio context runs at ${ctx.sampleRate} Hz, not 16000`);
  await ctx.audioWorklet.addModule("/static/pcm-worklet.js");
  if (gone()) { stopAudio(L); return; }
  const node = (L.node = new AudioWorkletNode(ctx, "pcm-capture", { processorOptions: { chunk: 1600 } }));
  node.port.onmessage = (e) => {
    if (e.data === "flushed") sendEnd(L);
    else sendPcm(L, e.data);
  };
  // The worklet has to sit in a graph that reaches the destination to be run; a zero gain keeps it silent.
  const mute = ctx.createGain();
  mute.gain.value = 0;
  node.connect(mute).connect(ctx.destination);
  try {
    L.stream = await navigator.mediaDevices.getUserMedia({
      audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false, autoGainControl: false },
    });
  } catch (e) {
    throw new Error(`microphone: ${e.message || e.name}`);
  }
  if (gone()) { stopAudio(L); return; }
  ctx.createMediaStreamSource(L.stream).connect(node);
  mark(L, "mic");
  await ctx.resume();
  if (gone()) { stopAudio(L); return; }
  if (!ude2.framesReceived) setStatus(L.skeleton ? "streaming: listening…" : "microphone on; waiting for the skeleton…");
}

// Float32 [-1, 1] -> PCM16 little-endian, sent as one binary message (queued until the skeleton is in).
function sendPcm(L, f32) {
  if (L.ending && L.endSent) return;
  const pcm = new Int16Array(f32.length);
  for (let i = 0; i < f32.length; i++) {
    const s = Math.max(-1, Math.min(1, f32[i]));
    pcm[i] = s < 0 ? s * 0x8000 : s * 0x7fff;
  }
  if (!L.marks.chunk) mark(L, "chunk");
  if (L.skeleton && L.ws.readyState === WebSocket.OPEN) L.ws.send(pcm.buffer);
  else L.pending.push(pcm.buffer);
}

function sendEnd(L) {
  L.endWanted = true;
  if (!L.skeleton || L.endSent || L.ws.readyState !== WebSocket.OPEN) return;
  L.endSent = true;
  L.ws.send(JSON.stringify({ type: "end" }));
  stopAudio(L);
}

function onLiveText(L, msg) {
  switch (msg.type) {
    case "skeleton": {
      buildLiveSkeleton(L, msg);
      L.skeleton = true;
      mark(L, "skeleton");
      for (const buf of L.pending) L.ws.send(buf);
      L.pending = [];
      if (L.endWanted) sendEnd(L);
      else setStatus(`streaming: ${msg.joints.length} joints @ ${L.fps} fps; listening…`);
      break;
    }
    case "window":
      ude2.windows += 1;
      ude2.lastWindow = msg;
      liveInfo();
      break;
    case "end": {
      L.ended = true;
      ude2.lastEnd = msg;
      liveInfo();
      stopAudio(L);
      setState("idle");
      updateButtons();
      const lat = msg.latency_ms || {};
      setStatus(`stream ended: ${msg.frames ?? ude2.framesReceived} frames, ${msg.windows ?? ude2.windows} windows, ` +
                `latency median ${fmtMs(lat.median)}, p95 ${fmtMs(lat.p95)}, max ${fmtMs(lat.max)}` +
                (msg.rtf != null ? `, rtf ${Number(msg.rtf).toFixed(3)}` : ""));
      break;
    }
    case "error":
      liveFail(L, `stream: ${msg.error || "unknown error"}${msg.limit ? ` (limit ${msg.limit})` : ""}`);
      break;
    default:
      break;  // messages this page does not know are ignored
  }
}

// A THREE.Bone tree with the rest offsets, drawn as spheres at the joints and a capsule-like cylinder per bone.
function buildLiveSkeleton(L, msg) {
  const { joints, parents, offsets } = msg;
  const n = Array.isArray(joints) ? joints.length : 0;
  if (!n || !Array.isArray(parents) || parents.length !== n || !Array.isArray(offsets) || offsets.length !== n) {
    throw new Error("stream: a malformed skeleton message (joints, parents and offsets disagree)");
  }
  if (msg.rotation && msg.rotation !== "xyzw") throw new Error(`stream: rotation order ${msg.rotation}, not xyzw`);
  L.fps = Number(msg.fps) || 30;
  L.frameBytes = Number(msg.frame_bytes) || 16 + 16 * n;
  if (L.frameBytes !== 16 + 16 * n) {
    throw new Error(`stream: frame_bytes ${msg.frame_bytes} does not match ${n} joints (${16 + 16 * n})`);
  }
  const jointMat = new THREE.MeshStandardMaterial({ color: 0xff5a1f, roughness: 0.45 });
  const boneMat = new THREE.MeshStandardMaterial({ color: 0x1e88e5, roughness: 0.5 });
  const sphere = new THREE.SphereGeometry(1, 16, 12);
  const cyl = new THREE.CylinderGeometry(1, 1, 1, 12).translate(0, 0.5, 0);  // base at the parent joint
  const up = new THREE.Vector3(0, 1, 0);
  const bones = joints.map((name, i) => {
    const b = new THREE.Bone();
    b.name = String(name);
    b.position.fromArray(offsets[i]);
    return b;
  });
  const root = new THREE.Group();
  root.name = "live";
  bones.forEach((b, i) => {
    const p = parents[i];
    if (p >= 0 && p < n && p !== i) bones[p].add(b);
    else root.add(b);
    const len = b.position.length();
    // Joint size follows the bone into it: fingers get small spheres, the body 2.5 cm ones.
    const r = p >= 0 ? THREE.MathUtils.clamp(len * 0.22, 0.007, 0.025) : 0.03;
    const ball = new THREE.Mesh(sphere, jointMat);
    ball.scale.setScalar(r);
    b.add(ball);
    if (p >= 0 && len > 1e-4) {
      const stick = new THREE.Mesh(cyl, boneMat);
      stick.scale.set(r * 0.7, len, r * 0.7);
      stick.quaternion.setFromUnitVectors(up, b.position.clone().normalize());
      bones[p].add(stick);
    }
  });
  const label = makeLabel("live");
  label.position.set(0, 2.05, 0);
  root.add(label);
  liveGroup.add(root);
  L.bones = bones;
  L.label = label;
  frameBox(new THREE.Box3(new THREE.Vector3(-0.5, 0, -0.3), new THREE.Vector3(0.5, 2.1, 0.3)));
}

// One binary frame: uint32 index, float32 root xyz, then a float32 xyzw quaternion per joint (little-endian).
function onLiveFrame(L, buf) {
  if (!L.bones) throw new Error("stream: a frame before the skeleton");
  if (buf.byteLength !== L.frameBytes) throw new Error(`stream: a ${buf.byteLength}-byte frame, not ${L.frameBytes}`);
  const dv = new DataView(buf);
  const n = L.bones.length;
  const f = { index: dv.getUint32(0, true), root: [dv.getFloat32(4, true), dv.getFloat32(8, true), dv.getFloat32(12, true)],
              q: new Float32Array(4 * n) };
  for (let i = 0; i < 4 * n; i++) f.q[i] = dv.getFloat32(16 + 4 * i, true);
  ude2.framesReceived += 1;
  if (ude2.framesReceived === 1) {
    ude2.firstFrameMs = mark(L, "frame");
    setStatus(`streaming: first frame after ${(ude2.firstFrameMs / 1000).toFixed(2)} s`);
  }
  L.queue.push(f);
  if (ude2.framesReceived % 10 === 0) liveInfo();
}

// Plays queued frames at the stream's fps; a queue over a second long is cut to its newest frames.
function playLive(dt) {
  const L = live;
  if (!L.bones || !L.queue.length) { L.budget = Math.min(L.budget + dt * L.fps, 1); return false; }
  if (L.queue.length > 1.5 * L.fps) L.queue.splice(0, L.queue.length - Math.ceil(L.fps / 4));
  L.budget += dt * L.fps;
  let f = null;
  while (L.budget >= 1 && L.queue.length) { f = L.queue.shift(); L.budget -= 1; }
  if (!f) return false;
  const b = L.bones;
  b[0].position.set(f.root[0], f.root[1], f.root[2]);
  for (let j = 0; j < b.length; j++) b[j].quaternion.set(f.q[4 * j], f.q[4 * j + 1], f.q[4 * j + 2], f.q[4 * j + 3]);
  L.label.position.set(f.root[0], 2.05, f.root[2]);
  ude2.framesShown += 1;
  ude2.lastFrameIndex = f.index;
  if (!L.framed) {  // frame the camera once on the first real pose
    L.framed = true;
    frameBox(boneBox(liveGroup).expandByPoint(new THREE.Vector3(f.root[0], 2.1, f.root[2])));
  }
  return true;
}

function liveFail(L, err) {
  L.failed = true;
  stopAudio(L);
  if (L.ws && L.ws.readyState <= WebSocket.OPEN) L.ws.close();
  fail(err);
}

function stopAudio(L) {
  if (L.stream) for (const t of L.stream.getTracks()) t.stop();
  if (L.ctx && L.ctx.state !== "closed") L.ctx.close().catch(() => {});
  L.stream = null;
  L.ctx = null;
  L.node = null;
}

// Ends the microphone: the worklet's tail is flushed, then {"type":"end"}; the server answers with the last frames.
// quiet: drop the stream without a word (a new job or stream replaces it).
function stopLive(quiet = false) {
  const L = live;
  if (!L) return;
  if (quiet) {
    live = null;
    stopAudio(L);
    if (L.ws && L.ws.readyState <= WebSocket.OPEN) L.ws.close();
    return;
  }
  if (L.ending) return;
  L.ending = true;
  $("stop").disabled = true;
  setStatus("stopping: sending the rest of the audio…");
  if (L.node) {
    L.node.port.postMessage("flush");
    setTimeout(() => sendEnd(L), 500);  // in case the worklet does not answer (a suspended context)
  } else {
    sendEnd(L);
  }
}

$("mic").addEventListener("click", () => { try { startMic(); } catch (e) { fail(e); } });
$("stop").addEventListener("click", () => stopLive(false));

// ---- start ------------------------------------------------------------------------------------------------------

resize();
loadModels().catch(fail);
