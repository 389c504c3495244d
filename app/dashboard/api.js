// The public API of CONTRACT §4, from the browser: the session cookie (HttpOnly, sent by the browser)
// authenticates; every state-changing request repeats the session's CSRF token (the readable cookie
// vbi_csrf) in the header X-VBI-CSRF (app/sessions.py). The API key is sent once, to sign in, and kept
// nowhere.

const BASE = "/api/v1";
const CSRF_HEADER = "X-VBI-CSRF";

export class ApiError extends Error {
  constructor(status, problem) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
    this.title = problem.title || `HTTP ${status}`;
    this.errors = Array.isArray(problem.errors) ? problem.errors : [];
  }
}

let onSignedOut = () => {};

/** Called when the API answers 401 (the session is over). */
export function setSignedOutHandler(fn) {
  onSignedOut = fn;
}

function cookie(name) {
  const m = document.cookie.match(new RegExp(`(?:^|;\\s*)${name}=([^;]*)`));
  return m ? decodeURIComponent(m[1]) : "";
}

/** Whether this browser holds a session (the CSRF cookie comes and goes with it). */
export function hasSession() {
  return cookie("vbi_csrf") !== "";
}

function csrfToken() {
  return cookie("vbi_csrf") || "sign-in";
}

async function problemOf(r) {
  try {
    return await r.json();
  } catch {
    return { title: r.statusText || `HTTP ${r.status}`, status: r.status };
  }
}

/** One request; resolves to {status, etag, body} (body: parsed JSON, or null for 204/304). */
export async function request(path, { method = "GET", json, etag, headers = {} } = {}) {
  const h = { Accept: "application/json", ...headers };
  let body;
  if (method !== "GET" && method !== "HEAD") h[CSRF_HEADER] = csrfToken();
  if (json !== undefined) {
    h["Content-Type"] = "application/json";
    body = JSON.stringify(json);
  }
  if (etag) h["If-None-Match"] = etag;
  const r = await fetch(BASE + path, { method, headers: h, body, credentials: "same-origin", cache: "no-store" });
  if (r.status === 304) return { status: 304, etag, body: null };
  if (!r.ok) {
    const problem = await problemOf(r);
    if (r.status === 401 && path !== "/session") onSignedOut();
    throw new ApiError(r.status, problem);
  }
  const text = r.status === 204 ? "" : await r.text();
  return { status: r.status, etag: r.headers.get("ETag"), body: text ? JSON.parse(text) : null };
}

export async function get(path) {
  return (await request(path)).body;
}

export async function post(path, json) {
  return (await request(path, { method: "POST", json })).body;
}

export async function del(path) {
  return (await request(path, { method: "DELETE" })).body;
}

/** POST a multipart form (FormData: files and text fields); resolves to the parsed JSON body. */
export async function postForm(path, form) {
  const h = { Accept: "application/json", [CSRF_HEADER]: csrfToken() };
  const r = await fetch(BASE + path, { method: "POST", headers: h, body: form, credentials: "same-origin", cache: "no-store" });
  if (!r.ok) {
    const problem = await problemOf(r);
    if (r.status === 401) onSignedOut();
    throw new ApiError(r.status, problem);
  }
  return r.json();
}

/** The text of a result file (CSV). */
export async function getText(path) {
  const r = await fetch(BASE + path, { credentials: "same-origin", cache: "no-store" });
  if (!r.ok) throw new ApiError(r.status, await problemOf(r));
  return r.text();
}

/** Whether GET path answers 200 (reads the headers only; the body is not downloaded). */
export async function answersOk(path) {
  const ctrl = new AbortController();
  try {
    const r = await fetch(BASE + path, { credentials: "same-origin", cache: "no-store", signal: ctrl.signal });
    return r.ok;
  } catch {
    return false;
  } finally {
    ctrl.abort();
  }
}

/** Every item of a paginated list. */
export async function all(path, limit = 200) {
  const items = [];
  let offset = 0;
  const sep = path.includes("?") ? "&" : "?";
  for (;;) {
    const page = await get(`${path}${sep}limit=${limit}&offset=${offset}`);
    items.push(...page.items);
    if (page.next_offset === null || page.next_offset === undefined) return items;
    offset = page.next_offset;
  }
}

/** Upload a clip as a raw body, streamed by the server to storage. onProgress(sent, total).
 *  Returns {promise, abort}; an aborted upload rejects with an Error whose name is "AbortError". */
export function uploadVideo(file, onProgress) {
  const xhr = new XMLHttpRequest();
  const promise = new Promise((resolve, reject) => {
    xhr.open("POST", `${BASE}/videos`);
    xhr.setRequestHeader(CSRF_HEADER, csrfToken());
    xhr.setRequestHeader("Content-Type", file.type && file.type.startsWith("video/") ? file.type : "video/mp4");
    // a header holds Latin-1 only: other characters of the name become "_"
    xhr.setRequestHeader("X-Filename", file.name.replace(/[^\x20-\x7e]/g, "_"));
    xhr.setRequestHeader("Accept", "application/json");
    xhr.upload.addEventListener("progress", (e) => onProgress(e.loaded, e.lengthComputable ? e.total : file.size));
    xhr.addEventListener("load", () => {
      let body = {};
      try { body = JSON.parse(xhr.responseText || "{}"); } catch { body = { title: xhr.statusText }; }
      if (xhr.status === 201) resolve(body);
      else {
        if (xhr.status === 401) onSignedOut();
        reject(new ApiError(xhr.status, body));
      }
    });
    xhr.addEventListener("error", () => reject(new ApiError(0, { title: "Network error", detail: "the upload failed" })));
    xhr.addEventListener("abort", () => {
      const e = new Error("upload cancelled");
      e.name = "AbortError";
      reject(e);
    });
    xhr.send(file);
  });
  return { promise, abort: () => xhr.abort() };
}
