// DOM helpers and formatting shared by the views. Text is always set as text, never parsed as HTML.

/** h("div.card", {attrs}, children...): an element; "tag.class1.class2#id". */
export function h(spec, attrs = {}, ...children) {
  const [tagAndClasses, id] = spec.split("#");
  const [tag, ...classes] = tagAndClasses.split(".");
  const el = tag === "svg" || SVG_TAGS.has(tag)
    ? document.createElementNS("http://www.w3.org/2000/svg", tag)
    : document.createElement(tag || "div");
  if (classes.length) el.setAttribute("class", classes.join(" "));
  if (id) el.id = id;
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k === "value" && "value" in el) el.value = v;
    else if (k === "checked" || k === "disabled" || k === "selected") el[k] = Boolean(v);
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  append(el, children);
  return el;
}

const SVG_TAGS = new Set(["circle", "rect", "line", "text", "g", "path", "title"]);

function append(el, children) {
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/** Replace the children of el. */
export function replace(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

export function fmtBytes(n) {
  if (n === null || n === undefined) return "–";
  const units = ["B", "kB", "MB", "GB", "TB"];
  let i = 0;
  let v = n;
  while (v >= 1000 && i < units.length - 1) { v /= 1000; i += 1; }
  return `${v.toFixed(i === 0 ? 0 : v < 10 ? 2 : 1)} ${units[i]}`;
}

export function fmtDate(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return d.toLocaleString(undefined, { dateStyle: "medium", timeStyle: "short" });
}

export function fmtSeconds(s) {
  if (s === null || s === undefined || Number.isNaN(s)) return "–";
  if (s < 1) return `${(s * 1000).toFixed(0)} ms`;
  if (s < 120) return `${s.toFixed(1)} s`;
  return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
}

export function fmtNum(x, digits = 3) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  return Number(x).toLocaleString(undefined, { maximumFractionDigits: digits });
}

export function shortId(id) {
  return id ? id.slice(0, 8) : "";
}

export function elapsed(job) {
  if (!job.started_at) return null;
  const end = job.finished_at ? new Date(job.finished_at) : new Date();
  return (end - new Date(job.started_at)) / 1000;
}

export const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);

export function statusBadge(status) {
  const words = {
    queued: "Queued", running: "Running", succeeded: "Succeeded", failed: "Failed", cancelled: "Cancelled",
  };
  return h(`span.badge.badge-${status}`, { "data-status": status }, words[status] || status);
}

/** A job's error (an RFC 9457 problem) in words a user understands: {headline, hint, detail}. */
export function explainJobError(problem) {
  if (!problem) return null;
  const kind = String(problem.type || "").split("/").pop();
  const detail = problem.detail || "";
  switch (kind) {
    case "invalid-input":
      return {
        headline: "The clip or the job's settings could not be analysed.",
        hint: "Check the points and settings named below, then start a new job with \"Reuse this spec\".",
        detail,
      };
    case "time-limit":
      return {
        headline: "The analysis took longer than the server allows and was stopped.",
        hint: "Try a shorter clip, a lower resolution, or fewer points.",
        detail,
      };
    case "worker-lost":
      return {
        headline: "The analysis stopped its worker several times (for example by running out of memory), "
          + "so it was not tried again.",
        hint: "Try a shorter or lower-resolution clip; if it keeps happening, tell your administrator.",
        detail,
      };
    case "internal-error":
      return {
        headline: "The server failed while analysing this clip. The error was logged.",
        hint: "Try again later; if it fails again, send the job id to your administrator.",
        detail,
      };
    default:
      return { headline: problem.title || "The job failed.", hint: "", detail };
  }
}

/** The error box of a failed job. */
export function jobErrorBox(job) {
  if (job.status === "cancelled") {
    return h("div.notice", { "data-testid": "job-error" }, "This job was cancelled before it finished.");
  }
  const e = explainJobError(job.error);
  if (!e) return null;
  return h(
    "div.error-box", { "data-testid": "job-error" },
    h("strong", {}, e.headline),
    e.hint ? h("p", {}, e.hint) : null,
    e.detail ? h("details", {}, h("summary", {}, "Technical details"), h("pre", {}, e.detail)) : null,
  );
}

/** A message box; kind "error" | "notice" | "ok". */
export function message(kind, text, attrs = {}) {
  return h(`div.${kind === "error" ? "error-box" : kind === "ok" ? "ok-box" : "notice"}`, attrs, text);
}

/** Parse CSV text (no quoted commas: the result files have none) into {columns, rows: {col: Array}}. */
export function parseCsv(text) {
  const lines = text.trim().split(/\r?\n/);
  const columns = lines[0].split(",");
  const cols = Object.fromEntries(columns.map((c) => [c, []]));
  for (let i = 1; i < lines.length; i += 1) {
    const cells = lines[i].split(",");
    columns.forEach((c, j) => {
      const v = cells[j];
      cols[c].push(v === undefined || v === "" ? null : Number(v));
    });
  }
  return { columns, cols, length: lines.length - 1 };
}
