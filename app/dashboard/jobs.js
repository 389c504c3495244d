// Jobs: the list with live status and progress (each unfinished job polled with ETag / If-None-Match),
// cancel, and a failed job's error in words.

import * as api from "./api.js";
import { elapsed, fmtDate, fmtSeconds, h, jobErrorBox, replace, shortId, statusBadge, TERMINAL } from "./ui.js";

const POLL_MS = 1000;

/** Poll the given jobs with If-None-Match until every one is finished; onChange(job) on every change.
 *  Returns stop(). */
export function pollJobs(jobs, onChange) {
  const etags = new Map();
  let stopped = false;
  let timer = null;
  const pending = new Map(jobs.filter((j) => !TERMINAL.has(j.status)).map((j) => [j.id, j]));
  const tick = async () => {
    for (const id of [...pending.keys()]) {
      if (stopped) return;
      try {
        const r = await api.request(`/jobs/${id}`, { etag: etags.get(id) });
        if (r.status === 304) continue;
        etags.set(id, r.etag);
        if (TERMINAL.has(r.body.status)) pending.delete(id);
        onChange(r.body);
      } catch (ex) {
        if (ex.status === 404) pending.delete(id);
      }
    }
    if (!stopped && pending.size) timer = setTimeout(tick, POLL_MS);
  };
  if (pending.size) timer = setTimeout(tick, 0);
  return {
    stop: () => { stopped = true; clearTimeout(timer); },
    add: (job) => {
      if (TERMINAL.has(job.status)) return;
      const idle = pending.size === 0;
      pending.set(job.id, job);
      if (idle && !stopped) timer = setTimeout(tick, 0);
    },
  };
}

export function progressCell(job) {
  if (job.status === "running" || job.status === "queued") {
    const pct = Math.round(100 * (job.progress || 0));
    return h("div.progress-cell", {},
      h("progress", { max: 1, value: job.progress || 0, "data-testid": "job-progress" }),
      h("span.muted", {}, job.status === "queued" ? "waiting for a worker" : `${job.stage || "running"} · ${pct} %`));
  }
  if (job.status === "succeeded") return h("span.muted", {}, `took ${fmtSeconds(elapsed(job))}`);
  return h("span.muted", {}, job.stage ? `stopped at ${job.stage}` : "");
}

export async function cancelJob(job) {
  return api.post(`/jobs/${job.id}/cancel`);
}

function jobRow(job, videos, onCancel) {
  const video = videos.get(job.video_id);
  const method = (job.spec.tracking || {}).method || "pfp";
  const row = h(
    "tr",
    { "data-job-id": job.id, "data-status": job.status },
    h("td", {}, h("a", { href: `#/jobs/${job.id}` }, `Job ${shortId(job.id)}`)),
    h("td", {}, video ? h("a", { href: `#/videos/${video.id}` }, video.filename || shortId(video.id)) : shortId(job.video_id)),
    h("td", {}, method === "klt" ? "KLT baseline" : "PFP"),
    h("td", {}, statusBadge(job.status)),
    h("td", {}, progressCell(job)),
    h("td", {}, fmtDate(job.created_at)),
    h("td", {}, TERMINAL.has(job.status) ? null
      : h("button.small", { type: "button", "data-testid": "cancel-job", onclick: () => onCancel(job) }, "Cancel")),
  );
  const rows = [row];
  if (job.status === "failed" || job.status === "cancelled") {
    rows.push(h("tr.error-row", { "data-error-for": job.id }, h("td", { colspan: 7 }, jobErrorBox(job))));
  }
  return rows;
}

export async function renderJobs(ctx) {
  const [jobs, videoList] = await Promise.all([api.all("/jobs?kind=analyze"), api.all("/videos")]);
  const videos = new Map(videoList.map((v) => [v.id, v]));
  const byId = new Map(jobs.map((j) => [j.id, j]));
  const tbody = h("tbody");
  const note = h("div");
  const draw = () => {
    replace(tbody, jobs.map((j) => jobRow(byId.get(j.id), videos, onCancel)));
  };
  const onCancel = async (job) => {
    try {
      const j = await cancelJob(job);
      byId.set(j.id, j);
      draw();
    } catch (ex) {
      replace(note, h("div.error-box", {}, `Could not cancel: ${ex.message}`));
    }
  };
  const poller = pollJobs(jobs, (j) => { byId.set(j.id, j); draw(); });
  draw();
  replace(
    ctx.main,
    h("section.card", {},
      h("h1", {}, `Jobs (${jobs.length})`),
      h("p.muted", {}, "Unfinished jobs update live. Open a job for its progress and results. "
        + "Calibrations are on the ", h("a", { href: "#/cameras" }, "Cameras"), " page."),
      note,
      jobs.length
        ? h("table.list", { "data-testid": "job-list" },
          h("thead", {}, h("tr", {}, ["Job", "Video", "Tracker", "Status", "Progress", "Created", ""].map((t) => h("th", {}, t)))),
          tbody)
        : h("p.muted", {}, "No jobs yet: open a video and set one up.")),
  );
  return () => poller.stop();
}
