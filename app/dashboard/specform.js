// The job spec's settings (CONTRACT §2) other than the points and wheel boxes, as a form whose inputs
// show the defaults. Each input carries data-field = its path in the spec, so that the API's
// validation errors ({field: "spec.tracking.window_px", message}) can be shown next to it.

import { h } from "./ui.js";

const num = (v) => (v === "" || v === null || v === undefined ? undefined : Number(v));
const list = (v) => String(v || "").split(",").map((s) => s.trim()).filter((s) => s !== "");
const numList = (v) => list(v).map(Number);

/** The fields: path, label, kind (number | int | text | select | check), default, help, when. */
function fields(video) {
  const nyquist = video.fps / 2;
  const fMax = 30 < nyquist ? 30 : Math.max(1, Math.floor((nyquist - 0.5) * 10) / 10);
  const pinhole = (v) => v["camera.model"] === "pinhole";
  const cam = (v) => v["camera.model"] !== "" && v["camera.model"] !== "profile";
  const profile = (v) => v["camera.model"] === "profile";
  const detect = (v) => v["vehicle.mode"] === "detect";
  const tfa = (v) => v["tfa.enabled"];
  const custom = (v) => v["tfa.enabled"] && v["tfa.params"] === "custom";
  const vbi = (v) => v["vbi_model.enabled"];
  return [
    { group: "tracking", title: "Tracking", open: true,
      summary: (v) => `${v["tracking.method"].toUpperCase()}, ${v["tracking.window_px"]} px window` },
    { path: "tracking.method", label: "Tracker", kind: "select", def: "pfp",
      options: [["pfp", "PFP: the tracker of seed 000 (failure checks, ROI reset)"], ["klt", "KLT: the conventional baseline"]] },
    { path: "tracking.window_px", label: "Window (px, odd)", kind: "int", def: 5,
      help: "Full side of the square window: 5 for PFP, 21 for KLT." },
    { path: "tracking.min_error_score", label: "Minimum error score", kind: "number", def: 0.98, step: 0.01,
      help: "PFP: a match scoring below this (0 to 1) is a failure." },
    { path: "tracking.max_fb_error_px", label: "Max. forward-backward error (px)", kind: "number", def: 1.0, step: 0.1 },
    { path: "tracking.predict", label: "Prediction", kind: "select", def: "background",
      options: [["background", "background: the motion of all points"], ["velocity", "velocity: each point's own"]] },
    { path: "tracking.refine", label: "Refinement", kind: "select", def: "anchor",
      options: [["anchor", "anchor: against the first frame (no drift)"], ["none", "none: frame to frame"]] },

    { group: "camera", title: "Lens",
      summary: (v) => (profile(v) ? "camera profile" : v["camera.model"] || "none: no lens correction") },
    { path: "camera.model", label: "Lens model", kind: "select", def: "",
      options: [["", "none: no lens correction"], ["profile", "a camera profile (see Cameras)"],
        ["pinhole", "pinhole (k1, k2, p1, p2, k3)"], ["fisheye", "fisheye (k1…k4)"]] },
    { path: "camera.profile", label: "Camera profile", kind: "select", def: "", options: [], when: profile,
      help: "Calibrated from a checkerboard clip; the job keeps a copy of its lens." },
    { path: "camera.fx", label: "fx (px)", kind: "number", def: "", when: cam },
    { path: "camera.fy", label: "fy (px)", kind: "number", def: "", when: cam },
    { path: "camera.cx", label: "cx (px)", kind: "number", def: (video.width - 1) / 2, when: cam },
    { path: "camera.cy", label: "cy (px)", kind: "number", def: (video.height - 1) / 2, when: cam },
    { path: "camera.skew", label: "Skew (px)", kind: "number", def: 0, when: pinhole },
    { path: "camera.dist", label: "Distortion coefficients", kind: "text", def: "0, 0, 0, 0, 0", when: cam,
      help: "Comma-separated: 5 for pinhole, 4 for fisheye." },

    { group: "vehicle", title: "Vehicle", summary: (v) => v["vehicle.mode"] },
    { path: "vehicle.mode", label: "Vehicle", kind: "select", def: "off",
      options: [["off", "off: no vehicle position"], ["detect", "detect: find the wheels with the detector"],
        ["track", "track: follow the wheel boxes drawn on the frame"]] },
    { path: "vehicle.model", label: "Detector model", kind: "text", def: "default", when: detect },
    { path: "vehicle.classes", label: "Wheel classes", kind: "text", def: "wheel", when: detect, help: "Comma-separated." },
    { path: "vehicle.min_confidence", label: "Minimum confidence", kind: "number", def: 0.4, step: 0.05, when: detect },
    { path: "vehicle.every_k_frames", label: "Detect every k-th frame", kind: "int", def: 1, when: detect },

    { group: "tfa", title: "Time-frequency analysis",
      summary: (v) => (v["tfa.enabled"] ? `${v["tfa.method"].toUpperCase()} of ${v["tfa.signal"]}` : "off") },
    { path: "tfa.enabled", label: "Compute the spectrogram", kind: "check", def: false },
    { path: "tfa.signal", label: "Signal (bridge point)", kind: "select", def: "", options: [], when: tfa },
    { path: "tfa.axis", label: "Axis", kind: "select", def: "y", options: [["y", "y: vertical"], ["x", "x: along the span"]], when: tfa },
    { path: "tfa.method", label: "Transform", kind: "select", def: "rmst",
      options: [["rmst", "RMST"], ["mst", "MST"], ["st", "S-transform"]], when: tfa },
    { path: "tfa.f_min_hz", label: "Band from (Hz)", kind: "number", def: 0.5, step: 0.1, when: tfa },
    { path: "tfa.f_max_hz", label: "Band to (Hz)", kind: "number", def: fMax, step: 0.1, when: tfa,
      help: `Below half the frame rate: ${nyquist.toFixed(2)} Hz for this clip (default 30).` },
    { path: "tfa.params", label: "Window parameters", kind: "select", def: "auto",
      options: [["auto", "auto: optimised"], ["custom", "by hand: α, β, γ"]], when: tfa },
    { path: "tfa.params.alpha", label: "α (> 0)", kind: "number", def: 1, when: custom },
    { path: "tfa.params.beta", label: "β (≥ 0)", kind: "number", def: 0, when: custom },
    { path: "tfa.params.gamma", label: "γ (≥ 0)", kind: "number", def: 0, when: custom },

    { group: "vbi_model", title: "Expected frequencies (vehicle–bridge model)",
      summary: (v) => (v["vbi_model.enabled"] ? `${v["vbi_model.bridge_freqs_hz"] || "?"} Hz` : "off") },
    { path: "vbi_model.enabled", label: "Draw the expected frequencies", kind: "check", def: false },
    { path: "vbi_model.span_mm", label: "Span (mm)", kind: "number", def: "", when: vbi },
    { path: "vbi_model.span_start_mm", label: "Span starts at X (mm)", kind: "number", def: 0, when: vbi },
    { path: "vbi_model.bridge_freqs_hz", label: "Bridge frequencies (Hz)", kind: "text", def: "", when: vbi,
      help: "Comma-separated, one per mode, e.g. 4.7, 19.1." },
    { path: "vbi_model.vehicle_freq_hz", label: "Vehicle frequency (Hz)", kind: "number", def: "", when: vbi },
    { path: "vbi_model.mass_ratio", label: "Mass ratio (vehicle / span)", kind: "number", def: "", step: 0.01, when: vbi },
    { path: "vbi_model.speed_mm_s", label: "Speed (mm/s, optional)", kind: "number", def: "", when: vbi,
      help: "Used where no vehicle position is measured." },
    { path: "vbi_model.entry_s", label: "Enters the span at (s)", kind: "number", def: 0, step: 0.1, when: vbi },
  ];
}

function input(f) {
  const attrs = { name: f.path, "data-field": f.path, id: `f-${f.path.replace(/\./g, "-")}` };
  if (f.kind === "select") {
    return h("select", attrs, f.options.map(([v, t]) => h("option", { value: v }, t)));
  }
  if (f.kind === "check") return h("input", { ...attrs, type: "checkbox" });
  const type = f.kind === "text" ? "text" : "number";
  const step = f.kind === "int" ? 1 : f.step || "any";
  return h("input", { ...attrs, type, step: type === "number" ? step : undefined });
}

/** The form: {el, read(), fill(spec), setBridgeIds(ids), onChange(fn)}. */
export function specForm(video) {
  const defs = fields(video);
  const inputs = new Map();
  const rows = new Map();
  const groups = [];
  const summaries = [];
  let group = null;
  let listeners = [];
  let windowEdited = false;
  for (const f of defs) {
    if (f.group) {
      const note = h("span.muted.group-summary");
      summaries.push([note, f.summary]);
      group = h("details.group", { "data-field": f.group, open: f.open },
        h("summary", {}, h("span.group-title", {}, f.title), note));
      groups.push(group);
      continue;
    }
    const el = input(f);
    inputs.set(f.path, el);
    const id = el.id;
    const row = f.kind === "check"
      ? h("div.field.check", {}, el, h("label", { for: id }, f.label))
      : h("div.field", {}, h("label", { for: id }, f.label), el, f.help ? h("small.muted", {}, f.help) : null);
    rows.set(f.path, row);
    group.append(row);
  }

  const value = (path) => {
    const el = inputs.get(path);
    return el.type === "checkbox" ? el.checked : el.value;
  };
  const values = () => Object.fromEntries([...inputs.keys()].map((p) => [p, value(p)]));
  const refresh = () => {
    const v = values();
    for (const f of defs) if (f.path && f.when) rows.get(f.path).hidden = !f.when(v);
    for (const [note, fn] of summaries) note.textContent = fn(v);
  };
  const set = (path, v) => {
    const el = inputs.get(path);
    if (el.type === "checkbox") el.checked = Boolean(v);
    else el.value = v === undefined || v === null ? "" : Array.isArray(v) ? v.join(", ") : String(v);
  };

  const el = h("div.spec-form", {}, groups);
  el.addEventListener("input", (e) => {
    if (e.target === inputs.get("tracking.window_px")) windowEdited = true;
    refresh();
    listeners.forEach((fn) => fn());
  });
  el.addEventListener("change", (e) => {
    if (e.target === inputs.get("tracking.method") && !windowEdited) {
      set("tracking.window_px", value("tracking.method") === "klt" ? 21 : 5);
    }
    refresh();
    listeners.forEach((fn) => fn());
  });

  function read() {
    const v = values();
    const out = {};
    out.tracking = {
      method: v["tracking.method"],
      window_px: num(v["tracking.window_px"]),
      min_error_score: num(v["tracking.min_error_score"]),
      max_fb_error_px: num(v["tracking.max_fb_error_px"]),
      predict: v["tracking.predict"],
      refine: v["tracking.refine"],
    };
    const model = v["camera.model"];
    out.camera = model === "" ? null : model === "profile" ? { profile: v["camera.profile"] } : {
      model,
      fx: num(v["camera.fx"]),
      fy: num(v["camera.fy"]),
      cx: num(v["camera.cx"]),
      cy: num(v["camera.cy"]),
      ...(model === "pinhole" ? { skew: num(v["camera.skew"]) } : {}),
      dist: numList(v["camera.dist"]),
    };
    const mode = v["vehicle.mode"];
    out.vehicle = mode === "detect" ? {
      mode,
      model: v["vehicle.model"],
      classes: list(v["vehicle.classes"]),
      min_confidence: num(v["vehicle.min_confidence"]),
      every_k_frames: num(v["vehicle.every_k_frames"]),
    } : { mode };
    out.tfa = !v["tfa.enabled"] ? null : {
      signal: v["tfa.signal"],
      axis: v["tfa.axis"],
      method: v["tfa.method"],
      f_min_hz: num(v["tfa.f_min_hz"]),
      f_max_hz: num(v["tfa.f_max_hz"]),
      params: v["tfa.params"] === "auto" ? "auto" : {
        alpha: num(v["tfa.params.alpha"]), beta: num(v["tfa.params.beta"]), gamma: num(v["tfa.params.gamma"]),
      },
    };
    out.vbi_model = !v["vbi_model.enabled"] ? null : {
      span_mm: num(v["vbi_model.span_mm"]),
      span_start_mm: num(v["vbi_model.span_start_mm"]),
      bridge_freqs_hz: numList(v["vbi_model.bridge_freqs_hz"]),
      vehicle_freq_hz: num(v["vbi_model.vehicle_freq_hz"]),
      mass_ratio: num(v["vbi_model.mass_ratio"]),
      speed_mm_s: num(v["vbi_model.speed_mm_s"]),
      entry_s: num(v["vbi_model.entry_s"]),
    };
    return out;
  }

  function fill(spec) {
    for (const f of defs) if (f.path) set(f.path, f.def);
    const t = spec.tracking || {};
    for (const k of ["method", "window_px", "min_error_score", "max_fb_error_px", "predict", "refine"]) {
      if (t[k] !== undefined) set(`tracking.${k}`, t[k]);
    }
    if (t.method === "klt" && t.window_px === undefined) set("tracking.window_px", 21);
    windowEdited = t.window_px !== undefined;
    const c = spec.camera;
    if (c && c.profile !== undefined) {
      set("camera.model", "profile");
      pendingProfile = c.profile;
      setProfiles(profiles);
    } else if (c) {
      set("camera.model", c.model || "pinhole");
      for (const k of ["fx", "fy", "cx", "cy", "skew", "dist"]) if (c[k] !== undefined) set(`camera.${k}`, c[k]);
    }
    const veh = spec.vehicle || { mode: "off" };
    set("vehicle.mode", veh.mode || "off");
    for (const k of ["model", "classes", "min_confidence", "every_k_frames"]) {
      if (veh[k] !== undefined) set(`vehicle.${k}`, veh[k]);
    }
    const tf = spec.tfa;
    if (tf) {
      set("tfa.enabled", true);
      for (const k of ["axis", "method", "f_min_hz", "f_max_hz"]) if (tf[k] !== undefined) set(`tfa.${k}`, tf[k]);
      pendingSignal = tf.signal || "";
      if (tf.params && typeof tf.params === "object") {
        set("tfa.params", "custom");
        for (const k of ["alpha", "beta", "gamma"]) if (tf.params[k] !== undefined) set(`tfa.params.${k}`, tf.params[k]);
      }
    }
    const m = spec.vbi_model;
    if (m) {
      set("vbi_model.enabled", true);
      for (const k of ["span_mm", "span_start_mm", "bridge_freqs_hz", "vehicle_freq_hz", "mass_ratio", "speed_mm_s", "entry_s"]) {
        if (m[k] !== undefined) set(`vbi_model.${k}`, m[k]);
      }
    }
    refresh();
  }

  let pendingProfile = "";
  let profiles = [];
  /** The organisation's camera profiles (GET /api/v1/cameras) for the profile picker. */
  function setProfiles(list) {
    profiles = list;
    const sel = inputs.get("camera.profile");
    const current = pendingProfile || sel.value;
    const label = (p) => `${p.name} · ${p.model} · RMS ${p.rms_px === null ? "–" : p.rms_px.toFixed(2)} px`;
    sel.replaceChildren(...(list.length ? list.map((p) => h("option", { value: p.id }, label(p)))
      : [h("option", { value: "" }, "(no camera profiles yet)")]));
    if (list.some((p) => p.id === current)) {
      sel.value = current;
      pendingProfile = "";
    }
  }

  let pendingSignal = "";
  function setBridgeIds(ids) {
    const sel = inputs.get("tfa.signal");
    const current = pendingSignal || sel.value;
    sel.replaceChildren(...(ids.length ? ids : [""]).map((id) => h("option", { value: id }, id || "(place a bridge point)")));
    const want = ids.includes(current) ? current : ids.includes("p4") ? "p4" : ids[Math.floor(ids.length / 2)] || "";
    sel.value = want;
    if (ids.includes(current)) pendingSignal = "";
  }

  fill({});
  return {
    el,
    read,
    fill,
    setBridgeIds,
    setProfiles,
    setVehicleMode: (mode) => { set("vehicle.mode", mode); refresh(); },
    vehicleMode: () => value("vehicle.mode"),
    onChange: (fn) => { listeners.push(fn); },
    dispose: () => { listeners = []; },
  };
}
