// AudioWorklet processor "pcm-capture": gathers the microphone's first channel (the context runs at 16 kHz) into
// chunks of `chunk` samples (default 1600: 100 ms) and posts each to the main thread as a Float32Array. A "flush"
// message posts what is buffered so far, then the string "flushed", so the tail of the audio is not lost when the
// user stops and the main thread knows when the last chunk has been handed over.
class PcmCapture extends AudioWorkletProcessor {
  constructor(options) {
    super();
    this.size = (options && options.processorOptions && options.processorOptions.chunk) || 1600;
    this.buf = new Float32Array(this.size);
    this.fill = 0;
    this.port.onmessage = (e) => {
      if (e.data !== "flush") return;
      this.post();
      this.port.postMessage("flushed");
    };
  }

  post() {
    if (this.fill === 0) return;
    const out = this.buf.slice(0, this.fill);
    this.port.postMessage(out, [out.buffer]);
    this.fill = 0;
  }

  process(inputs) {
    const ch = inputs[0] && inputs[0][0];
    if (ch) {
      let i = 0;
      while (i < ch.length) {
        const n = Math.min(ch.length - i, this.size - this.fill);
        this.buf.set(ch.subarray(i, i + n), this.fill);
        this.fill += n;
        i += n;
        if (this.fill === this.size) this.post();
      }
    }
    return true;  // keep running while the source is connected
  }
}

registerProcessor("pcm-capture", PcmCapture);
