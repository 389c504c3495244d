// plotly charts of a job's results. plotly.min.js is served by this server from the installed plotly
// package (/static/plotly.min.js), loaded on first use.

let loading = null;

export function loadPlotly() {
  if (window.Plotly) return Promise.resolve(window.Plotly);
  if (!loading) {
    loading = new Promise((resolve, reject) => {
      const s = document.createElement("script");
      s.src = "/static/plotly.min.js";
      s.addEventListener("load", () => resolve(window.Plotly));
      s.addEventListener("error", () => { loading = null; reject(new Error("plotly.min.js could not be loaded")); });
      document.head.append(s);
    });
  }
  return loading;
}

const CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ["select2d", "lasso2d"] };
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2", "#7f7f7f"];

function baseLayout(title, xTitle, yTitle) {
  return {
    title: { text: title, font: { size: 15 } },
    margin: { l: 64, r: 20, t: 44, b: 48 },
    xaxis: { title: { text: xTitle }, zeroline: false },
    yaxis: { title: { text: yTitle }, zeroline: true },
    legend: { orientation: "h", y: -0.22 },
    hovermode: "x unified",
    paper_bgcolor: "#fff",
    plot_bgcolor: "#fbfcfe",
  };
}

/** Displacement of each bridge point: dy with the axis reversed (deflection downward, seed 000 Fig. 11)
 *  or dx. disp: parseCsv of displacement.csv; labels: id → label. */
export function displacementTraces(disp, ids, labels, component, dash = "solid") {
  return ids.map((id, i) => {
    const values = disp.cols[`${id}_${component}_mm`] || [];
    const valid = disp.cols[`${id}_valid`] || [];
    return {
      type: "scatter",
      mode: "lines",
      name: labels[id] ? `${id} (${labels[id]})` : id,
      x: disp.cols.t_s,
      y: values.map((v, k) => (valid[k] === 0 ? null : v)),
      line: { width: 1.4, color: COLORS[i % COLORS.length], dash },
      connectgaps: false,
    };
  });
}

export async function displacementChart(el, traces, { title, component, yRange }) {
  const Plotly = await loadPlotly();
  const layout = baseLayout(
    title,
    "time (s)",
    component === "dy" ? "deflection dy (mm), downward ↓" : "horizontal dx (mm), along the span →",
  );
  if (component === "dy") layout.yaxis.autorange = yRange ? undefined : "reversed";
  if (yRange) layout.yaxis.range = component === "dy" ? [yRange[1], yRange[0]] : yRange;
  await Plotly.react(el, traces, layout, CONFIG);
}

export function rangeOf(traceLists) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const traces of traceLists) {
    for (const t of traces) {
      for (const v of t.y) {
        if (v === null || Number.isNaN(v)) continue;
        lo = Math.min(lo, v);
        hi = Math.max(hi, v);
      }
    }
  }
  if (!Number.isFinite(lo)) return null;
  const pad = Math.max((hi - lo) * 0.06, 0.01);
  return [lo - pad, hi + pad];
}

/** Vehicle position (left axis) and speed (right axis) over time (seed 000 Fig. 15). */
export async function vehicleChart(el, veh) {
  const Plotly = await loadPlotly();
  const located = veh.cols.located || [];
  const mask = (arr) => (arr || []).map((v, k) => (located[k] === 0 ? null : v));
  const traces = [
    { type: "scatter", mode: "lines", name: "position x (mm)", x: veh.cols.t_s, y: mask(veh.cols.x_mm), line: { color: COLORS[0] } },
    {
      type: "scatter", mode: "lines", name: "speed (mm/s)", x: veh.cols.t_s, y: mask(veh.cols.speed_mm_s), yaxis: "y2",
      line: { color: COLORS[1], dash: "dot" },
    },
  ];
  const layout = baseLayout("Vehicle position and speed", "time (s)", "position along the span x (mm)");
  layout.yaxis.rangemode = "tozero";
  layout.yaxis2 = { title: { text: "speed (mm/s)" }, overlaying: "y", side: "right", zeroline: false, rangemode: "tozero" };
  layout.margin.r = 64;
  await Plotly.react(el, traces, layout, CONFIG);
}

/** The spectrogram as a heat map, with the ridge and the expected frequencies over it (Figs. 16, 17). */
export async function spectrogramChart(el, sg, { method, signal }) {
  const Plotly = await loadPlotly();
  const traces = [{
    type: "heatmap", name: "power", x: sg.t_s, y: sg.f_hz, z: sg.power, colorscale: "Viridis",
    colorbar: { title: { text: "power" } }, hovertemplate: "t %{x:.2f} s<br>f %{y:.2f} Hz<br>%{z:.3g}<extra></extra>",
  }];
  if (Array.isArray(sg.ridge_hz)) {
    traces.push({
      type: "scatter", mode: "lines", name: "ridge (measured)", x: sg.t_s, y: sg.ridge_hz,
      line: { color: "#ffffff", width: 2 },
    });
  }
  const fs = (sg.f_hz || []).filter((f) => f !== null);
  const [fLo, fHi] = [Math.min(...fs), Math.max(...fs)];
  if (Array.isArray(sg.model_hz)) {
    sg.model_hz.forEach((row, i) => {
      if (fs.length && !row.some((f) => f !== null && f <= fHi)) return; // above the band: not seen
      traces.push({
        type: "scatter", mode: "lines", name: `expected, mode ${i + 1} (VBI model)`, x: sg.t_s, y: row,
        line: { color: "#ff5a36", width: 2, dash: "dash" },
      });
    });
  }
  const layout = baseLayout(
    `Spectrogram (${String(method || "").toUpperCase()}) of ${signal || "the signal"}`, "time (s)", "frequency (Hz)",
  );
  layout.hovermode = "closest";
  if (fs.length) layout.yaxis.range = [fLo, fHi]; // the computed band: expected modes above it are not seen
  layout.legend = { orientation: "h", y: -0.22 };
  await Plotly.react(el, traces, layout, CONFIG);
}

/** Fit a chart to its container again (after the container changed size). */
export function resize(el) {
  // only a chart still on the page and displayed (plotly rejects others: the user may have moved on)
  if (!window.Plotly || !el || !el.data || !el.isConnected || el.offsetParent === null) return;
  window.Plotly.Plots.resize(el).catch(() => {});
}

export function purge(el) {
  if (window.Plotly && el) window.Plotly.purge(el);
}
