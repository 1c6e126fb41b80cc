// node serve_page.mjs URL OUTDIR [--wav F.wav] [--text "a person waves"] [--num N] [--timeout S]
// Drives ude2-serve's page (already served at URL) in Debian's headless chromium (puppeteer-core; CHROMIUM
// overrides /usr/bin/chromium):
//  text: types the caption, generates, waits for the samples, poses them mid-clip and screenshots OUTDIR/text.png,
//        then the empty scene (OUTDIR/empty.png); enough of the canvas must differ. Saves sample 0's BVH download as
//        OUTDIR/text.bvh and checks its HIERARCHY, Frames: count and motion lines.
//  audio (with --wav): uploads F.wav as a speech job, plays it, and requires the motion's clock to follow the
//        <audio> element's within 100 ms over ten reads and after a seek of the audio.
//  mic (with --wav): a second browser whose fake microphone plays F.wav once; streams it to /v1/stream from the
//        page's microphone button, requires the first frame before the WAV has finished playing, screenshots
//        OUTDIR/mic.png while streaming, stops, and requires the end message with frames and windows.
// Writes OUTDIR/result.json, prints one line per step; exit 0 only when every step passed.
import fs from "node:fs";
import path from "node:path";
import puppeteer from "puppeteer-core";

const args = process.argv.slice(2);
const opt = (name, fallback) => { const i = args.indexOf(name); return i >= 0 ? args[i + 1] : fallback; };
const optNames = new Set(["--wav", "--text", "--num", "--timeout"]);
const positional = args.filter((a, i) => !optNames.has(a) && !optNames.has(args[i - 1]));
const [url, outdir] = positional;
if (!url || !outdir) {
  console.error('usage: node serve_page.mjs URL OUTDIR [--wav F.wav] [--text "a person waves"] [--num N] [--timeout S]');
  process.exit(2);
}
const wav = opt("--wav", "");
const caption = opt("--text", "a person waves");
const num = Number(opt("--num", "1"));
const jobTimeout = 1000 * Number(opt("--timeout", "120"));
const MIN_SHARE = 0.005;  // share of the canvas's pixels that must differ between the figures and the empty scene
fs.mkdirSync(outdir, { recursive: true });

const baseArgs = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                  "--autoplay-policy=no-user-gesture-required"];
const launch = (extra = []) => puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [...baseArgs, ...extra],
});

const oneLine = (e) => String(e && e.message ? e.message : e).split("\n")[0];

// A page with its console errors kept, for a failure's reason.
async function openPage(browser) {
  const page = await browser.newPage();
  await page.setViewport({ width: 1280, height: 800 });
  const errors = [];
  page.on("pageerror", (e) => errors.push(oneLine(e)));
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("requestfailed", (r) => errors.push(`${r.url()}: ${r.failure() && r.failure().errorText}`));
  page.lastError = () => errors[errors.length - 1] || "";
  await page.goto(url, { waitUntil: "load", timeout: 30000 });
  return page;
}

// Waits for fn (page-side source) to be true, or for the page's error state; throws a one-line reason.
async function waitFor(page, fn, timeout, what) {
  try {
    await page.waitForFunction(`(${fn}) || (window.ude2 && ude2.state === "error")`, { timeout, polling: 50 });
  } catch (e) {
    const s = await page.evaluate(() => ({ state: window.ude2 && ude2.state,
                                           status: (document.getElementById("status") || {}).textContent }))
      .catch(() => ({}));
    throw new Error(`timed out after ${timeout / 1000} s waiting for ${what} (state ${s.state}, status "${s.status}")` +
                    (page.lastError() ? `; page: ${page.lastError()}` : ""));
  }
  const err = await page.evaluate(() => (ude2.state === "error" ? ude2.error || "unknown error" : null));
  if (err) throw new Error(`the page shows an error while waiting for ${what}: ${err}`);
}

// Loads the models and selects the first one with the domain; returns it.
async function chooseModel(page, domain) {
  await waitFor(page, "window.ude2 && ude2.models", 30000, "/v1/models");
  const models = await page.evaluate(() => ude2.models);
  const model = models.find((m) => (m.domains || []).includes(domain));
  if (!model) throw new Error(`no model with the ${domain} domain among ${models.map((m) => m.name).join(", ")}`);
  await page.select("#model", model.name);
  await page.select("#modality", domain);
  return model;
}

// Share of pixels inside rect that differ (any channel by more than 24 of 255) between two PNG screenshots.
async function differingShare(page, pngA, pngB, rect) {
  return page.evaluate(async (a, b, r) => {
    const pixels = async (b64) => {
      const bytes = Uint8Array.from(atob(b64), (ch) => ch.charCodeAt(0));
      const bmp = await createImageBitmap(new Blob([bytes], { type: "image/png" }));
      const c = new OffscreenCanvas(bmp.width, bmp.height);
      const g = c.getContext("2d");
      g.drawImage(bmp, 0, 0);
      return g.getImageData(r.x, r.y, r.w, r.h).data;
    };
    const [pa, pb] = [await pixels(a), await pixels(b)];
    let differ = 0;
    for (let i = 0; i < pa.length; i += 4) {
      const d = Math.max(Math.abs(pa[i] - pb[i]), Math.abs(pa[i + 1] - pb[i + 1]), Math.abs(pa[i + 2] - pb[i + 2]));
      if (d > 24) differ += 1;
    }
    return differ / (r.w * r.h);
  }, Buffer.from(pngA).toString("base64"), Buffer.from(pngB).toString("base64"), rect);
}

// HIERARCHY first, a "Frames: N" line with N > 0, and N motion lines after "Frame Time:".
function checkBvh(text) {
  if (!text.startsWith("HIERARCHY")) throw new Error(`the BVH does not start with HIERARCHY: "${text.slice(0, 40)}"`);
  const lines = text.split(/\r?\n/);
  const fi = lines.findIndex((l) => /^Frames:\s*\d+\s*$/.test(l.trim()));
  if (fi < 0) throw new Error("the BVH has no Frames: line");
  const frames = Number(lines[fi].trim().split(/\s+/)[1]);
  if (!(frames > 0)) throw new Error(`the BVH has ${frames} frames`);
  if (!/^Frame Time:/.test((lines[fi + 1] || "").trim())) throw new Error("the BVH has no Frame Time: line after Frames:");
  const motion = lines.slice(fi + 2).filter((l) => l.trim() !== "").length;
  if (motion !== frames) throw new Error(`the BVH says ${frames} frames but has ${motion} motion lines`);
  return frames;
}

async function textStep(result) {
  const browser = await launch();
  try {
    const page = await openPage(browser);
    await chooseModel(page, "text");
    await page.$eval("#caption", (el) => { el.value = ""; });
    await page.type("#caption", caption);
    await page.$eval("#num", (el, n) => { el.value = String(n); }, num);
    const t0 = Date.now();
    await page.click("#generate");
    await waitFor(page, 'ude2.state === "ready"', jobTimeout, "the job's samples");
    const wallS = (Date.now() - t0) / 1000;
    const info = await page.evaluate(() => ({ duration: ude2.duration, figures: ude2.figures, job: ude2.job,
                                              rendered: ude2.renderedFrames }));
    const job = info.job;
    if (info.figures !== job.samples) throw new Error(`the page shows ${info.figures} figures of ${job.samples} samples`);
    if (!(info.duration > 0)) throw new Error(`the clip lasts ${info.duration} s`);
    // Every file of every sample has its download link.
    const links = await page.$$eval("#downloads a[download]", (as) => as.map((a) => `${a.dataset.sample}/${a.dataset.format}`));
    const missing = job.files.filter((f) => !links.includes(`${f.sample}/${f.format}`)).map((f) => f.name);
    if (missing.length) throw new Error(`no download link for ${missing.join(", ")}`);

    // Mid-clip with the figures, then the empty scene; the canvas must differ.
    await page.evaluate((t) => ude2.seek(t), info.duration / 2);
    const shot = await page.screenshot({ path: path.join(outdir, "text.png") });
    await page.evaluate(() => ude2.hideFigures(true));
    const empty = await page.screenshot({ path: path.join(outdir, "empty.png") });
    await page.evaluate(() => ude2.hideFigures(false));
    const rect = await page.$eval("#view canvas", (c) => {
      const b = c.getBoundingClientRect();
      return { x: Math.round(b.left), y: Math.round(b.top), w: Math.round(b.width), h: Math.round(b.height) };
    });
    if (rect.w < 10 || rect.h < 10) throw new Error(`the canvas is ${rect.w}x${rect.h}`);
    const share = await differingShare(page, shot, empty, rect);
    Object.assign(result, { duration: info.duration, samples: job.samples, fps: job.fps, took_s: job.took_s,
                            wall_s: wallS, differing_share: share, canvas: [rect.w, rect.h] });
    if (!(share > MIN_SHARE)) {
      throw new Error(`only ${(100 * share).toFixed(3)}% of the canvas differs from the empty scene (need > ${100 * MIN_SHARE}%)`);
    }

    // Sample 0's BVH, fetched through its download link.
    const href = await page.$eval('a[data-format="bvh"][data-sample="0"]', (a) => a.href)
      .catch(() => { throw new Error('no a[data-format="bvh"][data-sample="0"] link (was bvh among the formats?)'); });
    const bvh = await page.evaluate(async (h) => {
      const r = await fetch(h);
      return { status: r.status, text: await r.text() };
    }, href);
    if (bvh.status !== 200) throw new Error(`GET ${href}: HTTP ${bvh.status}: ${bvh.text.slice(0, 120)}`);
    fs.writeFileSync(path.join(outdir, "text.bvh"), bvh.text);
    result.frames = checkBvh(bvh.text);
    return `text: "${caption}" -> ${job.samples} sample(s), ${result.frames} frames, ${info.duration.toFixed(2)} s ` +
           `(job ${wallS.toFixed(1)} s); ${(100 * share).toFixed(2)}% of the canvas differs from the empty scene; ` +
           `BVH ok (${path.join(outdir, "text.bvh")})`;
  } finally {
    await browser.close();
  }
}

// An uploaded recording: generate a speech job from the WAV, play it, and require the motion's clock to follow the
// <audio> element's (what keeps the gestures on the words).
async function audioStep(result) {
  const browser = await launch();
  try {
    const page = await openPage(browser);
    await chooseModel(page, "speech");
    const input = await page.$("#audio-file");
    await input.uploadFile(wav);
    await page.$eval("#num", (el) => { el.value = "1"; });
    await page.click("#generate");
    await waitFor(page, 'ude2.state === "ready"', jobTimeout, "the speech job's sample");
    await waitFor(page, "ude2.clock().src", 10000, "the job's audio in the <audio> element");
    // Play from the start (the page plays on load; seek makes it deterministic), then read both clocks.
    await page.evaluate(() => { ude2.seek(0); return document.getElementById("audio").play(); });
    await waitFor(page, "ude2.clock().audio > 1.0", 20000, "the audio playing past 1 s");
    const gaps = [];
    for (let k = 0; k < 10; ++k) {
      await sleep(100);
      // After an animation frame, the clock the figures were posed at and the audio's.
      const c = await page.evaluate(() => new Promise((ok) => requestAnimationFrame(() => ok(ude2.clock()))));
      gaps.push(Math.abs(c.t - c.audio));
    }
    // The user drags the audio's own slider back to 0.5 s: the figures follow it there.
    const back = await page.evaluate(() => new Promise((ok) => {
      const a = document.getElementById("audio");
      a.addEventListener("seeked", () => requestAnimationFrame(() => requestAnimationFrame(() => ok(ude2.clock()))),
                         { once: true });
      a.currentTime = 0.5;
    }));
    gaps.push(Math.abs(back.t - back.audio));
    if (!(back.t < 1.0)) throw new Error(`after the audio was moved to 0.5 s the motion is at ${back.t.toFixed(2)} s`);
    const worst = Math.max(...gaps);
    const c = await page.evaluate(() => ude2.clock());
    Object.assign(result, { worst_gap_s: worst, audio_at_s: c.audio, job: await page.evaluate(() => ude2.job.id) });
    if (c.paused) throw new Error("the audio stopped before the check ended");
    // One animation frame of drift at most (the clock reads currentTime once per frame).
    if (!(worst < 0.1)) throw new Error(`the motion's clock is ${worst.toFixed(3)} s away from the audio's`);
    return `audio: the speech job's motion follows its audio: ${(1000 * worst).toFixed(0)} ms apart at most ` +
           `over 10 reads and a seek back to 0.5 s (audio at ${c.audio.toFixed(2)} s)`;
  } finally {
    await browser.close();
  }
}

const sleep = (ms) => new Promise((ok) => setTimeout(ok, ms));

// Seconds of audio in a PCM WAV (its fmt byte rate and data size).
function wavSeconds(file) {
  const b = fs.readFileSync(file);
  if (b.toString("ascii", 0, 4) !== "RIFF" || b.toString("ascii", 8, 12) !== "WAVE") throw new Error(`${file} is not a WAV`);
  let byteRate = 0;
  for (let off = 12; off + 8 <= b.length;) {
    const id = b.toString("ascii", off, off + 4);
    const size = b.readUInt32LE(off + 4);
    if (id === "fmt ") byteRate = b.readUInt32LE(off + 16);
    if (id === "data") {
      if (!byteRate) break;
      return Math.min(size, b.length - off - 8) / byteRate;
    }
    off += 8 + size + (size & 1);
  }
  throw new Error(`${file}: no fmt/data chunks`);
}

async function micStep(result) {
  const wavS = wavSeconds(wav);
  const browser = await launch(["--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
                                `--use-file-for-fake-audio-capture=${path.resolve(wav)}%noloop`]);
  try {
    const page = await openPage(browser);
    const model = await chooseModel(page, "speech");
    await waitFor(page, '!document.getElementById("mic").disabled', 5000, "the microphone button");
    const t0 = Date.now();
    await page.click("#mic");
    await waitFor(page, "ude2.framesReceived > 0", 1000 * (wavS + 30), "the first streamed frame");
    const nodeFirst = (Date.now() - t0) / 1000;
    const [pageFirst, marks] = await page.evaluate(() => [ude2.firstFrameMs, ude2.streamMarks]);
    result.marks_ms = marks;  // when the socket opened, the skeleton came, the microphone started, ...
    const firstS = pageFirst != null ? pageFirst / 1000 : nodeFirst;
    result.first_frame_s = firstS;
    result.wav_s = wavS;
    if (!(firstS < wavS)) {
      throw new Error(`the first frame came after ${firstS.toFixed(2)} s, once the ${wavS.toFixed(2)} s WAV had ended`);
    }
    // A frame on screen, then the screenshot while the stream still runs.
    await waitFor(page, "ude2.framesShown > 0", 3000, "a streamed frame on screen");
    await page.screenshot({ path: path.join(outdir, "mic.png") });
    const still = await page.evaluate(() => ude2.state);
    if (still !== "streaming") throw new Error(`the stream was ${still} at the screenshot, not streaming`);
    // Let the whole WAV play into the stream (it starts when the page's microphone does), then stop.
    const micMs = await page.evaluate(() => (ude2.streamMarks && ude2.streamMarks.mic) || 0);
    const left = t0 + micMs + 1000 * wavS + 400 - Date.now();
    if (left > 0) await new Promise((ok) => setTimeout(ok, left));
    await page.click("#stop");
    await waitFor(page, "ude2.lastEnd", 60000, "the stream's end message");
    const s = await page.evaluate(() => ({ end: ude2.lastEnd, frames: ude2.framesReceived, windows: ude2.windows,
                                           state: ude2.state }));
    const end = s.end;
    const lat = end.latency_ms || {};
    Object.assign(result, { model: model.name, frames: end.frames, windows: end.windows, frames_received: s.frames,
                            windows_received: s.windows, latency_ms: { median: lat.median, p95: lat.p95, max: lat.max },
                            rtf: end.rtf, end });
    if (!(end.frames > 0)) throw new Error(`the end message says ${end.frames} frames`);
    if (!(end.windows > 0)) throw new Error(`the end message says ${end.windows} windows`);
    if (s.frames !== end.frames) throw new Error(`the page received ${s.frames} frames, the end message says ${end.frames}`);
    if (s.windows !== end.windows) {
      throw new Error(`the page received ${s.windows} window messages, the end message says ${end.windows}`);
    }
    const ms = (v) => (v == null ? "?" : `${Number(v).toFixed(0)} ms`);
    return `mic: first frame after ${firstS.toFixed(2)} s of the ${wavS.toFixed(2)} s WAV; ${end.frames} frames, ` +
           `${end.windows} windows; latency median ${ms(lat.median)}, p95 ${ms(lat.p95)}` +
           (end.rtf != null ? `; rtf ${Number(end.rtf).toFixed(3)}` : "") + ` (${model.name})`;
  } finally {
    await browser.close();
  }
}

const steps = [["text", textStep]];
if (wav) steps.push(["audio", audioStep], ["mic", micStep]);
const results = {};
let ok = true;
for (const [name, step] of steps) {
  results[name] = {};
  try {
    console.log(await step(results[name]));
    results[name].ok = true;
  } catch (e) {
    ok = false;
    results[name].ok = false;
    results[name].error = oneLine(e);
    console.log(`FAIL ${name}: ${oneLine(e)}`);
  }
}
fs.writeFileSync(path.join(outdir, "result.json"), JSON.stringify(results, null, 2) + "\n");
process.exit(ok ? 0 : 1);
