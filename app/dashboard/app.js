// The dashboard's shell: sign-in state, the header, and the views chosen by the URL's fragment
// (#/videos, #/videos/<id>, #/videos/<id>/setup, #/jobs, #/jobs/<id>, #/cameras, #/signin).

import * as api from "./api.js";
import { h, message, replace } from "./ui.js";
import { renderVideos, renderVideo } from "./videos.js";
import { renderSetup } from "./setup.js";
import { renderJobs } from "./jobs.js";
import { renderResult } from "./result.js";
import { renderCameras } from "./cameras.js";

const main = document.getElementById("main");
let me = null; // GET /api/v1/session of the signed-in caller
let cleanup = null; // the current view's teardown (stops its polling)

/** Show the view of hash (also when it is the current one). */
function go(hash) {
  if (location.hash === hash) route();
  else location.hash = hash;
}

function parseRoute() {
  const [path, query = ""] = (location.hash.replace(/^#/, "") || "/videos").split("?");
  const parts = path.split("/").filter(Boolean);
  return { parts, query: new URLSearchParams(query) };
}

function showWho() {
  const signedIn = me !== null;
  document.getElementById("nav").hidden = !signedIn;
  document.getElementById("who").hidden = !signedIn;
  document.getElementById("org-name").textContent = signedIn ? `Organisation: ${me.org_name}` : "";
  const { parts } = parseRoute();
  for (const a of document.querySelectorAll("[data-nav]")) {
    a.classList.toggle("active", a.dataset.nav === parts[0]);
  }
}

function signInView() {
  const key = h("input#api-key", {
    type: "password", name: "api_key", autocomplete: "off", required: true, spellcheck: "false",
    placeholder: "vbi_…", "data-testid": "api-key",
  });
  const err = h("div");
  const button = h("button.primary", { type: "submit", "data-testid": "sign-in" }, "Sign in");
  const form = h(
    "form.card.signin", {
      onsubmit: async (e) => {
        e.preventDefault();
        button.disabled = true;
        replace(err);
        try {
          me = await api.post("/session", { api_key: key.value.trim() });
          key.value = "";
          showWho();
          go("#/videos");
        } catch (ex) {
          const text = ex.status === 401 ? "This API key is unknown or was revoked." : ex.message;
          replace(err, message("error", text, { "data-testid": "sign-in-error" }));
        } finally {
          button.disabled = false;
        }
      },
    },
    h("h1", {}, "Sign in"),
    h("p", {}, "Sign in with your organisation's API key (", h("code", {}, "vbi keys create --org NAME"),
      " prints one). The key is exchanged for a session cookie; it is not stored in this browser."),
    h("label", { for: "api-key" }, "API key"),
    key,
    err,
    button,
  );
  replace(main, form);
  key.focus();
}

async function signOut() {
  try {
    await api.del("/session");
  } catch {
    // the session may already be over: signed out all the same
  }
  me = null;
  showWho();
  go("#/signin");
}

function signedOut() {
  me = null;
  showWho();
  if (parseRoute().parts[0] !== "signin") location.hash = "#/signin";
}

async function route() {
  if (cleanup) {
    cleanup();
    cleanup = null;
  }
  const { parts, query } = parseRoute();
  if (me === null && api.hasSession()) {
    try {
      me = await api.get("/session");
    } catch {
      me = null;
    }
  }
  showWho();
  if (me === null || parts[0] === "signin") {
    if (me !== null) {
      location.hash = "#/videos";
      return;
    }
    signInView();
    return;
  }
  const ctx = { main, me, navigate: (hash) => { location.hash = hash; } };
  try {
    if (parts[0] === "videos" && parts.length === 1) cleanup = await renderVideos(ctx);
    else if (parts[0] === "videos" && parts[2] === "setup") cleanup = await renderSetup(ctx, parts[1], query);
    else if (parts[0] === "videos") cleanup = await renderVideo(ctx, parts[1]);
    else if (parts[0] === "jobs" && parts.length === 1) cleanup = await renderJobs(ctx);
    else if (parts[0] === "jobs") cleanup = await renderResult(ctx, parts[1]);
    else if (parts[0] === "cameras") cleanup = await renderCameras(ctx);
    else replace(main, message("error", "No such page."), h("p", {}, h("a", { href: "#/videos" }, "Back to the videos")));
  } catch (ex) {
    if (ex instanceof api.ApiError && ex.status === 401) return;
    const text = ex instanceof api.ApiError && ex.status === 404
      ? "Not found: it does not exist, or it belongs to another organisation."
      : `Something went wrong: ${ex.message}`;
    replace(main, message("error", text, { "data-testid": "page-error" }),
      h("p", {}, h("a", { href: "#/videos" }, "Back to the videos")));
  }
}

api.setSignedOutHandler(signedOut);
document.getElementById("sign-out").addEventListener("click", signOut);
window.addEventListener("hashchange", route);
route();
