// Setting up a job on a frame: the redacted frame with a frame slider and zoom; click to place bridge
// and reference points, drag to draw wheel boxes; the rest of the spec as a form; paste a spec as JSON
// or reuse an earlier job's; submit, with the API's validation errors shown next to their fields.
//
// Pixel convention (CONTRACT §2): (0, 0) is the centre of the top-left pixel, so a point at CSS offset u
// from the image's left edge, shown at `scale` CSS px per image px, is at x = u / scale − 0.5.

import * as api from "./api.js";
import { specForm } from "./specform.js";
import { fmtNum, h, message, replace, shortId } from "./ui.js";

const ZOOMS = [0.25, 0.5, 0.75, 1, 1.5, 2, 3, 4, 6, 8];
const r1 = (v) => Math.round(v * 10) / 10;
const numOrNull = (v) => (v === "" || v === null || v === undefined ? null : Number(v));

export async function renderSetup(ctx, videoId, query) {
  const video = await api.get(`/videos/${videoId}`);
  const W = video.width;
  const H = video.height;
  const st = {
    frame: 0,
    zoom: 1,
    fit: true,
    tool: "bridge",
    pointsFrame: null, // spec.frame: where the points were placed
    boxesFrame: null, // vehicle.frame: where the wheel boxes were drawn
    bridge: [],
    refs: [],
    wheels: [],
  };
  const form = specForm(video);

  // --- the frame ------------------------------------------------------------------------------------
  const img = h("img.frame", {
    alt: `Frame of ${video.filename || "the video"} (people and faces blurred)`, draggable: "false",
    "data-testid": "setup-frame",
  });
  const svg = h("svg.overlay", { viewBox: `-0.5 -0.5 ${W} ${H}`, preserveAspectRatio: "none", "data-testid": "overlay" });
  const stage = h("div.stage", {}, img, svg);
  const viewport = h("div.viewport", {}, stage);
  const slider = h("input", { type: "range", min: 0, max: video.frames - 1, step: 1, value: 0, "data-testid": "frame-slider" });
  const frameNum = h("input.narrow", { type: "number", min: 0, max: video.frames - 1, step: 1, value: 0, "data-testid": "frame-number" });
  const frameInfo = h("span.muted");
  const zoomLabel = h("span.zoom-label", { "data-testid": "zoom-label" });
  const hint = h("div.hint", { "data-testid": "setup-hint" });
  const loading = h("span.muted");

  const toolRadio = (value, label) => h("label.tool", {},
    h("input", { type: "radio", name: "tool", value, checked: st.tool === value, "data-testid": `tool-${value}`,
      onchange: () => { st.tool = value; showHint(); } }), label);

  function scale() {
    return stage.getBoundingClientRect().width / W || st.zoom;
  }
  function applyZoom() {
    if (st.fit) st.zoom = Math.max(0.05, Math.min(8, (viewport.clientWidth - 2) / W));
    stage.style.width = `${W * st.zoom}px`;
    stage.style.height = `${H * st.zoom}px`;
    zoomLabel.textContent = st.fit ? `fit (${Math.round(st.zoom * 100)} %)` : `${Math.round(st.zoom * 100)} %`;
    drawOverlay();
  }
  function zoomBy(dir) {
    const cur = st.zoom;
    const next = dir > 0 ? ZOOMS.find((z) => z > cur + 1e-6) : [...ZOOMS].reverse().find((z) => z < cur - 1e-6);
    if (next === undefined) return;
    // keep the centre of the view where it is
    const cx = (viewport.scrollLeft + viewport.clientWidth / 2) / cur;
    const cy = (viewport.scrollTop + viewport.clientHeight / 2) / cur;
    st.fit = false;
    st.zoom = next;
    applyZoom();
    viewport.scrollLeft = cx * next - viewport.clientWidth / 2;
    viewport.scrollTop = cy * next - viewport.clientHeight / 2;
  }
  function setFrame(k) {
    const kk = Math.max(0, Math.min(video.frames - 1, Math.round(Number(k) || 0)));
    st.frame = kk;
    slider.value = kk;
    frameNum.value = kk;
    frameInfo.textContent = `of ${video.frames - 1} · t ≈ ${fmtNum(kk / video.fps, 2)} s`;
    loading.textContent = "loading frame…";
    img.src = `/api/v1/videos/${video.id}/frames/${kk}.jpg`;
    drawOverlay();
    showHint();
  }
  img.addEventListener("load", () => { loading.textContent = ""; });
  img.addEventListener("error", () => { loading.textContent = "this frame could not be loaded"; });
  slider.addEventListener("input", () => setFrame(slider.value));
  frameNum.addEventListener("change", () => setFrame(frameNum.value));

  function showHint(text) {
    if (text) {
      replace(hint, message("notice", text));
      return;
    }
    const tips = {
      bridge: "Click on a marker of the bridge to place a bridge point.",
      reference: "Click on a fixed point (support, abutment) to place a reference point, then enter its world position in mm.",
      wheel: "Drag a box around each wheel of the vehicle (for the vehicle mode 'track').",
    };
    const onOther = (st.tool === "wheel" ? st.boxesFrame : st.pointsFrame);
    const where = onOther !== null && onOther !== st.frame
      ? ` They are on frame ${onOther}: go back to it to add or move them.` : "";
    replace(hint, h("span.muted", {}, tips[st.tool] + where, " Drag a marker to move it."));
  }

  // --- the overlay: markers drawn in image pixel coordinates ----------------------------------------
  function drawOverlay() {
    const s = st.zoom;
    const r = 6 / s;
    const font = 12 / s;
    const items = [];
    const pointsHere = st.pointsFrame === null || st.pointsFrame === st.frame;
    const boxesHere = st.boxesFrame === null || st.boxesFrame === st.frame;
    st.refs.forEach((p, i) => {
      items.push(h("g", { class: `marker ref${pointsHere ? "" : " faded"}`, "data-kind": "refs", "data-index": i },
        h("rect", { x: p.x - r, y: p.y - r, width: 2 * r, height: 2 * r }),
        h("line", { x1: p.x - r * 1.6, y1: p.y, x2: p.x + r * 1.6, y2: p.y }),
        h("line", { x1: p.x, y1: p.y - r * 1.6, x2: p.x, y2: p.y + r * 1.6 }),
        h("text", { x: p.x + r * 1.4, y: p.y + r * 2.6, "font-size": font },
          `${p.id} (${p.wx === "" ? "?" : p.wx}, ${p.wy === "" ? "?" : p.wy}) mm`)));
    });
    st.bridge.forEach((p, i) => {
      items.push(h("g", { class: `marker bridge${pointsHere ? "" : " faded"}`, "data-kind": "bridge", "data-index": i },
        h("circle", { cx: p.x, cy: p.y, r }),
        h("line", { x1: p.x, y1: p.y - r * 1.6, x2: p.x, y2: p.y + r * 1.6 }),
        h("text", { x: p.x + r * 0.6, y: p.y - r * 1.3, "font-size": font }, p.label || p.id),
        h("title", {}, `${p.id}${p.label ? ` (${p.label})` : ""}: ${p.x}, ${p.y} px`)));
    });
    st.wheels.forEach((w, i) => {
      items.push(h("g", { class: `marker wheel${boxesHere ? "" : " faded"}`, "data-kind": "wheels", "data-index": i },
        h("rect", { x: w.x, y: w.y, width: w.w, height: w.h }),
        h("text", { x: w.x, y: w.y - r * 0.6, "font-size": font }, w.id)));
    });
    if (drag && drag.kind === "newbox") {
      const b = boxOf(drag);
      items.push(h("rect.drawing", { x: b.x, y: b.y, width: b.w, height: b.h }));
    }
    replace(svg, items);
  }

  // --- pointer: click to place, drag to draw a box or move a marker ---------------------------------
  let drag = null;
  function imageXY(e) {
    const rect = img.getBoundingClientRect();
    const k = W / rect.width;
    return [r1((e.clientX - rect.left) * k - 0.5), r1((e.clientY - rect.top) * (H / rect.height) - 0.5)];
  }
  const inside = ([x, y]) => x >= 0 && y >= 0 && x <= W - 1 && y <= H - 1;
  function boxOf(d) {
    const x0 = Math.max(0, Math.min(d.x0, d.x1));
    const y0 = Math.max(0, Math.min(d.y0, d.y1));
    const x1 = Math.min(W - 1, Math.max(d.x0, d.x1));
    const y1 = Math.min(H - 1, Math.max(d.y0, d.y1));
    return { x: r1(x0), y: r1(y0), w: r1(x1 - x0), h: r1(y1 - y0) };
  }
  svg.addEventListener("pointerdown", (e) => {
    if (e.button !== 0) return;
    e.preventDefault();
    const [x, y] = imageXY(e);
    const g = e.target.closest("g.marker");
    if (g && !g.classList.contains("faded")) {
      drag = { kind: "move", list: g.dataset.kind, index: Number(g.dataset.index), x0: x, y0: y, moved: false };
    } else if (st.tool === "wheel") {
      drag = { kind: "newbox", x0: x, y0: y, x1: x, y1: y };
    } else {
      drag = { kind: "click", x0: x, y0: y };
    }
    svg.setPointerCapture(e.pointerId);
  });
  svg.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const [x, y] = imageXY(e);
    if (drag.kind === "newbox") {
      drag.x1 = x;
      drag.y1 = y;
      drawOverlay();
    } else if (drag.kind === "move") {
      const item = st[drag.list][drag.index];
      const dx = x - drag.x0;
      const dy = y - drag.y0;
      if (!drag.moved && Math.hypot(dx, dy) * st.zoom < 3) return;
      drag.moved = true;
      item.x = r1(Math.max(0, Math.min(W - 1, item.x + dx)));
      item.y = r1(Math.max(0, Math.min(H - 1, item.y + dy)));
      drag.x0 = x;
      drag.y0 = y;
      drawOverlay();
    }
  });
  svg.addEventListener("pointerup", (e) => {
    if (!drag) return;
    const d = drag;
    drag = null;
    const xy = imageXY(e);
    if (d.kind === "newbox") {
      d.x1 = xy[0];
      d.y1 = xy[1];
      const b = boxOf(d);
      if (b.w * st.zoom >= 4 && b.h * st.zoom >= 4) addWheel(b);
    } else if (d.kind === "move" && d.moved) {
      drawTables();
      changed();
    } else if (d.kind === "move" && st.tool !== "wheel" && inside(xy)) {
      addPoint(st.tool, xy); // a click on a marker without dragging it places a point there too
    } else if (d.kind === "click" && Math.hypot(xy[0] - d.x0, xy[1] - d.y0) * st.zoom < 4 && inside(xy)) {
      addPoint(st.tool, xy);
    }
    drawOverlay();
  });

  function nextId(prefix, taken) {
    for (let i = 1; ; i += 1) if (!taken.has(`${prefix}${i}`)) return `${prefix}${i}`;
  }
  function allIds() {
    return new Set([...st.bridge, ...st.refs].map((p) => p.id));
  }
  function addPoint(kind, [x, y]) {
    if (st.pointsFrame !== null && st.pointsFrame !== st.frame && (st.bridge.length || st.refs.length)) {
      showHint(`The points are on frame ${st.pointsFrame}: go back to it to add more, or clear them to start on this frame.`);
      return;
    }
    st.pointsFrame = st.frame;
    if (kind === "bridge") st.bridge.push({ id: nextId("p", allIds()), label: "", x, y });
    else st.refs.push({ id: nextId("s", allIds()), wx: "", wy: "", x, y });
    drawTables();
    changed();
    const list = kind === "bridge" ? "bridge_points" : "reference_points";
    const n = (kind === "bridge" ? st.bridge : st.refs).length - 1;
    const focus = tables.querySelector(`[data-field="${list}[${n}].${kind === "bridge" ? "label" : "world_mm"}"] input`);
    if (focus) focus.focus({ preventScroll: true });
  }
  function addWheel(b) {
    if (st.boxesFrame !== null && st.boxesFrame !== st.frame && st.wheels.length) {
      showHint(`The wheel boxes are on frame ${st.boxesFrame}: go back to it, or clear them.`);
      return;
    }
    st.boxesFrame = st.frame;
    const taken = new Set(st.wheels.map((w) => w.id));
    const id = !taken.has("rear") ? "rear" : !taken.has("front") ? "front" : nextId("w", taken);
    st.wheels.push({ id, ...b });
    if (form.vehicleMode() !== "track") form.setVehicleMode("track");
    drawTables();
    changed();
  }

  // --- the tables of points and boxes ---------------------------------------------------------------
  const tables = h("div.tables");
  function cellInput(obj, key, attrs = {}) {
    return h("input", {
      value: obj[key], ...attrs,
      oninput: (e) => {
        obj[key] = attrs.type === "number" ? (e.target.value === "" ? "" : Number(e.target.value)) : e.target.value;
        drawOverlay();
        changed();
      },
    });
  }
  const numAttrs = { type: "number", step: "any", class: "narrow" };
  function removeButton(list, i) {
    return h("button.small.icon", {
      type: "button", title: "Remove", "aria-label": "Remove",
      onclick: () => {
        st[list].splice(i, 1);
        if (!st.bridge.length && !st.refs.length) st.pointsFrame = null;
        if (!st.wheels.length) st.boxesFrame = null;
        drawTables();
        drawOverlay();
        changed();
      },
    }, "×");
  }
  function drawTables() {
    const bridgeRows = st.bridge.map((p, i) => h("tr", { "data-testid": "bridge-row" },
      h("td", { "data-field": `bridge_points[${i}].id` }, cellInput(p, "id", { class: "narrow", "aria-label": "id" })),
      h("td", { "data-field": `bridge_points[${i}].label` }, cellInput(p, "label", { placeholder: "e.g. 3/8 L", "aria-label": "label", "data-testid": "bridge-label" })),
      h("td", { "data-field": `bridge_points[${i}].pixel` }, cellInput(p, "x", numAttrs), cellInput(p, "y", numAttrs)),
      h("td", {}, removeButton("bridge", i))));
    const refRows = st.refs.map((p, i) => h("tr", { "data-testid": "ref-row" },
      h("td", { "data-field": `reference_points[${i}].id` }, cellInput(p, "id", { class: "narrow", "aria-label": "id" })),
      h("td", { "data-field": `reference_points[${i}].world_mm` },
        cellInput(p, "wx", { ...numAttrs, placeholder: "X", "aria-label": "world X mm", "data-testid": "ref-wx" }),
        cellInput(p, "wy", { ...numAttrs, placeholder: "Y", "aria-label": "world Y mm", "data-testid": "ref-wy" })),
      h("td", { "data-field": `reference_points[${i}].pixel` }, cellInput(p, "x", numAttrs), cellInput(p, "y", numAttrs)),
      h("td", {}, removeButton("refs", i))));
    const wheelRows = st.wheels.map((w, i) => h("tr", { "data-testid": "wheel-row" },
      h("td", { "data-field": `vehicle.wheels[${i}].id` }, cellInput(w, "id", { class: "narrow", "aria-label": "id" })),
      h("td", { "data-field": `vehicle.wheels[${i}].box_px` },
        cellInput(w, "x", numAttrs), cellInput(w, "y", numAttrs), cellInput(w, "w", numAttrs), cellInput(w, "h", numAttrs)),
      h("td", {}, removeButton("wheels", i))));
    const empty = (text, n) => h("tr", {}, h("td.muted", { colspan: n }, text));
    replace(
      tables,
      h("div", { "data-field": "bridge_points" },
        h("h3", {}, `Bridge points (${st.bridge.length})`, st.pointsFrame !== null ? h("small.muted", {}, ` on frame ${st.pointsFrame}`) : null),
        h("table.points", {}, h("thead", {}, h("tr", {}, h("th", {}, "id"), h("th", {}, "label"), h("th", {}, "pixel x, y"), h("th"))),
          h("tbody", {}, bridgeRows.length ? bridgeRows : empty("None yet: choose “Bridge point” and click on the frame.", 4)))),
      h("div", { "data-field": "reference_points" },
        h("h3", {}, `Reference points (${st.refs.length})`, h("small.muted", {}, " at least 2; 4 or more for a homography")),
        h("table.points", {}, h("thead", {}, h("tr", {}, h("th", {}, "id"), h("th", {}, "world X, Y (mm)"), h("th", {}, "pixel x, y"), h("th"))),
          h("tbody", {}, refRows.length ? refRows : empty("None yet: choose “Reference point” and click on a support.", 4)))),
      h("div", { "data-field": "vehicle.wheels" },
        h("h3", {}, `Wheel boxes (${st.wheels.length})`, st.boxesFrame !== null ? h("small.muted", {}, ` on frame ${st.boxesFrame}`) : null),
        h("table.points", {}, h("thead", {}, h("tr", {}, h("th", {}, "id"), h("th", {}, "box x, y, w, h (px)"), h("th"))),
          h("tbody", {}, wheelRows.length ? wheelRows : empty("For the vehicle mode “track”: choose “Wheel box” and drag around each wheel.", 3)))),
      h("div.row", {},
        h("button.small", { type: "button", onclick: () => { st.bridge = []; st.refs = []; st.pointsFrame = null; drawTables(); drawOverlay(); changed(); } }, "Clear points"),
        h("button.small", { type: "button", onclick: () => { st.wheels = []; st.boxesFrame = null; drawTables(); drawOverlay(); changed(); } }, "Clear wheel boxes")),
    );
    form.setBridgeIds(st.bridge.map((p) => p.id));
  }

  // --- the spec -------------------------------------------------------------------------------------
  function buildSpec() {
    const rest = form.read();
    const spec = {
      version: 1,
      frame: st.pointsFrame ?? st.frame,
      bridge_points: st.bridge.map((p) => ({ id: p.id, pixel: [numOrNull(p.x), numOrNull(p.y)], label: p.label })),
      reference_points: st.refs.map((p) => ({ id: p.id, pixel: [numOrNull(p.x), numOrNull(p.y)], world_mm: [numOrNull(p.wx), numOrNull(p.wy)] })),
      ...rest,
    };
    if (rest.vehicle.mode === "track") {
      spec.vehicle = {
        mode: "track",
        frame: st.boxesFrame ?? st.frame,
        wheels: st.wheels.map((w) => ({ id: w.id, box_px: [numOrNull(w.x), numOrNull(w.y), numOrNull(w.w), numOrNull(w.h)] })),
      };
    }
    return JSON.parse(JSON.stringify(spec)); // drops the fields left empty (undefined)
  }
  function loadSpec(spec) {
    const pts = (list) => (Array.isArray(list) ? list : []);
    st.pointsFrame = Number.isInteger(spec.frame) ? spec.frame : 0;
    st.bridge = pts(spec.bridge_points).map((p) => ({ id: p.id ?? "", label: p.label ?? "", x: (p.pixel || [])[0] ?? "", y: (p.pixel || [])[1] ?? "" }));
    st.refs = pts(spec.reference_points).map((p) => ({
      id: p.id ?? "", wx: (p.world_mm || [])[0] ?? "", wy: (p.world_mm || [])[1] ?? "", x: (p.pixel || [])[0] ?? "", y: (p.pixel || [])[1] ?? "",
    }));
    const veh = spec.vehicle || {};
    st.wheels = veh.mode === "track" ? pts(veh.wheels).map((w) => {
      const b = w.box_px || [];
      return { id: w.id ?? "", x: b[0] ?? "", y: b[1] ?? "", w: b[2] ?? "", h: b[3] ?? "" };
    }) : [];
    st.boxesFrame = veh.mode === "track" ? (Number.isInteger(veh.frame) ? veh.frame : 0) : null;
    form.fill(spec);
    drawTables();
    clearErrors();
    setFrame(st.pointsFrame < video.frames ? st.pointsFrame : 0);
    changed();
  }

  // --- errors next to their fields ------------------------------------------------------------------
  const generalErrors = h("div", { "data-testid": "spec-errors" });
  const root = h("div.setup");
  function clearErrors() {
    for (const el of root.querySelectorAll(".field-error")) el.remove();
    for (const el of root.querySelectorAll(".invalid")) el.classList.remove("invalid");
    replace(generalErrors);
  }
  function targetOf(path) {
    let p = path;
    while (p) {
      const el = root.querySelector(`[data-field="${CSS.escape(p)}"]`);
      if (el) return el;
      const cut = Math.max(p.lastIndexOf("."), p.lastIndexOf("["));
      p = cut > 0 ? p.slice(0, cut) : "";
    }
    return null;
  }
  /** The message for the element of `at`: "X: must be a number" for world_mm[0] shown at world_mm. */
  function errorText(field, at, msg) {
    if (field === at) return msg;
    const rest = field.slice(at.length);
    const m = rest.match(/^\[(\d)\]$/);
    const names = at.endsWith("world_mm") ? ["X", "Y"] : at.endsWith("box_px") ? ["x", "y", "w", "h"] : ["x", "y"];
    if (m && names[Number(m[1])]) return `${names[Number(m[1])]}: ${msg}`;
    return `${field}: ${msg}`;
  }
  function showErrors(errors, title) {
    clearErrors();
    const unplaced = [];
    for (const e of errors) {
      const field = String(e.field || "").replace(/^spec\.?/, "");
      const target = field ? targetOf(field) : null;
      if (!target) {
        unplaced.push(e);
        continue;
      }
      target.classList.add("invalid");
      const closed = target.closest("details");
      if (closed) closed.open = true;
      const note = h("div.field-error", { "data-error-field": field, "data-testid": "field-error" },
        errorText(field, target.dataset.field, e.message));
      if (target.tagName === "TD") target.append(note);
      else if (target.tagName === "INPUT" || target.tagName === "SELECT") target.insertAdjacentElement("afterend", note);
      else target.prepend(note);
    }
    replace(generalErrors, h("div.error-box", {},
      h("strong", {}, title || "The spec has errors"), ": see the messages next to the fields.",
      unplaced.length ? h("ul", {}, unplaced.map((e) => h("li", {}, e.field ? `${e.field}: ${e.message}` : e.message))) : null));
    const first = root.querySelector(".field-error");
    if (first) first.scrollIntoView({ block: "center", behavior: "smooth" });
  }

  // --- JSON and reuse -------------------------------------------------------------------------------
  const jsonBox = h("textarea.json", { rows: 14, spellcheck: "false", "data-testid": "spec-json" });
  const jsonNote = h("div");
  let jsonTouched = false;
  jsonBox.addEventListener("input", () => { jsonTouched = true; });
  const changed = () => {
    if (!jsonTouched) jsonBox.value = JSON.stringify(buildSpec(), null, 2);
  };
  form.onChange(changed);
  const jsonPanel = h("details.card.sub", { "data-testid": "json-panel" },
    h("summary", {}, "The spec as JSON: view, paste, edit"),
    h("p.muted", {}, "This follows the form. Paste or edit a spec here, then load it into the form."),
    jsonBox,
    h("div.row", {},
      h("button", {
        type: "button", "data-testid": "load-json",
        onclick: () => {
          try {
            const spec = JSON.parse(jsonBox.value);
            if (typeof spec !== "object" || spec === null || Array.isArray(spec)) throw new Error("the spec must be a JSON object");
            jsonTouched = false;
            loadSpec(spec);
            replace(jsonNote, message("ok", "Loaded into the form."));
          } catch (ex) {
            replace(jsonNote, message("error", `Not a valid spec: ${ex.message}`));
          }
        },
      }, "Load this JSON into the form"),
      h("button", { type: "button", onclick: () => { jsonTouched = false; changed(); replace(jsonNote); } }, "Show the form's spec")),
    jsonNote);

  const reuseSelect = h("select", { "data-testid": "reuse-select" }, h("option", { value: "" }, "Loading earlier jobs…"));
  const reuseNote = h("div");
  const reusePanel = h("div.card.sub", {},
    h("label", {}, "Reuse the spec of an earlier job"),
    h("div.row", {}, reuseSelect,
      h("button", {
        type: "button", "data-testid": "reuse-load",
        onclick: async () => {
          if (!reuseSelect.value) return;
          try {
            const job = await api.get(`/jobs/${reuseSelect.value}`);
            jsonTouched = false;
            loadSpec(job.spec);
            replace(reuseNote, message("ok", `Loaded the spec of job ${shortId(job.id)}.`));
          } catch (ex) {
            replace(reuseNote, message("error", ex.message));
          }
        },
      }, "Use its spec")),
    reuseNote);

  // --- submit ---------------------------------------------------------------------------------------
  const compare = h("input#compare-klt", { type: "checkbox", "data-testid": "compare-klt" });
  const submit = h("button.primary", { type: "button", "data-testid": "submit-job" }, "Start the analysis");
  submit.addEventListener("click", async () => {
    submit.disabled = true;
    clearErrors();
    let spec;
    try {
      spec = jsonTouched ? JSON.parse(jsonBox.value) : buildSpec();
    } catch (ex) {
      replace(generalErrors, message("error", `The JSON is not valid: ${ex.message}`));
      submit.disabled = false;
      return;
    }
    try {
      const job = await api.post("/jobs", { video_id: video.id, spec });
      if (compare.checked && (spec.tracking || {}).method !== "klt") {
        await api.post("/jobs", { video_id: video.id, spec: { ...spec, tracking: { method: "klt" } } });
      }
      ctx.navigate(`#/jobs/${job.id}`);
    } catch (ex) {
      if (ex.errors && ex.errors.length) showErrors(ex.errors, ex.title);
      else replace(generalErrors, message("error", ex.message));
    } finally {
      submit.disabled = false;
    }
  });

  // --- layout ---------------------------------------------------------------------------------------
  replace(
    root,
    h("section.card.frame-panel", {},
      h("div.row.tools", { role: "radiogroup", "aria-label": "What a click places" },
        toolRadio("bridge", "Bridge point"), toolRadio("reference", "Reference point"), toolRadio("wheel", "Wheel box")),
      hint,
      viewport,
      h("div.row.frame-controls", {},
        h("label", {}, "Frame"), slider, frameNum, frameInfo, loading),
      h("div.row", {},
        h("label", {}, "Zoom"),
        h("button.small", { type: "button", "data-testid": "zoom-out", onclick: () => zoomBy(-1) }, "−"),
        zoomLabel,
        h("button.small", { type: "button", "data-testid": "zoom-in", onclick: () => zoomBy(1) }, "+"),
        h("button.small", { type: "button", "data-testid": "zoom-fit", onclick: () => { st.fit = true; applyZoom(); } }, "Fit"),
        h("button.small", { type: "button", "data-testid": "zoom-100", onclick: () => { st.fit = false; st.zoom = 1; applyZoom(); } }, "100 %"))),
    h("section.card.spec-panel", {},
      h("h2", {}, "Points"),
      tables,
      h("h2", {}, "Settings"),
      h("p.muted", {}, "The defaults are filled in; change only what you need."),
      form.el,
      reusePanel,
      jsonPanel,
      h("div.submit-bar", {},
        generalErrors,
        h("div.row", {},
          h("label.check", { for: "compare-klt" }, compare, " Also run the KLT baseline, for comparison"),
          submit))),
  );
  replace(
    ctx.main,
    h("p.crumbs", {}, h("a", { href: "#/videos" }, "Videos"), " / ",
      h("a", { href: `#/videos/${video.id}` }, video.filename || shortId(video.id)), " / set up a job"),
    h("h1", {}, "Set up a job"),
    h("p.muted", {}, `${video.width}×${video.height} px, ${video.frames} frames at ${fmtNum(video.fps, 2)} fps. `
      + "People and faces are blurred in the frames shown here."),
    root,
  );

  const onResize = () => { if (st.fit) applyZoom(); };
  window.addEventListener("resize", onResize);
  drawTables();
  applyZoom();
  setFrame(0);
  changed();

  // the camera profiles for the Lens group's picker
  api.all("/cameras").then((profiles) => form.setProfiles(profiles)).catch(() => {});

  // earlier jobs, this video's first
  api.all("/jobs?kind=analyze").then((jobs) => {
    jobs.sort((a, b) => (b.video_id === video.id) - (a.video_id === video.id));
    replace(reuseSelect, h("option", { value: "" }, jobs.length ? "Choose a job…" : "No earlier jobs"),
      jobs.map((j) => h("option", { value: j.id },
        `${shortId(j.id)} · ${j.video_id === video.id ? "this video" : "another video"} · ${(j.spec.tracking || {}).method} · ${j.status}`)));
    const from = query.get("from");
    if (from && jobs.some((j) => j.id === from)) {
      reuseSelect.value = from;
      const job = jobs.find((j) => j.id === from);
      loadSpec(job.spec);
      replace(reuseNote, message("ok", `Loaded the spec of job ${shortId(job.id)}.`));
    }
  }).catch(() => replace(reuseSelect, h("option", { value: "" }, "Earlier jobs could not be loaded")));

  return () => {
    window.removeEventListener("resize", onResize);
    form.dispose();
  };
}
