/* cagenet web page: choose an object, POST /v1/cages, show the caging set, the pins and the numbers.
   Plain browser JavaScript, no build step, no external resources. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const COLORS = {
    outline: "#1565c0",
    fill: "rgba(33, 150, 243, 0.22)",
    stable: "#ef6c00",
    tolerant: "#c2185b",
    learned: "#00838f",
    roi: "#6d4c41",
    bbox: "#8e24aa",
  };

  const state = {
    file: null, // the chosen File
    kind: null, // "image" | "polygon"
    polygon: null, // [[x_mm, y_mm], ...] when kind is "polygon"
    photo: null, // an HTMLImageElement of the chosen image, when the browser can show it
    result: null, // the last result document
    problem: null, // the last problem document
    request: null, // AbortController of the running request
    info: null,
  };

  // ---------------------------------------------------------------- formatting

  const num = (v, digits) => (typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : null);
  const deg = (rad) => (typeof rad === "number" && Number.isFinite(rad) ? (rad * 180) / Math.PI : null);
  const FMT = {
    mm: (v) => (num(v, 2) === null ? "—" : `${num(v, 2)} mm`),
    angle: (rad) => (deg(rad) === null ? "—" : `${num(deg(rad), 1)}°`),
    area: (v) => (num(v, 2) === null ? "—" : `${num(v, 2)} mm·rad`),
    mm2: (v) => (num(v, 1) === null ? "—" : `${num(v, 1)} mm²`),
    iou: (v) => (num(v, 2) === null ? "—" : num(v, 2)),
    ms: (v) => (num(v, 0) === null ? "—" : `${num(v, 0)} ms`),
    score: (v) => (num(v, 3) === null ? "—" : num(v, 3)),
  };

  function setField(name, text, value) {
    for (const el of document.querySelectorAll(`[data-field="${name}"]`)) {
      el.textContent = text;
      if (value === undefined || value === null) el.removeAttribute("data-value");
      else el.dataset.value = String(value);
    }
  }

  function el(tag, props, ...children) {
    const node = document.createElement(tag);
    Object.assign(node, props || {});
    for (const child of children) node.append(child);
    return node;
  }

  // ---------------------------------------------------------------- service information

  async function loadInfo() {
    try {
      const response = await fetch("v1/info", { headers: { Accept: "application/json" } });
      if (!response.ok) return;
      const info = await response.json();
      state.info = info;
      $("service-info").textContent = `service ${info.version} · API v${info.api_version}` +
        (info.default_model ? ` · default model ${info.default_model}` : " · no default model");
      if (info.viewer_url) {
        const link = $("viewer-link");
        link.href = info.viewer_url;
        link.hidden = false;
      }
    } catch (error) {
      $("service-info").textContent = "service information unavailable";
    }
    try {
      const response = await fetch("v1/models", { headers: { Accept: "application/json" } });
      if (!response.ok) return;
      const models = await response.json();
      const select = $("model_version");
      for (const m of models.versions || []) {
        if (m.valid === false) continue;
        const label = m.is_default ? `${m.version} (default)` : m.version;
        select.append(el("option", { value: m.is_default ? "" : m.version, textContent: label }));
      }
      if ((models.versions || []).some((m) => m.is_default)) select.options[0].remove();
    } catch (error) {
      /* keep "default" only */
    }
  }

  // ---------------------------------------------------------------- choosing a file

  function isJsonFile(file) {
    return /\.json$/i.test(file.name) || file.type === "application/json";
  }

  async function chooseFile(file) {
    clearProblem();
    state.file = file;
    state.result = null;
    state.polygon = null;
    state.photo = null;
    state.kind = null;
    showResult(null);
    $("file-name").textContent = file ? `${file.name} (${formatBytes(file.size)})` : "no file chosen";
    $("submit").disabled = true; // until the file is read
    if (!file) {
      draw();
      return;
    }
    if (isJsonFile(file)) {
      state.kind = "polygon";
      try {
        state.polygon = parsePolygon(JSON.parse(await file.text()));
      } catch (error) {
        state.polygon = null;
        showProblem({ title: "Not a shape file", detail: String(error.message || error) });
      }
      $("mm_per_px").disabled = true;
    } else {
      state.kind = "image";
      $("mm_per_px").disabled = false;
      state.photo = await loadPhoto(file);
    }
    if (state.file !== file) return; // another file was chosen meanwhile
    $("submit").disabled = state.kind === "polygon" && !state.polygon;
    draw();
  }

  function parsePolygon(doc) {
    const points = Array.isArray(doc) ? doc : doc && (doc.polygon_mm || doc.points);
    if (!Array.isArray(points) || points.length < 3) {
      throw new Error('expected {"points": [[x_mm, y_mm], ...]} with at least 3 points');
    }
    for (const p of points) {
      if (!Array.isArray(p) || p.length !== 2 || !p.every((c) => typeof c === "number" && Number.isFinite(c))) {
        throw new Error(`each point must be [x_mm, y_mm], got ${JSON.stringify(p).slice(0, 40)}`);
      }
    }
    return points;
  }

  function loadPhoto(file) {
    return new Promise((resolve) => {
      const img = new Image();
      const url = URL.createObjectURL(file);
      img.onload = () => resolve(img);
      img.onerror = () => {
        URL.revokeObjectURL(url);
        resolve(null); // e.g. TIFF: the server reads it, the browser cannot show it
      };
      img.src = url;
    });
  }

  function formatBytes(n) {
    if (n < 1024) return `${n} B`;
    if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} kB`;
    return `${(n / 1024 / 1024).toFixed(1)} MB`;
  }

  // ---------------------------------------------------------------- the request

  function numberField(id) {
    const input = $(id);
    const text = input.value.trim();
    return text === "" ? null : text;
  }

  function buildRequest() {
    const method = $("method").value;
    const modelVersion = $("model_version").value;
    const common = {
      method,
      pin_radius_mm: numberField("pin_radius_mm"),
      clearance_mm: numberField("clearance_mm"),
      stroke_mm: numberField("stroke_mm"),
    };
    if (state.kind === "polygon") {
      const body = { polygon_mm: state.polygon, method };
      for (const key of ["pin_radius_mm", "clearance_mm", "stroke_mm"]) {
        if (common[key] !== null) body[key] = Number(common[key]);
      }
      if (modelVersion) body.model_version = modelVersion;
      return { body: JSON.stringify(body), headers: { "Content-Type": "application/json" } };
    }
    const form = new FormData();
    form.append("image", state.file, state.file.name);
    const mask = $("mask").files[0];
    if (mask) form.append("mask", mask, mask.name);
    const mmPerPx = numberField("mm_per_px");
    if (mmPerPx !== null) form.append("mm_per_px", mmPerPx);
    for (const key of ["pin_radius_mm", "clearance_mm", "stroke_mm"]) {
      if (common[key] !== null) form.append(key, common[key]);
    }
    form.append("method", method);
    if (modelVersion) form.append("model_version", modelVersion);
    const roi = $("roi").value.trim();
    if (roi) form.append("roi", roi);
    if ($("polarity").value !== "auto") form.append("polarity", $("polarity").value);
    if ($("grabcut").checked) form.append("grabcut", "true");
    return { body: form, headers: {} };
  }

  async function submit(event) {
    event.preventDefault();
    if (!state.file || (state.kind === "polygon" && !state.polygon)) return;
    if (state.request) state.request.abort();
    const controller = new AbortController();
    state.request = controller;
    clearProblem();
    const { body, headers } = buildRequest();
    const started = performance.now();
    setBusy(true, "Computing the caging set…");
    try {
      const response = await fetch("v1/cages", {
        method: "POST",
        body,
        headers: { Accept: "application/json, application/problem+json", ...headers },
        signal: controller.signal,
      });
      const doc = await readBody(response);
      if (controller !== state.request) return;
      if (!response.ok) {
        showResult(null);
        showProblem(doc, response.status);
      } else {
        showResult(doc);
        const seconds = ((performance.now() - started) / 1000).toFixed(1);
        setBusy(false, `Done in ${seconds} s.`);
        return;
      }
    } catch (error) {
      if (error.name === "AbortError") return;
      showResult(null);
      showProblem({ title: "The service did not answer", detail: String(error.message || error) });
    } finally {
      if (controller === state.request) {
        state.request = null;
        $("submit").disabled = false;
        if ($("busy").dataset.busy === "1") setBusy(false, "");
      }
    }
  }

  async function readBody(response) {
    const text = await response.text();
    const type = response.headers.get("content-type") || "";
    if (type.includes("json")) {
      try {
        return JSON.parse(text);
      } catch (error) {
        /* fall through */
      }
    }
    if (response.ok) throw new Error(`unexpected ${type || "untyped"} answer`);
    return {
      title: `${response.status} ${response.statusText || "error"}`,
      status: response.status,
      detail: text.replace(/<[^>]*>/g, " ").replace(/\s+/g, " ").trim().slice(0, 400) || "(empty answer)",
    };
  }

  function setBusy(busy, message) {
    $("busy").textContent = message;
    $("busy").dataset.busy = busy ? "1" : "0";
    $("submit").disabled = busy || !state.file;
    $("submit").textContent = busy ? "Computing…" : "Compute the cage";
    document.body.classList.toggle("is-busy", busy);
  }

  // ---------------------------------------------------------------- problems

  function clearProblem() {
    state.problem = null;
    $("problem").hidden = true;
  }

  function showProblem(problem, status) {
    state.problem = problem || {};
    const p = state.problem;
    $("problem-title").textContent = p.title || "Request failed";
    $("problem-detail").textContent = p.detail || "";
    const list = $("problem-errors");
    list.replaceChildren();
    for (const e of Array.isArray(p.errors) ? p.errors.slice(0, 8) : []) {
      const where = Array.isArray(e.loc) ? e.loc.filter((part) => part !== "body").join(".") : "";
      list.append(el("li", { textContent: where ? `${where}: ${e.msg}` : String(e.msg) }));
    }
    if (Array.isArray(p.bboxes) && p.bboxes.length) {
      list.append(el("li", { textContent: `${p.bboxes.length} objects outlined on the photo: click one to use it as the region of interest.` }));
    }
    const code = p.status || status;
    $("problem-meta").textContent = [code ? `HTTP ${code}` : "", p.type || ""].filter(Boolean).join(" · ");
    $("problem").hidden = false;
    setBusy(false, "");
    draw();
  }

  // ---------------------------------------------------------------- the result

  function showResult(doc) {
    state.result = doc;
    $("banner").hidden = !doc;
    $("numbers").hidden = !doc;
    $("empty").hidden = !!doc;
    $("plot-card").hidden = true;
    if (!doc) {
      draw();
      return;
    }
    const sets = doc.caging_set || {};
    const analytic = sets.analytic;
    const learned = sets.learned;
    const main = analytic || learned;

    // banner
    const banner = $("banner");
    const caged = main && main.status === "caged";
    banner.className = `banner ${caged ? "caged" : "nocage"}`;
    const which = analytic ? "exact caging set" : "learned caging set (no exact set computed)";
    const x0 = main && main.stable_config;
    $("status-text").textContent = caged ? `Caged: ${which}` : `No cage: ${which}`;
    $("status-reason").textContent = caged && x0
      ? `stable grasp X0 at x ${FMT.mm(x0.x_mm)}, y ${FMT.mm(x0.y_mm)}, θ ${FMT.angle(x0.theta_rad)}`
      : (main && main.reason) || "";

    // analytic / learned columns
    for (const [name, set] of [["analytic", analytic], ["learned", learned]]) {
      const cell = document.querySelector(`[data-field="${name}.status"]`);
      if (!set) {
        for (const f of ["x_mm", "y_mm", "theta", "area", "spill_depth"]) setField(`${name}.${f}`, "—", null);
        setField(`${name}.status`, "not computed", null);
        cell.className = "muted";
        cell.title = "";
        continue;
      }
      const caged = set.status === "caged";
      const sc = caged ? set.stable_config || {} : {};
      const flag = set.extrapolated ? " (extrapolated)" : "";
      setField(`${name}.status`, (caged ? "caged" : "no cage") + flag, set.status);
      cell.title = set.reason || "";
      cell.className = caged ? "ok" : "bad";
      setField(`${name}.x_mm`, FMT.mm(sc.x_mm), sc.x_mm);
      setField(`${name}.y_mm`, FMT.mm(sc.y_mm), sc.y_mm);
      setField(`${name}.theta`, FMT.angle(sc.theta_rad), sc.theta_rad);
      setField(`${name}.area`, caged ? FMT.area(set.area) : "—", caged ? set.area : null);
      setField(`${name}.spill_depth`, caged ? FMT.mm(set.spill_depth) : "—", caged ? set.spill_depth : null);
    }

    const iou = doc.agreement && doc.agreement.iou;
    const note = doc.agreement && doc.agreement.note ? ` (${doc.agreement.note})` : "";
    setField("agreement.iou", doc.agreement ? FMT.iou(iou) + note : "—", iou);
    setField("model_version", doc.model_version || "—", doc.model_version);
    setField("object.area_mm2", FMT.mm2(doc.object && doc.object.area_mm2), doc.object && doc.object.area_mm2);
    const timings = doc.timings_ms || {};
    setField("timings.total", FMT.ms(timings.total), timings.total);

    // pins
    const configs = doc.pin_configurations || [];
    for (const kind of ["stable", "tolerant"]) {
      const pc = configs.find((c) => c.kind === kind);
      if (!pc) {
        for (const f of ["config", "margins", "opening", "squeeze"]) setField(`${kind}.${f}`, "—", null);
        continue;
      }
      const c = pc.config || {};
      const m = pc.margins || {};
      const o = pc.start_opening_mm || {};
      setField(`${kind}.config`, `${FMT.mm(c.x_mm)}, ${FMT.angle(c.theta_rad)}`, c.x_mm);
      setField(`${kind}.margins`, `±${num(m.x_mm, 2) ?? "—"} mm, ±${num(deg(m.theta_rad), 1) ?? "—"}°`, m.x_mm);
      const fits = pc.fits_stroke === false ? " (exceeds the stroke)" : "";
      setField(`${kind}.opening`, `${num(o.x_pair, 1) ?? "—"} / ${num(o.y_pair, 1) ?? "—"} mm${fits}`, o.x_pair);
      const squeeze = pc.squeeze ? pc.squeeze.outcome : "—";
      setField(`${kind}.squeeze`, squeeze === "caged" ? "ends at X0" : squeeze, squeeze);
      document.querySelector(`[data-field="${kind}.squeeze"]`).className = squeeze === "caged" ? "ok" : "bad";
    }
    $("pins-table").hidden = !configs.length;
    $("pins-none").hidden = !!configs.length;
    $("pins-none").textContent = analytic
      ? "No exact cage, so no pins to suggest."
      : "Pins come with the exact caging set: choose method analytic or both.";

    // similarities
    const list = $("similar");
    list.replaceChildren();
    const top = (doc.similarities && doc.similarities.top) || [];
    for (const s of top) {
      list.append(el("li", {},
        el("span", { className: "sim-view", textContent: s.view || s.task }),
        el("span", { className: "sim-score", textContent: FMT.score(s.score) })));
    }
    if (!top.length) list.append(el("li", { className: "muted none", textContent: "not computed (method analytic)" }));

    // timings
    const tbody = $("timings-table").tBodies[0];
    tbody.replaceChildren();
    for (const [stage, ms] of Object.entries(timings)) {
      tbody.append(el("tr", {}, el("th", { scope: "row", textContent: stage.replaceAll("_", " ") }),
        el("td", { textContent: FMT.ms(ms) })));
    }

    // links
    const links = $("links");
    links.replaceChildren();
    const l = doc.links || {};
    const link = (key, href, text) => {
      const a = el("a", { href, target: "_blank", rel: "noopener", textContent: text });
      a.dataset.link = key;
      links.append(a);
    };
    if (l.view) link("view", l.view, "3-D view");
    if (state.info && state.info.viewer_url) link("viewer", state.info.viewer_url, "live 3-D viewer");
    if (l.plot) link("plot", l.plot, "plot (PNG)");
    if (l.self) link("self", l.self, "result JSON");

    // plot
    const img = $("plot");
    const missing = $("plot-missing");
    if (l.plot) {
      $("plot-card").hidden = false;
      missing.hidden = true;
      img.hidden = false;
      img.alt = `Caging set of the object over the g landscape at y = y0, and the object between its pins` +
        (analytic && analytic.status === "caged" ? "" : " (no cage)");
      img.onerror = () => {
        img.hidden = true;
        missing.hidden = false;
        missing.textContent = "The plot could not be loaded.";
      };
      img.src = l.plot;
    }

    draw();
  }

  // ---------------------------------------------------------------- the overlay

  /** Everything the canvas shows, in one coordinate space: image px (v down) or mm with y flipped. */
  function scene() {
    const doc = state.result;
    const image = doc && doc.object && doc.object.image;
    const s = { points: [], contour: null, size: null, photo: null, pins: [], learned: null, boxes: [], roi: null };
    if (image && Array.isArray(image.image_size)) {
      // from an image: pixels
      s.size = image.image_size;
      s.photo = photoMatches(image.image_size) ? state.photo : null;
      s.contour = image.contour_px;
      s.centroid = image.centroid_px;
      s.mmPerPx = image.mm_per_px;
      for (const pc of doc.pin_configurations || []) {
        if (pc.pins_image_px) s.pins.push({ kind: pc.kind, ...pc.pins_image_px });
      }
      s.toSpace = ([x, y]) => [x / image.mm_per_px, -y / image.mm_per_px];
    } else if (doc && doc.object && Array.isArray(doc.object.polygon_mm)) {
      // a polygon: mm, y up (drawn flipped)
      s.contour = doc.object.polygon_mm.map(([x, y]) => [x, -y]);
      s.mmPerPx = 1;
      const flip = (list) => (list || []).map(([x, y]) => [x, -y]);
      for (const pc of doc.pin_configurations || []) {
        if (pc.pins_input_mm) {
          s.pins.push({ kind: pc.kind, contact: flip(pc.pins_input_mm.contact), start: flip(pc.pins_input_mm.start) });
        }
      }
      const c = doc.object.centroid_mm;
      s.centroid = c ? [c[0], -c[1]] : null;
      s.toSpace = ([x, y]) => [x, -y];
    } else if (state.kind === "image" && state.photo) {
      s.size = [state.photo.naturalWidth, state.photo.naturalHeight];
      s.photo = state.photo;
    } else if (state.kind === "polygon" && state.polygon) {
      s.contour = state.polygon.map(([x, y]) => [x, -y]);
    }
    if (state.problem && Array.isArray(state.problem.bboxes) && state.kind === "image") s.boxes = state.problem.bboxes;
    const roi = parseRoi($("roi").value);
    if (roi && state.kind === "image") s.roi = roi;
    s.learned = learnedAxes(doc, s);
    return s;
  }

  function photoMatches(size) {
    const p = state.photo;
    return !!p && p.naturalWidth === size[0] && p.naturalHeight === size[1];
  }

  function parseRoi(text) {
    const parts = text.split(/[\s,]+/).filter(Boolean).map(Number);
    return parts.length === 4 && parts.every(Number.isFinite) ? parts : null;
  }

  /** The learned stable configuration as a gripper centre and axes (the API gives no pins for it). */
  function learnedAxes(doc, s) {
    const set = doc && doc.caging_set && doc.caging_set.learned;
    const c = doc && doc.object && doc.object.centroid_mm;
    if (!set || set.status !== "caged" || !set.stable_config || !c || !s.toSpace) return null;
    const { x_mm: x, y_mm: y, theta_rad: t } = set.stable_config;
    if (![x, y, t].every(Number.isFinite)) return null;
    // p_gripper = R(t) p + (x, y), p about the centroid: the gripper origin is p = R(-t) (-(x, y))
    const cos = Math.cos(t);
    const sin = Math.sin(t);
    const at = (gx, gy) => {
      const px = cos * (gx - x) + sin * (gy - y);
      const py = -sin * (gx - x) + cos * (gy - y);
      return s.toSpace([c[0] + px, c[1] + py]);
    };
    const poly = doc.object.polygon_mm || [];
    let reach = 10;
    for (const [px, py] of poly) reach = Math.max(reach, Math.hypot(px - c[0], py - c[1]));
    reach *= 1.1;
    return { centre: at(0, 0), x: [at(reach, 0), at(-reach, 0)], y: [at(0, reach), at(0, -reach)] };
  }

  let view = null; // the last transform, for clicks

  function draw() {
    const canvas = $("overlay");
    const dpr = window.devicePixelRatio || 1;
    const cssW = canvas.clientWidth || 480;
    const cssH = canvas.clientHeight || 360;
    canvas.width = Math.round(cssW * dpr);
    canvas.height = Math.round(cssH * dpr);
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, cssW, cssH);
    ctx.fillStyle = "#f4f5f7";
    ctx.fillRect(0, 0, cssW, cssH);

    const s = scene();
    const pts = [];
    if (s.size) pts.push([0, 0], s.size);
    if (s.contour) pts.push(...s.contour);
    for (const p of s.pins) pts.push(...(p.start || []), ...(p.contact || []));
    if (s.learned && $("show-learned").checked) pts.push(s.learned.centre);
    if (!pts.length) {
      view = null;
      ctx.fillStyle = "#6b7280";
      ctx.font = "15px system-ui, sans-serif";
      ctx.textAlign = "center";
      const text = state.kind === "image"
        ? "No preview: the browser cannot show this file"
        : "The photo appears here";
      ctx.fillText(text, cssW / 2, cssH / 2);
      $("overlay-desc").textContent = "No image yet.";
      return;
    }
    let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
    for (const [x, y] of pts) {
      x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
    }
    const padW = (x1 - x0) * 0.04 + 1e-9;
    const padH = (y1 - y0) * 0.04 + 1e-9;
    x0 -= padW; x1 += padW; y0 -= padH; y1 += padH;
    const scale = Math.min(cssW / (x1 - x0), cssH / (y1 - y0));
    const ox = (cssW - (x1 - x0) * scale) / 2 - x0 * scale;
    const oy = (cssH - (y1 - y0) * scale) / 2 - y0 * scale;
    const T = ([x, y]) => [ox + x * scale, oy + y * scale];
    view = { scale, ox, oy };

    if (s.size) {
      ctx.fillStyle = "#ffffff";
      ctx.fillRect(ox, oy, s.size[0] * scale, s.size[1] * scale);
      if (s.photo) {
        ctx.imageSmoothingEnabled = scale < 1;
        ctx.drawImage(s.photo, ox, oy, s.size[0] * scale, s.size[1] * scale);
        if (s.contour) {
          // veil the photo so the outline and the pins read first
          ctx.fillStyle = "rgba(255, 255, 255, 0.45)";
          ctx.fillRect(ox, oy, s.size[0] * scale, s.size[1] * scale);
        }
      }
      ctx.strokeStyle = "#c9ccd3";
      ctx.lineWidth = 1;
      ctx.strokeRect(ox + 0.5, oy + 0.5, s.size[0] * scale - 1, s.size[1] * scale - 1);
    }

    for (const [i, b] of s.boxes.entries()) {
      const [bx, by] = T([b[0], b[1]]);
      ctx.strokeStyle = COLORS.bbox;
      ctx.lineWidth = 2;
      ctx.setLineDash([]);
      ctx.strokeRect(bx, by, b[2] * scale, b[3] * scale);
      label(ctx, String(i + 1), bx + 3, by + 12, COLORS.bbox);
    }
    if (s.roi) {
      const [rx, ry] = T([s.roi[0], s.roi[1]]);
      ctx.strokeStyle = COLORS.roi;
      ctx.lineWidth = 1.5;
      ctx.setLineDash([6, 4]);
      ctx.strokeRect(rx, ry, s.roi[2] * scale, s.roi[3] * scale);
      ctx.setLineDash([]);
    }

    if (s.contour && s.contour.length > 2) {
      ctx.beginPath();
      s.contour.forEach((p, i) => {
        const [x, y] = T(p);
        if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
      });
      ctx.closePath();
      ctx.fillStyle = COLORS.fill;
      ctx.fill();
      ctx.lineJoin = "round";
      ctx.strokeStyle = "rgba(255, 255, 255, 0.9)";
      ctx.lineWidth = 4;
      ctx.stroke();
      ctx.strokeStyle = COLORS.outline;
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    if (s.centroid) cross(ctx, T(s.centroid), 5, COLORS.outline);

    if (s.learned && $("show-learned").checked) {
      ctx.strokeStyle = COLORS.learned;
      ctx.lineWidth = 1.5;
      ctx.setLineDash([2, 4]);
      for (const [a, b] of [s.learned.x, s.learned.y]) line(ctx, T(a), T(b));
      ctx.setLineDash([]);
      cross(ctx, T(s.learned.centre), 7, COLORS.learned);
    }

    const doc = state.result;
    const pinRadiusMm = (doc && Number(doc.pin_radius_mm)) || 0;
    const pinR = Math.max(4.5, (pinRadiusMm / (s.mmPerPx || 1)) * scale);
    // the tolerant start under the stable grasp: X0 is the answer, drawn last
    const order = ["tolerant", "stable"];
    const pins = [...s.pins].sort((a, b) => order.indexOf(a.kind) - order.indexOf(b.kind));
    for (const p of pins) {
      if (p.kind === "stable" && !$("show-stable").checked) continue;
      if (p.kind === "tolerant" && !$("show-tolerant").checked) continue;
      const color = COLORS[p.kind] || "#333";
      const contact = (p.contact || []).map(T);
      const start = (p.start || []).map(T);
      const ends = start.length === 4 ? start : contact;
      if (ends.length === 4) {
        ctx.strokeStyle = color;
        ctx.lineWidth = 1.5;
        ctx.setLineDash([6, 4]);
        line(ctx, extend(ends[0], ends[2], 0.12), extend(ends[2], ends[0], 0.12));
        line(ctx, extend(ends[1], ends[3], 0.12), extend(ends[3], ends[1], 0.12));
        ctx.setLineDash([]);
        const centre = [(ends[0][0] + ends[2][0]) / 2, (ends[0][1] + ends[2][1]) / 2];
        cross(ctx, centre, 6, color);
      }
      for (const q of start) ring(ctx, q, pinR, color);
      contact.forEach((q, i) => {
        dot(ctx, q, pinR, color);
        if (p.kind === "stable" && ends.length === 4) {
          // the pin's number just outside its start ring, on its axis
          const c = [(ends[0][0] + ends[2][0]) / 2, (ends[0][1] + ends[2][1]) / 2];
          const e = ends[i];
          const d = Math.hypot(e[0] - c[0], e[1] - c[1]) || 1;
          const lx = e[0] + ((e[0] - c[0]) / d) * (pinR + 11);
          const ly = e[1] + ((e[1] - c[1]) / d) * (pinR + 11);
          label(ctx, String(i + 1), lx, ly + 4.5, color, true);
        }
      });
    }

    if (s.mmPerPx) scaleBar(ctx, scale / s.mmPerPx, cssW, cssH);
    $("photo-h").textContent = s.size || state.kind !== "polygon" ? "Photo, silhouette and pins" : "Polygon and pins";
    $("overlay-desc").textContent = describe(s);
  }

  /** A scale bar of a round length in mm, bottom left; pxPerMm is canvas px per mm. */
  function scaleBar(ctx, pxPerMm, cssW, cssH) {
    if (!(pxPerMm > 0)) return;
    const target = Math.min(120, cssW / 4) / pxPerMm;
    const pow = 10 ** Math.floor(Math.log10(target));
    const mm = [5, 2, 1].map((k) => k * pow).find((v) => v <= target) || pow;
    const w = mm * pxPerMm;
    const x = 12;
    const y = cssH - 14;
    ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
    ctx.fillRect(x - 6, y - 18, w + 12, 26);
    ctx.strokeStyle = "#1f2430";
    ctx.lineWidth = 2;
    ctx.setLineDash([]);
    ctx.beginPath();
    ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + w, y); ctx.lineTo(x + w, y - 4);
    ctx.stroke();
    ctx.font = "12px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.fillStyle = "#1f2430";
    ctx.fillText(`${mm >= 1 ? mm : mm.toPrecision(1)} mm`, x + w / 2, y - 6);
  }

  function describe(s) {
    const doc = state.result;
    if (!doc) return state.kind === "polygon" ? "Preview of the polygon." : "Preview of the photo.";
    const parts = ["The object's silhouette outlined"];
    for (const p of s.pins) parts.push(`four pins of the ${p.kind === "stable" ? "stable grasp" : "most tolerant start"}`);
    if (s.learned) parts.push("the gripper axes of the learned stable grasp");
    return `${parts.join(", ")}.`;
  }

  function extend(a, b, f) {
    return [a[0] + (a[0] - b[0]) * f, a[1] + (a[1] - b[1]) * f];
  }
  function line(ctx, a, b) {
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
  }
  function cross(ctx, [x, y], r, color) {
    ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.setLineDash([]);
    line(ctx, [x - r, y], [x + r, y]); line(ctx, [x, y - r], [x, y + r]);
  }
  function dot(ctx, [x, y], r, color) {
    ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.fillStyle = color; ctx.fill();
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 1.5; ctx.stroke();
  }
  function ring(ctx, [x, y], r, color) {
    ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 4; ctx.stroke();
    ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke();
  }
  function label(ctx, text, x, y, color, centred) {
    ctx.font = "bold 13px system-ui, sans-serif";
    ctx.textAlign = centred ? "center" : "left";
    ctx.lineWidth = 3; ctx.strokeStyle = "#ffffff"; ctx.strokeText(text, x, y);
    ctx.fillStyle = color; ctx.fillText(text, x, y);
  }

  function canvasClick(event) {
    const boxes = state.problem && state.problem.bboxes;
    if (!view || !Array.isArray(boxes) || state.kind !== "image") return;
    const rect = event.currentTarget.getBoundingClientRect();
    const u = (event.clientX - rect.left - view.ox) / view.scale;
    const v = (event.clientY - rect.top - view.oy) / view.scale;
    const hit = boxes.find(([x, y, w, h]) => u >= x && u <= x + w && v >= y && v <= y + h);
    if (!hit) return;
    const [x, y, w, h] = hit;
    const m = Math.round(Math.max(w, h) * 0.15);
    const size = state.photo ? [state.photo.naturalWidth, state.photo.naturalHeight] : [Infinity, Infinity];
    const rx = Math.max(0, x - m);
    const ry = Math.max(0, y - m);
    const rw = Math.min(size[0], x + w + m) - rx;
    const rh = Math.min(size[1], y + h + m) - ry;
    $("roi").value = `${rx},${ry},${rw},${rh}`;
    document.querySelector(".advanced").open = true;
    draw();
  }

  // ---------------------------------------------------------------- wiring

  function init() {
    const input = $("file");
    const drop = $("drop");
    input.addEventListener("change", () => chooseFile(input.files[0] || null));
    for (const type of ["dragenter", "dragover"]) {
      drop.addEventListener(type, (e) => { e.preventDefault(); drop.classList.add("over"); });
    }
    for (const type of ["dragleave", "drop"]) {
      drop.addEventListener(type, (e) => { e.preventDefault(); drop.classList.remove("over"); });
    }
    drop.addEventListener("drop", (e) => {
      const file = e.dataTransfer && e.dataTransfer.files[0];
      if (file) chooseFile(file);
    });
    // a file dropped next to the zone must not navigate away from the page
    window.addEventListener("dragover", (e) => e.preventDefault());
    window.addEventListener("drop", (e) => e.preventDefault());
    $("cage-form").addEventListener("submit", submit);
    for (const id of ["show-stable", "show-tolerant", "show-learned"]) {
      $(id).addEventListener("input", draw);
    }
    $("roi").addEventListener("input", draw);
    $("overlay").addEventListener("click", canvasClick);
    if (window.ResizeObserver) new ResizeObserver(() => draw()).observe($("overlay"));
    window.cagenet = state; // for debugging and tests
    loadInfo().finally(() => { document.body.dataset.ready = "1"; });
    draw();
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
