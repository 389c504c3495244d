// "Compare with sensors" on a job's result page: upload a contact-sensor record (CSV) with the pairing
// of bridge points and sensors (POST /api/v1/jobs/{id}/comparisons, multipart) and show what the server
// found: the lag between the two clocks, per displacement sensor RMSE, peak error and correlation, per
// accelerometer the two ridges (sensor and vision) and their difference. Earlier comparisons are listed.

import * as api from "./api.js";
import { fmtDate, fmtNum, h, message, replace, shortId } from "./ui.js";

function table(headers, rows, attrs = {}) {
  return h("table.list.compact", attrs,
    h("thead", {}, h("tr", {}, headers.map((t) => h("th", {}, t)))),
    h("tbody", {}, rows.map((r) => h("tr", {}, r.map((c) => h("td", {}, c))))));
}

const mm = (x) => (x === null || x === undefined ? "–" : `${fmtNum(x, 3)} mm`);
const hz = (x) => (x === null || x === undefined ? "–" : `${fmtNum(x, 2)} Hz`);

/** One comparison's summary as tables. */
export function comparisonView(c) {
  const s = c.summary;
  const disp = s.pairs.filter((p) => p.kind === "displacement");
  const acc = s.pairs.filter((p) => p.kind === "acceleration");
  const lag = s.lag || {};
  return h("div.comparison-result", { "data-testid": "comparison-result", "data-comparison-id": c.id },
    h("p", {}, h("strong", {}, `${c.request.filename || "sensors"}`), h("span.muted", {}, ` · ${fmtDate(c.created_at)} · `),
      h("span", { "data-testid": "comparison-lag" }, `lag ${fmtNum(s.lag_s, 4)} s`),
      h("span.muted", {}, ` (sensor time = vision time + lag; ${lag.method || ""}`
        + `${lag.peak_r !== null && lag.peak_r !== undefined ? `, r = ${fmtNum(lag.peak_r, 3)}` : ""})`)),
    disp.length ? table(["point", "sensor", "samples", "RMSE", "largest |error|", "peak error", "correlation"],
      disp.map((p) => [`${p.point} (${p.axis})`, `${p.sensor} [${p.unit}]`, String(p.samples), mm(p.rmse_mm),
        mm(p.max_abs_error_mm),
        `${mm(p.peak_error_mm)}${p.peak_error_pct === null ? "" : ` (${fmtNum(p.peak_error_pct, 1)} %)`}`,
        fmtNum(p.correlation, 4)]), { "data-testid": "comparison-displacement" }) : null,
    acc.length ? table(["point", "sensor", "band", "ridge: sensor", "ridge: vision", "median |Δ|", "RMS Δ",
      "ridges compared", "acceleration RMSE", "correlation"],
    acc.map((p) => [`${p.point} (${p.axis})`, `${p.sensor} [${p.unit}]`,
      `${fmtNum(p.band_hz[0], 2)}–${fmtNum(p.band_hz[1], 2)} Hz`, hz(p.ridge_sensor_median_hz),
      hz(p.ridge_vision_median_hz), hz(p.ridge_median_abs_diff_hz), hz(p.ridge_rms_diff_hz),
      p.ridge_compared_s === undefined || p.ridge_compared_s === null ? "–"
        : `${fmtNum(p.ridge_compared_s, 2)} s (${fmtNum(100 * p.ridge_compared_fraction, 0)} %)`,
      p.acc_rmse_m_s2 === null ? "–" : `${fmtNum(p.acc_rmse_m_s2, 4)} m/s²`, fmtNum(p.acc_correlation, 3)]),
    { "data-testid": "comparison-acceleration" }) : null,
    (s.warnings || []).length ? h("ul.warnings", { "data-testid": "comparison-warnings" }, s.warnings.map((w) => h("li", {}, w))) : null,
    c.aligned_csv ? h("p", {}, h("a", { href: c.aligned_csv, download: `${shortId(c.id)}-aligned.csv` }, "aligned.csv"),
      h("span.muted", {}, " the two records on the clip's frames")) : null);
}

/** The panel of a succeeded job; bridgeIds: its bridge points (the map's placeholder). */
export function comparePanel(job, bridgeIds) {
  const mid = bridgeIds.includes("p4") ? "p4" : bridgeIds[Math.floor(bridgeIds.length / 2)] || "p1";
  const file = h("input#cmp-file", { type: "file", name: "file", accept: ".csv,text/csv", required: true, "data-testid": "compare-file" });
  const map = h("input#cmp-map", { name: "map", required: true, placeholder: `${mid}=LVDT1, ${mid}=ACC1`, "data-testid": "compare-map" });
  const kinds = h("input#cmp-kinds", { name: "kinds", placeholder: "ACC1=acceleration", "data-testid": "compare-kinds" });
  const units = h("input#cmp-units", { name: "units", placeholder: "LVDT1=mm, ACC1=g (else from the header: LVDT1[mm])" });
  const timeColumn = h("input#cmp-time", { name: "time_column", placeholder: "found by name (time, t_s, …)" });
  const rate = h("input#cmp-fs", { name: "fs_hz", type: "number", step: "any", min: "0", placeholder: "or a sample rate, Hz" });
  const out = h("div", { "data-testid": "compare-output" });
  const earlier = h("div", { "data-testid": "compare-earlier" });
  const button = h("button.primary", { type: "submit", "data-testid": "compare-submit" }, "Compare");
  const field = (label, input) => h("div.field", {}, h("label", { for: input.id }, label), input);

  const loadEarlier = async () => {
    const page = await api.get(`/jobs/${job.id}/comparisons?limit=20`);
    replace(earlier, page.items.length
      ? [h("h3", {}, `Comparisons (${page.total})`), page.items.map(comparisonView)]
      : h("p.muted", {}, "No comparisons of this job yet."));
  };

  const form = h("form", {
    "data-testid": "compare-form",
    onsubmit: async (e) => {
      e.preventDefault();
      button.disabled = true;
      replace(out, h("p.muted", {}, "Comparing…"));
      const fd = new FormData();
      if (file.files[0]) fd.append("file", file.files[0]);
      for (const [k, el] of [["map", map], ["kinds", kinds], ["units", units], ["time_column", timeColumn], ["fs_hz", rate]]) {
        if (el.value.trim()) fd.append(k, el.value.trim());
      }
      try {
        await api.postForm(`/jobs/${job.id}/comparisons`, fd);
        replace(out, message("ok", "Compared: the result is the first of the list below."));
        await loadEarlier();
      } catch (ex) {
        const lines = ex.errors && ex.errors.length ? ex.errors.map((er) => `${er.field}: ${er.message}`) : [ex.message];
        replace(out, h("div.error-box", { "data-testid": "compare-error" }, h("strong", {}, ex.title), lines.map((l) => h("div", {}, l))));
      } finally {
        button.disabled = false;
      }
    },
  },
  h("div.form-grid", {},
    field("Sensor record (CSV)", file),
    field("Sensors at points", map),
    field("Kinds", kinds),
    field("Units", units),
    field("Time column", timeColumn),
    field("Sample rate (Hz)", rate)),
  button, out);

  const panel = h("section.card", { "data-testid": "sensor-compare" },
    h("h2", {}, "Compare with sensors"),
    h("p.muted", {}, "A contact-sensor record (CSV with a header row: a time column or a sample rate, one column per "
      + "sensor) beside this job's displacement: the two clocks are aligned by cross-correlation, then each LVDT is "
      + "compared with its point (RMSE, peak error, correlation) and each accelerometer's spectrogram ridge with the "
      + "vision one. Displacement sensors must read deflection as positive (Y downward)."),
    form, earlier);
  loadEarlier().catch((ex) => replace(earlier, message("error", `Earlier comparisons could not be loaded: ${ex.message}`)));
  return panel;
}
