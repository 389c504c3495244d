// A job: live status while it runs (ETag polling), cancel, the error in words if it failed; once it
// succeeded, its results: displacement (with the KLT baseline beside it on request), vehicle position
// and speed, spectrogram with ridge and expected frequencies, the summary, downloads, annotated video.

import * as api from "./api.js";
import * as charts from "./charts.js";
import { cancelJob, pollJobs, progressCell } from "./jobs.js";
import { comparePanel } from "./compare.js";
import {
  elapsed, fmtDate, fmtNum, fmtSeconds, h, jobErrorBox, message, parseCsv, replace, shortId, statusBadge, TERMINAL,
} from "./ui.js";

const sameJSON = (a, b) => JSON.stringify(a) === JSON.stringify(b);
const methodOf = (job) => (job.spec.tracking || {}).method || "pfp";
const methodName = (m) => (m === "klt" ? "KLT baseline" : "PFP");

/** The latest job on the same video with the same points but the other tracker. */
function twinOf(job, jobs) {
  const other = methodOf(job) === "klt" ? "pfp" : "klt";
  const same = (j) => j.id !== job.id && j.video_id === job.video_id && methodOf(j) === other
    && j.spec.frame === job.spec.frame && sameJSON(j.spec.bridge_points, job.spec.bridge_points)
    && sameJSON(j.spec.reference_points, job.spec.reference_points);
  const candidates = jobs.filter(same).sort((a, b) => (a.created_at < b.created_at ? 1 : -1));
  return candidates.find((j) => j.status === "succeeded") || candidates.find((j) => !TERMINAL.has(j.status)) || null;
}

function table(headers, rows, attrs = {}) {
  return h("table.list.compact", attrs,
    h("thead", {}, h("tr", {}, headers.map((t) => h("th", {}, t)))),
    h("tbody", {}, rows.map((r) => h("tr", {}, r.map((c) => h("td", {}, c))))));
}

function summaryPanel(job, result) {
  const v = result.video || {};
  const points = (result.points || []).map((p) => [
    p.id, p.kind, p.label || "", `${fmtNum(100 * p.valid_fraction, 1)} %`, String(p.resets ?? "–"),
  ]);
  const timings = Object.entries(result.timings_s || {}).map(([k, s]) => [k, fmtSeconds(s)]);
  const facts = [
    ["Tracker", methodName(methodOf(job))],
    ["Scale", result.scale_mm_per_px ? `${fmtNum(result.scale_mm_per_px, 4)} mm per px at the bridge points` : "–"],
    ["Clip", `${v.width}×${v.height} px, ${v.frames} frames, ${fmtNum(v.fps, 2)} fps, ${fmtSeconds(v.duration_s)} (${v.codec})`],
    ["Points frame", String(job.spec.frame)],
    ["Started", fmtDate(job.started_at)],
    ["Finished", fmtDate(job.finished_at)],
  ];
  if (result.vehicle) {
    facts.push(["Vehicle", `${result.vehicle.mode}: located in ${result.vehicle.frames_located} frames, mean speed `
      + `${fmtNum(result.vehicle.mean_speed_mm_s, 1)} mm/s`]);
  }
  if (result.tfa) {
    const p = typeof result.tfa.params === "object" ? JSON.stringify(result.tfa.params) : result.tfa.params;
    facts.push(["Time-frequency", `${String(result.tfa.method).toUpperCase()} of ${result.tfa.signal} (${result.tfa.axis}), params ${p}`]);
  }
  return h("section.card", { "data-testid": "summary" },
    h("h2", {}, "Summary"),
    h("dl.meta", {}, facts.map(([k, val]) => [h("dt", {}, k), h("dd", {}, val)])),
    h("div.two", {},
      h("div", {}, h("h3", {}, "Points"), table(["id", "kind", "label", "valid", "resets"], points, { "data-testid": "summary-points" })),
      h("div", {}, h("h3", {}, "Timings"), table(["stage", "time"], timings, { "data-testid": "summary-timings" }))));
}

function downloads(job, result) {
  const files = [
    ["result.json", `/api/v1/jobs/${job.id}/result`, "summary (JSON)"],
    ["displacement.csv", `/api/v1/jobs/${job.id}/displacement.csv`, "displacement per frame, world mm"],
    ["tracks_px.csv", `/api/v1/jobs/${job.id}/tracks_px.csv`, "raw image tracks, px"],
  ];
  if (result.vehicle) files.push(["vehicle.csv", `/api/v1/jobs/${job.id}/vehicle.csv`, "vehicle position and speed"]);
  if (result.tfa) files.push(["spectrogram.npz", `/api/v1/jobs/${job.id}/spectrogram.npz`, "spectrogram (NumPy)"]);
  return h("section.card", { "data-testid": "downloads" },
    h("h2", {}, "Downloads"),
    h("ul.downloads", {}, files.map(([name, href, what]) => h("li", {},
      h("a", { href, download: `${shortId(job.id)}-${name}`, "data-file": name }, name), h("span.muted", {}, ` ${what}`)))));
}

export async function renderResult(ctx, jobId) {
  let job = await api.get(`/jobs/${jobId}`);
  const video = await api.get(`/videos/${job.video_id}`);
  const statusBox = h("div");
  const resultsBox = h("div");
  const stops = [];
  let shown = false;

  const drawStatus = () => {
    const active = !TERMINAL.has(job.status);
    replace(statusBox, h("section.card", {},
      h("div.row.spread", {},
        h("div.row", {}, h("h1", {}, `Job ${shortId(job.id)}`), statusBadge(job.status), h("span.muted", {}, methodName(methodOf(job)))),
        h("div.row", {},
          active ? h("button", {
            type: "button", "data-testid": "cancel-job",
            onclick: async () => { job = await cancelJob(job); drawStatus(); },
          }, "Cancel") : null,
          h("a.button", { href: `#/videos/${video.id}/setup?from=${job.id}`, "data-testid": "reuse-spec" }, "Reuse this spec"))),
      h("p.muted", {}, `On `, h("a", { href: `#/videos/${video.id}` }, video.filename || shortId(video.id)),
        ` · created ${fmtDate(job.created_at)}`, job.started_at ? ` · ran ${fmtSeconds(elapsed(job))}` : ""),
      active ? progressCell(job) : null,
      jobErrorBox(job)));
  };

  const onJob = (j) => {
    job = j;
    drawStatus();
    if (job.status === "succeeded" && !shown) {
      shown = true;
      showResults().catch((ex) => replace(resultsBox, message("error", `The results could not be shown: ${ex.message}`)));
    }
  };

  async function showResults() {
    const [result, dispText] = await Promise.all([
      api.get(`/jobs/${job.id}/result`),
      api.getText(`/jobs/${job.id}/displacement.csv`),
    ]);
    const disp = parseCsv(dispText);
    const ids = (result.points || []).filter((p) => p.kind === "bridge").map((p) => p.id);
    const labels = Object.fromEntries((result.points || []).map((p) => [p.id, p.label]));

    // displacement, and the other tracker beside it
    const component = h("select", { "data-testid": "component" },
      h("option", { value: "dy" }, "vertical: deflection dy, downward"),
      h("option", { value: "dx" }, "horizontal: dx along the span"));
    const mainChart = h("div.chart", { "data-testid": "chart-displacement" });
    const twinChart = h("div.chart", { "data-testid": "chart-displacement-baseline", hidden: true });
    const twinBox = h("div", { "data-testid": "comparison" });
    let twin = null;
    let twinDisp = null;

    const drawDisplacement = async () => {
      const c = component.value;
      const mine = charts.displacementTraces(disp, ids, labels, c);
      const theirs = twinDisp ? charts.displacementTraces(twinDisp, ids, labels, c, "solid") : null;
      const range = theirs ? charts.rangeOf([mine, theirs]) : null;
      const title = (m) => `${methodName(m)}${m === methodOf(job) ? " (this job)" : ` (job ${shortId(twin.id)})`}`;
      const resized = twinChart.hidden === Boolean(theirs); // the grid goes from one column to two or back
      twinChart.hidden = !theirs; // first: plotly sizes a chart to its container as it is now
      await charts.displacementChart(mainChart, mine, { title: title(methodOf(job)), component: c, yRange: range });
      if (theirs) await charts.displacementChart(twinChart, theirs, { title: title(methodOf(twin)), component: c, yRange: range });
      if (resized) charts.resize(mainChart);
    };
    component.addEventListener("change", drawDisplacement);

    const drawTwin = async () => {
      const jobs = await api.all(`/jobs?video_id=${encodeURIComponent(job.video_id)}`);
      twin = twinOf(job, jobs);
      const other = methodOf(job) === "klt" ? "pfp" : "klt";
      if (!twin) {
        replace(twinBox, h("div.row", {},
          h("span.muted", {}, `Compare with the ${methodName(other)} on the same points: `),
          h("button", {
            type: "button", "data-testid": "run-comparison",
            onclick: async (e) => {
              e.target.disabled = true;
              const spec = { ...job.spec, tracking: other === "klt" ? { method: "klt" } : { method: "pfp" } };
              try {
                await api.post("/jobs", { video_id: job.video_id, spec });
                await drawTwin();
              } catch (ex) {
                replace(twinBox, message("error", `The comparison could not start: ${ex.message}`));
              }
            },
          }, `Run the ${methodName(other)}`)));
        return;
      }
      if (twin.status !== "succeeded") {
        replace(twinBox, h("div.row", {}, h("span", {}, `${methodName(other)} `),
          h("a", { href: `#/jobs/${twin.id}` }, `job ${shortId(twin.id)}`), " ", statusBadge(twin.status), progressCell(twin)));
        const p = pollJobs([twin], (t) => {
          twin = t;
          if (TERMINAL.has(t.status)) { p.stop(); drawTwin(); } else {
            replace(twinBox, h("div.row", {}, h("span", {}, `${methodName(other)} `),
              h("a", { href: `#/jobs/${twin.id}` }, `job ${shortId(twin.id)}`), " ", statusBadge(twin.status), progressCell(twin)));
          }
        });
        stops.push(() => p.stop());
        return;
      }
      twinDisp = parseCsv(await api.getText(`/jobs/${twin.id}/displacement.csv`));
      replace(twinBox, h("p.muted", {}, `Beside it: the ${methodName(other)}, `,
        h("a", { href: `#/jobs/${twin.id}` }, `job ${shortId(twin.id)}`), ", on the same points and clip."));
      await drawDisplacement();
    };

    // vehicle
    const vehicleBox = h("section.card", {}, h("h2", {}, "Vehicle"));
    // spectrogram
    const tfaBox = h("section.card", {}, h("h2", {}, "Spectrogram"));
    // annotated video (GET /api/v1/jobs/{id}/annotated.mp4, shown when it answers 200)
    const annotatedBox = h("section.card", { "data-testid": "annotated" }, h("h2", {}, "Annotated video"),
      h("p.muted", {}, "Checking…"));

    replace(resultsBox,
      h("section.card", {},
        h("div.row.spread", {}, h("h2", {}, "Displacement of the bridge points"), h("label", {}, "Show ", component)),
        h("p.muted", {}, "World mm relative to the points frame, camera shake removed. Deflection is drawn downward "
          + "(world Y points down, so the axis is reversed). Gaps are frames where a point was not tracked."),
        h("div.charts-2", {}, mainChart, twinChart),
        twinBox),
      vehicleBox, tfaBox, comparePanel(job, ids), summaryPanel(job, result), annotatedBox, downloads(job, result));

    await drawDisplacement();
    drawTwin().catch((ex) => replace(twinBox, message("error", ex.message)));

    if (result.vehicle) {
      const veh = parseCsv(await api.getText(`/jobs/${job.id}/vehicle.csv`));
      const el = h("div.chart", { "data-testid": "chart-vehicle" });
      vehicleBox.append(h("p.muted", {}, "Vehicle centre along the span (midpoint of its wheels) and its speed; "
        + "gaps are frames where the wheels were not located."), el);
      await charts.vehicleChart(el, veh);
    } else {
      vehicleBox.append(h("p.muted", { "data-testid": "no-vehicle" },
        "Vehicle position: not computed for this job (its vehicle mode is “off”)."));
    }

    let sg = null;
    if (result.tfa) {
      try {
        sg = await api.get(`/jobs/${job.id}/spectrogram`);
      } catch (ex) {
        if (ex.status !== 404) throw ex;
      }
    }
    if (sg) {
      const el = h("div.chart.tall", { "data-testid": "chart-spectrogram" });
      tfaBox.append(h("p.muted", {}, "Power of the displacement over time and frequency; the white line is the measured "
        + "ridge, dashed lines the frequencies the vehicle–bridge model expects."), el);
      await charts.spectrogramChart(el, sg, result.tfa);
      const fMax = Math.max(...(sg.f_hz || []).filter((f) => f !== null));
      const above = (job.spec.vbi_model ? job.spec.vbi_model.bridge_freqs_hz : []).filter((f) => f > fMax);
      if (above.length) {
        tfaBox.append(h("p.muted", {}, `Expected bridge modes above the computed band (${fmtNum(fMax, 2)} Hz) are not drawn: `
          + `${above.map((f) => fmtNum(f, 2)).join(", ")} Hz.`));
      }
    } else {
      tfaBox.append(h("p.muted", { "data-testid": "no-spectrogram" },
        "Spectrogram: not computed for this job (no time-frequency analysis in its spec)."));
    }

    const ok = await api.answersOk(`/jobs/${job.id}/annotated.mp4`);
    replace(annotatedBox, h("h2", {}, "Annotated video"), ok
      ? h("video", {
        src: `/api/v1/jobs/${job.id}/annotated.mp4`, controls: true, preload: "metadata", "data-testid": "annotated-video",
        poster: video.raw_deleted_at ? undefined : `/api/v1/videos/${video.id}/frames/${job.spec.frame}.jpg`,
      })
      : h("p.muted", { "data-testid": "no-annotated" }, "No annotated video for this job."));
    resultsBox.dataset.ready = "1";
  }

  replace(ctx.main,
    h("p.crumbs", {}, h("a", { href: "#/jobs" }, "Jobs"), " / ", `job ${shortId(job.id)}`),
    statusBox, resultsBox);
  drawStatus();
  if (job.status === "succeeded") onJob(job);
  else {
    const p = pollJobs([job], onJob);
    stops.push(() => p.stop());
  }
  return () => {
    stops.forEach((s) => s());
    for (const el of ctx.main.querySelectorAll(".chart")) charts.purge(el);
  };
}
