// The live stream of a session (server-sent events) into fixed-size ring buffers: memory
// stays flat however long the session runs.
export type LivePayload = {
  rig: string;
  session: string;
  state: string;
  seq: number[];
  t: number[];
  x: [number, number][];
  x_des: [number, number][];
  region: number[];
  sector: number[];
  f_h: [number, number][];
  f_allowed?: ([number, number] | null)[] | null;
  k_p: number[];
  /** First event only: the session's stored samples (50 Hz) per region, through `through_seq`. */
  so_far?: { counts: number[]; through_seq: number };
};

export class Ring {
  readonly t: Float64Array;
  readonly err: Float64Array;
  readonly fh: Float64Array;
  readonly fa: Float64Array;
  readonly region: Uint8Array;
  readonly x: Float64Array;
  readonly y: Float64Array;
  head = 0;
  size = 0;
  total = 0;
  /** Samples per region (H-DR … SS-SR) of the whole session: what the server had stored
   * when the stream opened, plus every streamed sample after it. */
  counts = [0, 0, 0, 0];
  private countedThrough = -1;
  lastRegion = -1;
  lastErr = NaN;
  lastFh = NaN;
  constructor(readonly capacity: number) {
    this.t = new Float64Array(capacity);
    this.err = new Float64Array(capacity);
    this.fh = new Float64Array(capacity);
    this.fa = new Float64Array(capacity);
    this.region = new Uint8Array(capacity);
    this.x = new Float64Array(capacity);
    this.y = new Float64Array(capacity);
  }
  /** Append a batch; `t0` (s, rig clock) is subtracted from its times (session time). */
  push(p: LivePayload, t0 = 0): void {
    if (p.so_far && this.total === 0 && p.so_far.counts.length === 4) {
      this.counts = p.so_far.counts.slice();
      this.countedThrough = p.so_far.through_seq;
    }
    for (let i = 0; i < p.seq.length; i++) {
      if (!p.x?.[i] || !p.x_des?.[i] || !p.f_h?.[i]) continue;
      const k = this.head;
      const dx = p.x[i][0] - p.x_des[i][0];
      const dy = p.x[i][1] - p.x_des[i][1];
      this.t[k] = p.t[i] - t0;
      this.err[k] = Math.hypot(dx, dy) * 100;
      this.fh[k] = Math.hypot(p.f_h[i][0], p.f_h[i][1]);
      const fa = p.f_allowed?.[i];
      this.fa[k] = fa ? Math.hypot(fa[0], fa[1]) : NaN;
      this.region[k] = p.region[i];
      this.x[k] = p.x[i][0];
      this.y[k] = p.x[i][1];
      if (p.region[i] < 4 && p.seq[i] > this.countedThrough) this.counts[p.region[i]]++;
      this.head = (k + 1) % this.capacity;
      this.size = Math.min(this.capacity, this.size + 1);
      this.total++;
      this.lastRegion = p.region[i];
      this.lastErr = this.err[k];
      this.lastFh = this.fh[k];
    }
  }
  /** Oldest-first copies into preallocated arrays of length `size` (reused). */
  ordered(src: Float64Array, out: Float64Array): Float64Array {
    const n = this.size;
    const start = (this.head - n + this.capacity) % this.capacity;
    const first = Math.min(n, this.capacity - start);
    out.set(src.subarray(start, start + first), 0);
    if (first < n) out.set(src.subarray(0, n - first), first);
    return out;
  }
}
