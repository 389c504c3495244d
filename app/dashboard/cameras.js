// Cameras: calibrate a camera from an uploaded checkerboard clip (POST /api/v1/cameras, a job of kind
// "calibrate" polled like any other), the calibrations and their state, and the organisation's camera
// profiles (RMS reprojection error, views used, warnings), which can be deleted. A job's set-up picks a
// profile in its Lens group.

import * as api from "./api.js";
import { pollJobs, progressCell } from "./jobs.js";
import { fmtDate, fmtNum, h, message, replace, shortId, statusBadge, TERMINAL } from "./ui.js";

function field(label, input, help) {
  return h("div.field", {}, h("label", { for: input.id }, label), input, help ? h("small.muted", {}, help) : null);
}

function profileRow(p, onDelete) {
  const c = p.camera || {};
  return h("tr", { "data-camera-id": p.id },
    h("td", {}, h("strong", {}, p.name)),
    h("td", {}, p.model),
    h("td", {}, `fx ${fmtNum(c.fx, 1)}, fy ${fmtNum(c.fy, 1)}, cx ${fmtNum(c.cx, 1)}, cy ${fmtNum(c.cy, 1)}`,
      h("br"), h("small.muted", {}, `dist ${(c.dist || []).map((d) => fmtNum(d, 4)).join(", ")}`)),
    h("td", { "data-testid": "camera-rms" }, p.rms_px === null ? "–" : `${fmtNum(p.rms_px, 3)} px`),
    h("td", {}, String(p.views_used)),
    h("td", { "data-testid": "camera-warnings" }, p.warnings.length
      ? h("ul.warnings", {}, p.warnings.map((w) => h("li", {}, w)))
      : h("span.muted", {}, "none")),
    h("td", {}, fmtDate(p.created_at)),
    h("td", {}, h("button.small", { type: "button", "data-testid": "delete-camera", onclick: () => onDelete(p) }, "Delete")));
}

function calibrationRow(job, videos) {
  const v = videos.get(job.video_id);
  const s = job.spec || {};
  const rows = [h("tr", { "data-job-id": job.id, "data-status": job.status },
    h("td", {}, s.name || shortId(job.id)),
    h("td", {}, v ? v.filename || shortId(v.id) : shortId(job.video_id)),
    h("td", {}, `${(s.board || []).join("×")} corners, ${fmtNum(s.square_mm, 2)} mm, ${s.model}`),
    h("td", {}, statusBadge(job.status)),
    h("td", {}, TERMINAL.has(job.status) ? fmtDate(job.finished_at) : progressCell(job)))];
  if (job.status === "failed" && job.error) {
    rows.push(h("tr.error-row", { "data-error-for": job.id }, h("td", { colspan: 5 },
      h("div.error-box", { "data-testid": "calibration-error" },
        h("strong", {}, "The calibration failed."), h("p", {}, job.error.detail || job.error.title)))));
  }
  return rows;
}

export async function renderCameras(ctx) {
  const [profiles, videoList, calibrations] = await Promise.all([
    api.all("/cameras"), api.all("/videos"), api.all("/jobs?kind=calibrate"),
  ]);
  const videos = new Map(videoList.map((v) => [v.id, v]));
  const jobs = new Map(calibrations.map((j) => [j.id, j]));
  let list = profiles;
  const note = h("div");
  const profilesBox = h("div");
  const jobsBox = h("div");

  const drawProfiles = () => {
    replace(profilesBox, list.length
      ? h("table.list", { "data-testid": "camera-list" },
        h("thead", {}, h("tr", {}, ["Name", "Model", "Intrinsics (px)", "RMS error", "Views", "Warnings", "Created", ""]
          .map((t) => h("th", {}, t)))),
        h("tbody", {}, list.map((p) => profileRow(p, onDelete))))
      : h("p.muted", { "data-testid": "no-cameras" }, "No camera profiles yet."));
  };
  const drawJobs = () => {
    const all = [...jobs.values()].sort((a, b) => (a.created_at < b.created_at ? 1 : -1));
    replace(jobsBox, all.length
      ? h("table.list", { "data-testid": "calibration-list" },
        h("thead", {}, h("tr", {}, ["Profile", "Clip", "Board", "Status", ""].map((t) => h("th", {}, t)))),
        h("tbody", {}, all.map((j) => calibrationRow(j, videos))))
      : h("p.muted", {}, "No calibrations yet."));
  };
  const reloadProfiles = async () => {
    list = await api.all("/cameras");
    drawProfiles();
  };
  const onDelete = async (p) => {
    try {
      await api.del(`/cameras/${p.id}`);
      await reloadProfiles();
      replace(note, message("ok", `Deleted the profile “${p.name}”. Jobs that used it keep their copy of its lens.`));
    } catch (ex) {
      replace(note, message("error", `Could not delete: ${ex.message}`));
    }
  };
  const poller = pollJobs(calibrations, (j) => {
    jobs.set(j.id, j);
    drawJobs();
    if (j.status === "succeeded") reloadProfiles().catch(() => {});
  });

  // the form
  const usable = videoList.filter((v) => !v.raw_deleted_at);
  const video = h("select#cam-video", { name: "video_id", "data-field": "video_id", "data-testid": "camera-video" },
    usable.length ? usable.map((v) => h("option", { value: v.id }, `${v.filename || shortId(v.id)} · ${v.width}×${v.height}`))
      : h("option", { value: "" }, "(upload a checkerboard clip on the Videos page)"));
  const board = h("input#cam-board", { name: "board", value: "9x6", required: true, "data-field": "board", "data-testid": "camera-board" });
  const square = h("input#cam-square", {
    name: "square_mm", type: "number", step: "any", min: "0", value: "25", required: true, "data-field": "square_mm",
    "data-testid": "camera-square",
  });
  const fisheye = h("input#cam-fisheye", { name: "fisheye", type: "checkbox", "data-field": "fisheye", "data-testid": "camera-fisheye" });
  const name = h("input#cam-name", { name: "name", required: true, maxlength: "200", placeholder: "e.g. inspector's phone, 1× lens",
    "data-field": "name", "data-testid": "camera-name" });
  const errors = h("div");
  const button = h("button.primary", { type: "submit", "data-testid": "calibrate" }, "Calibrate");
  const form = h("form.card", {
    "data-testid": "camera-form",
    onsubmit: async (e) => {
      e.preventDefault();
      button.disabled = true;
      replace(errors);
      try {
        const job = await api.post("/cameras", {
          video_id: video.value, board: board.value.trim(), square_mm: Number(square.value), fisheye: fisheye.checked,
          name: name.value.trim(),
        });
        jobs.set(job.id, job);
        poller.add(job);
        drawJobs();
        replace(errors, message("ok", "Calibrating: the profile appears below once the job succeeds."));
      } catch (ex) {
        const lines = ex.errors && ex.errors.length ? ex.errors.map((er) => `${er.field}: ${er.message}`) : [ex.message];
        replace(errors, h("div.error-box", { "data-testid": "camera-form-error" }, lines.map((l) => h("div", {}, l))));
      } finally {
        button.disabled = false;
      }
    },
  },
  h("h2", {}, "Calibrate a camera"),
  h("p.muted", {}, "Film a flat checkerboard with the inspection camera (same lens and zoom), moving it over the whole "
    + "frame, near the edges and corners too, and tilting it; upload the clip on the Videos page, then choose it here."),
  h("div.form-grid", {},
    field("Checkerboard clip", video),
    field("Board (inner corners)", board, "COLSxROWS as OpenCV counts them: a board of 10×7 squares is 9x6."),
    field("Square size (mm)", square),
    h("div.field.check", {}, fisheye, h("label", { for: "cam-fisheye" }, "Fisheye lens (OpenCV's fisheye model)")),
    field("Profile name", name)),
  errors,
  button);

  drawProfiles();
  drawJobs();
  replace(ctx.main,
    h("section.card", {}, h("h1", {}, "Cameras"),
      h("p.muted", {}, "Camera profiles hold a lens's intrinsics and distortion. Pick one in a job's set-up (Lens) "
        + "to remove the lens distortion before the displacement is measured.")),
    form,
    h("section.card", {}, h("h2", {}, "Calibrations"), jobsBox),
    h("section.card", {}, h("h2", {}, "Camera profiles"), note, profilesBox));
  return () => poller.stop();
}
