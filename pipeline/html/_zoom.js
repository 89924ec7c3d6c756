// Full resolution on zoom, without a server (see pipeline/html/_series.py for the format).
// The packed columns sit in <script id="trial-packed" type="application/json">; a column
// is inflated (DecompressionStream, built into the browser) the first time a zoom needs it.
(function () {
  "use strict";
  const decoded = {};
  let packed = null;

  function columns() {
    if (packed === null) {
      packed = JSON.parse(document.getElementById("trial-packed").textContent);
    }
    return packed;
  }

  async function inflate(p) {
    const text = atob(p.data);
    const bin = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) bin[i] = text.charCodeAt(i);
    const stream = new Blob([bin]).stream().pipeThrough(new DecompressionStream("deflate"));
    const planes = new Uint8Array(await new Response(stream).arrayBuffer());
    const n = p.length;
    const bytes = new Uint8Array(n * 4);
    for (let b = 0; b < 4; b++) {
      const off = b * n;
      for (let i = 0; i < n; i++) bytes[i * 4 + b] = planes[off + i];
    }
    const deltas = new Int32Array(bytes.buffer);
    const out = new Float64Array(n);
    let acc = p.first;
    for (let i = 0; i < n; i++) {
      acc += deltas[i];
      out[i] = acc * p.quantum;
    }
    for (const i of p.nan_at) out[i] = NaN;
    return out;
  }

  function column(key) {
    if (!(key in decoded)) decoded[key] = inflate(columns()[key]);
    return decoded[key];
  }

  function lowerBound(a, x) {
    let lo = 0, hi = a.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (a[mid] < x) lo = mid + 1; else hi = mid;
    }
    return lo;
  }

  const state = new Map();

  // Show ``source`` at full resolution when its x range holds at most ``fullPoints``
  // samples, else its overview (the data it was created with).
  async function update(source, xr, spec) {
    let st = state.get(source.id);
    if (st === undefined) {
      st = { overview: source.data, showing: "overview", serial: 0 };
      state.set(source.id, st);
    }
    const serial = ++st.serial;
    const meta = columns()[spec.time];
    const span = xr.end - xr.start;
    const inView = span * meta.length / Math.max(spec.duration_s, 1e-9);
    if (inView > spec.full_points) {
      if (st.showing !== "overview") {
        source.data = st.overview;
        st.showing = "overview";
      }
      return;
    }
    const t = await column(spec.time);
    const cols = {};
    for (const [name, key] of Object.entries(spec.columns)) cols[name] = await column(key);
    if (serial !== st.serial) return; // a later zoom is already being drawn
    const pad = 0.05 * span;
    const i0 = Math.max(0, lowerBound(t, xr.start - pad) - 1);
    const i1 = Math.min(t.length, lowerBound(t, xr.end + pad) + 1);
    const data = { x: t.slice(i0, i1) };
    for (const [name, values] of Object.entries(cols)) data[name] = values.slice(i0, i1);
    source.data = data;
    st.showing = "full";
  }

  const timers = new Map();
  window.trialZoom = function (source, xr, spec) {
    clearTimeout(timers.get(source.id));
    timers.set(source.id, setTimeout(() => {
      update(source, xr, spec).catch((e) => console.warn("trial report: zoom", e));
    }, 40));
  };

  // Plots that open zoomed in (one per step) load their full data once the page is up.
  function boot() {
    const B = window.Bokeh;
    if (!B || !B.documents || B.documents.length === 0) {
      setTimeout(boot, 50);
      return;
    }
    const doc = B.documents[0];
    const specs = JSON.parse(document.getElementById("trial-bindings").textContent);
    for (const b of specs) {
      const source = doc.get_model_by_name(b.source);
      const xr = doc.get_model_by_name(b.range);
      if (!source || !xr) {
        setTimeout(boot, 50);
        return;
      }
    }
    for (const b of specs) {
      if (b.at_start) {
        const source = doc.get_model_by_name(b.source);
        window.trialZoom(source, doc.get_model_by_name(b.range), b.spec);
      }
    }
    document.body.dataset.trialReady = "1";
  }
  window.addEventListener("load", boot);
})();
