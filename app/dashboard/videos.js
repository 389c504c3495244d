// Videos: upload (progress, cancel), the list, one video's metadata and jobs, delete.

import * as api from "./api.js";
import { fmtBytes, fmtDate, fmtNum, fmtSeconds, h, message, replace, shortId, statusBadge } from "./ui.js";

function uploadPanel(onUploaded) {
  const input = h("input#upload-file", { type: "file", accept: "video/*", "data-testid": "upload-file" });
  const start = h("button.primary", { type: "button", disabled: true, "data-testid": "upload-start" }, "Upload");
  const cancel = h("button", { type: "button", hidden: true, "data-testid": "upload-cancel" }, "Cancel upload");
  const bar = h("progress", { max: 1, value: 0, hidden: true, "data-testid": "upload-progress" });
  const status = h("span.muted", { "data-testid": "upload-status" });
  const out = h("div");
  let current = null;

  input.addEventListener("change", () => {
    start.disabled = !input.files.length;
    replace(out);
    status.textContent = input.files.length ? `${input.files[0].name}, ${fmtBytes(input.files[0].size)}` : "";
  });
  start.addEventListener("click", async () => {
    const file = input.files[0];
    if (!file) return;
    start.disabled = true;
    input.disabled = true;
    cancel.hidden = false;
    bar.hidden = false;
    bar.value = 0;
    replace(out);
    current = api.uploadVideo(file, (sent, total) => {
      bar.value = total ? sent / total : 0;
      status.textContent = sent < total
        ? `${fmtBytes(sent)} of ${fmtBytes(total)} sent (${Math.floor((100 * sent) / total)} %)`
        : `${fmtBytes(total)} sent; checking the video…`;
    });
    try {
      const video = await current.promise;
      replace(out, message("ok", `Uploaded ${video.filename || "the clip"}: ${video.width}×${video.height}, `
        + `${fmtNum(video.fps, 2)} fps, ${fmtSeconds(video.duration_s)}.`, { "data-testid": "upload-done" }));
      status.textContent = "";
      input.value = "";
      onUploaded(video);
    } catch (ex) {
      const text = ex.name === "AbortError" ? "Upload cancelled: nothing was kept."
        : ex.status === 415 ? `This file is not a video that can be read: ${ex.message}`
          : ex.status === 413 ? `The file is too large: ${ex.message}` : `Upload failed: ${ex.message}`;
      replace(out, message(ex.name === "AbortError" ? "notice" : "error", text, { "data-testid": "upload-error" }));
      status.textContent = "";
    } finally {
      current = null;
      cancel.hidden = true;
      bar.hidden = true;
      input.disabled = false;
      start.disabled = !input.files.length;
    }
  });
  cancel.addEventListener("click", () => current && current.abort());

  return h(
    "section.card",
    {},
    h("h2", {}, "Upload a clip"),
    h("p.muted", {}, "A video of the bridge while a vehicle crosses (MP4, MOV…). People and faces are blurred "
      + "in every frame the dashboard shows."),
    h("div.row", {}, h("label.file", {}, input), start, cancel),
    h("div.row", {}, bar, status),
    out,
  );
}

function videoTable(videos) {
  if (!videos.length) return h("p.muted", { "data-testid": "no-videos" }, "No videos yet: upload one above.");
  return h(
    "table.list",
    { "data-testid": "video-list" },
    h("thead", {}, h("tr", {}, ["Video", "Size", "Frame", "Rate", "Length", "Uploaded", ""].map((t) => h("th", {}, t)))),
    h(
      "tbody",
      {},
      videos.map((v) => h(
        "tr",
        { "data-video-id": v.id },
        h("td", {}, h("a", { href: `#/videos/${v.id}` }, v.filename || shortId(v.id))),
        h("td", {}, fmtBytes(v.size_bytes)),
        h("td", {}, `${v.width}×${v.height}`),
        h("td", {}, `${fmtNum(v.fps, 2)} fps`),
        h("td", {}, fmtSeconds(v.duration_s)),
        h("td", {}, fmtDate(v.created_at)),
        h("td", {}, h("a.button", { href: `#/videos/${v.id}/setup` }, "Set up a job")),
      )),
    ),
  );
}

export async function renderVideos(ctx) {
  const listBox = h("section.card", {}, h("h2", {}, "Videos"), h("p.muted", {}, "Loading…"));
  const refresh = async () => {
    const videos = await api.all("/videos");
    replace(listBox, h("h2", {}, `Videos (${videos.length})`), videoTable(videos));
  };
  replace(ctx.main, uploadPanel(() => refresh()), listBox);
  await refresh();
  return null;
}

function metaList(v) {
  const rows = [
    ["File name", v.filename || "–"],
    ["Size", fmtBytes(v.size_bytes)],
    ["Frame size", `${v.width} × ${v.height} px`],
    ["Frame rate", `${fmtNum(v.fps, 3)} fps (median)`],
    ["Frames", String(v.frames)],
    ["Duration", fmtSeconds(v.duration_s)],
    ["Codec", v.codec],
    ["Rotation", `${v.rotation}°`],
    ["Uploaded", fmtDate(v.created_at)],
    ["SHA-256", v.sha256],
  ];
  if (v.raw_deleted_at) {
    rows.push(["Raw clip deleted", `${fmtDate(v.raw_deleted_at)} (retention policy; results are kept)`]);
  } else if (v.raw_delete_after) {
    rows.push(["Raw clip deleted after", `${fmtDate(v.raw_delete_after)} (retention policy; results are kept)`]);
  }
  return h("dl.meta", { "data-testid": "video-meta" }, rows.map(([k, val]) => [h("dt", {}, k), h("dd", {}, val)]));
}

export async function renderVideo(ctx, videoId) {
  const v = await api.get(`/videos/${videoId}`);
  const jobs = await api.all(`/jobs?video_id=${encodeURIComponent(videoId)}`);
  const out = h("div");
  const del = h("button.danger", { type: "button", "data-testid": "delete-video" }, "Delete video");
  const confirmBox = h("div.confirm", { hidden: true },
    h("span", {}, `Delete this video, its ${jobs.length} job(s) and all their results? This cannot be undone.`),
    h("button.danger", {
      type: "button",
      "data-testid": "confirm-delete",
      onclick: async () => {
        try {
          await api.del(`/videos/${videoId}`);
          ctx.navigate("#/videos");
        } catch (ex) {
          replace(out, message("error", `Could not delete: ${ex.message}`));
        }
      },
    }, "Yes, delete"),
    h("button", { type: "button", onclick: () => { confirmBox.hidden = true; } }, "Keep it"));
  del.addEventListener("click", () => { confirmBox.hidden = false; });

  const preview = v.raw_deleted_at
    ? message("notice", "The raw clip was deleted by the retention policy; its results are kept.")
    : h("img.preview", { src: `/api/v1/videos/${v.id}/frames/0.jpg`, alt: "First frame (people and faces blurred)" });
  replace(
    ctx.main,
    h("p.crumbs", {}, h("a", { href: "#/videos" }, "Videos"), " / ", v.filename || shortId(v.id)),
    h("section.card", {},
      h("div.row.spread", {}, h("h1", {}, v.filename || `Video ${shortId(v.id)}`),
        h("div.row", {},
          v.raw_deleted_at ? null : h("a.button.primary", { href: `#/videos/${v.id}/setup`, "data-testid": "setup-job" }, "Set up a job"),
          del)),
      confirmBox,
      out,
      h("div.two", {}, metaList(v), preview)),
    h("section.card", {}, h("h2", {}, `Jobs on this video (${jobs.length})`),
      jobs.length
        ? h("table.list", {}, h("tbody", {}, jobs.map((j) => h("tr", {},
          h("td", {}, h("a", { href: `#/jobs/${j.id}` }, `Job ${shortId(j.id)}`)),
          h("td", {}, statusBadge(j.status)),
          h("td", {}, (j.spec.tracking || {}).method || ""),
          h("td", {}, fmtDate(j.created_at))))))
        : h("p.muted", {}, "No jobs yet.")),
  );
  return null;
}
