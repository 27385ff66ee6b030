// AudioWorklet processor: the microphone's channels, 128 frames per render quantum, batched into
// interleaved Float32Array blocks of BLOCK frames and transferred to the audio worker through the
// MessagePort it is given ({port}). It computes nothing: the listener is the wasm core's.
const BLOCK = 1024;

class Capture extends AudioWorkletProcessor {
  constructor() {
    super();
    this.out = null;
    this.buf = null;
    this.n = 0;
    this.port.onmessage = (e) => { if (e.data && e.data.port) this.out = e.data.port; };
  }

  process(inputs) {
    const input = inputs[0];
    if (!this.out || !input || input.length === 0) return true;
    const c = input.length;
    if (!this.buf || this.buf.length !== BLOCK * c) { this.buf = new Float32Array(BLOCK * c); this.n = 0; }
    const frames = input[0].length;
    for (let i = 0; i < frames; i++) {
      for (let k = 0; k < c; k++) this.buf[(this.n + i) * c + k] = input[k][i];
    }
    this.n += frames;
    if (this.n >= BLOCK) {
      const b = this.buf;
      this.out.postMessage({ channels: c, samples: b }, [b.buffer]);
      this.buf = new Float32Array(BLOCK * c);
      this.n = 0;
    }
    return true;
  }
}

registerProcessor('spiketrack-capture', Capture);
