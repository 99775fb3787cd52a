// quadgait's page: a plan form computed as a job (POST /api/v1/jobs, its progress polled), canvas plots of
// the pattern (ZMP x/y as the paper's Fig. 5, the multi-body ZMP error as Fig. 6, a top view; the measured
// CoP when the pattern has a simulation part), its metrics, and the viser 3-D view embedded. No library.
"use strict";
(function () {
  const API = "/api/v1";
  const css = getComputedStyle(document.documentElement);
  const C = (name, fb) => (css.getPropertyValue(name) || fb).trim();
  const COL = { ref: C("--ref", "#1f77b4"), model: C("--model", "#d62728"), mb: C("--mb", "#2ca02c"),
                com: C("--com", "#9467bd"), left: C("--left", "#ff7f0e"), right: C("--right", "#17becf"),
                cop: C("--cop", "#8c564b") };
  const POLL_MS = 150;     // job progress polling period
  const $ = (id) => document.getElementById(id);
  const form = $("plan"), status = $("status"), errBox = $("error");
  const soles = {};        // robot -> sole rectangle (left sole; mirrored for the right)
  let last = null;         // last pattern, redrawn on resize

  function setState(s) { document.body.dataset.state = s; }

  async function loadEngines() {
    const sel = $("engine");
    try {
      const r = await fetch(API + "/engines");
      const engines = await r.json();
      sel.innerHTML = "";
      for (const e of engines) {
        const o = document.createElement("option");
        o.value = e.name; o.textContent = e.name + (e.online ? " (on-line)" : "");
        o.title = e.description || ""; if (e.default) o.selected = true;
        sel.appendChild(o);
      }
    } catch (e) { showError("GET /engines failed: " + e); }
  }

  async function soleOf(robot) {
    if (soles[robot]) return soles[robot];
    try {
      const r = await fetch(API + "/robots/" + encodeURIComponent(robot));
      if (r.ok) { soles[robot] = (await r.json()).sole; return soles[robot]; }
    } catch (e) { /* fall through */ }
    return { length: 0.21, width: 0.138, center_x: 0, center_y: 0 };
  }

  function body() {
    const f = new FormData(form);
    const num = (k) => { const v = f.get(k); return v === null || v === "" ? undefined : Number(v); };
    const walk = { steps: num("steps"), stride: num("stride"), turn: num("turn") };
    if (num("width") !== undefined) walk.width = num("width");
    const b = { walk, engine: f.get("engine") || undefined,
                timing: { single_support: num("single_support"), double_support: num("double_support") },
                include: { multibody: f.get("multibody") === "on", joints: f.get("multibody") === "on", simulation: f.get("simulation") === "on" } };
    for (const k of Object.keys(b.timing)) if (b.timing[k] === undefined) delete b.timing[k];
    return b;
  }

  function showError(text) { errBox.textContent = text; errBox.hidden = false; }
  function clearError() { errBox.textContent = ""; errBox.hidden = true; }

  function errorText(status, j) {
    if (j && Array.isArray(j.detail)) {
      return `HTTP ${status}\n` + j.detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("\n");
    }
    if (j && j.detail !== undefined) {
      let s = `HTTP ${status}: ${typeof j.detail === "string" ? j.detail : JSON.stringify(j.detail)}`;
      if (j.known) s += `\nknown: ${j.known.join(", ")}`;
      return s;
    }
    return `HTTP ${status}`;
  }

  async function getJSON(r) { try { return await r.json(); } catch (e) { return null; } }
  const sleep = (ms) => new Promise((res) => setTimeout(res, ms));

  // POST /jobs, poll its progress, GET its result: [pattern, job id] or throws {status, body}
  async function computeJob(b) {
    const r = await fetch(API + "/jobs", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(b) });
    const created = await getJSON(r);
    if (!r.ok) throw { status: r.status, body: created };
    for (;;) {
      const s = await fetch(API + "/jobs/" + created.id);
      const st = await getJSON(s);
      if (!s.ok) throw { status: s.status, body: st };
      if (st.state === "done" || st.state === "failed" || st.state === "cancelled") break;
      const msg = st.messages && st.messages.length ? ` (${st.messages[st.messages.length - 1]})` : "";
      status.textContent = `computing… ${Math.round(100 * st.progress)} %${msg}`;
      $("progress").value = st.progress; $("progress").hidden = false;
      await sleep(POLL_MS);
    }
    const res = await fetch(API + "/jobs/" + created.id + "/result");
    const j = await getJSON(res);
    if (!res.ok) throw { status: res.status, body: j };
    return [j, created.id];
  }

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    clearError(); setState("loading");
    const b = body(); const t0 = performance.now();
    status.textContent = "computing…"; $("go").disabled = true;
    try {
      const [j, jobId] = await computeJob(b);
      await render(j);
      status.textContent = `${j.t.length} samples, ${(j.t[j.t.length - 1] || 0).toFixed(2)} s, ${j.engine}, in ${((performance.now() - t0) / 1000).toFixed(2)} s`;
      setState("plotted");
      if (viewer.enabled && $("show3d").checked) await showIn3D(jobId);
    } catch (e) {
      if (e && e.status !== undefined) showError(errorText(e.status, e.body));
      else showError("request failed: " + e);
      status.textContent = ""; setState("error");
    } finally { $("go").disabled = false; $("progress").hidden = true; }
  });

  // ------------------------------------------------------------------ the 3-D view (viser, its own port)

  const viewer = { enabled: false, url: null };

  async function setupViewer() {
    const box = $("viewer-note"), frame = $("viewer");
    try {
      const v = await (await fetch(API + "/viewer")).json();
      if (!v.enabled) { box.textContent = "The 3-D viewer is off (start the service with QUADGAIT_VIEWER_ENABLED=true)."; return; }
      viewer.enabled = true;
      viewer.url = `${location.protocol}//${location.hostname}:${v.port}/`;
      const ctl = new AbortController(); const t = setTimeout(() => ctl.abort(), 4000);
      try {
        await fetch(viewer.url, { mode: "no-cors", signal: ctl.signal });  // opaque, but it resolves only if the port answers
        frame.src = viewer.url; frame.hidden = false;
        box.innerHTML = ""; box.append("3-D view (viser) — ", link(viewer.url, "open in its own tab"));
      } catch (e) {
        box.innerHTML = ""; box.append("The 3-D view is not reachable from this browser here: ", link(viewer.url, viewer.url), " (port " + v.port + ").");
      } finally { clearTimeout(t); }
    } catch (e) { box.textContent = "GET /viewer failed: " + e; }
  }

  function link(href, text) { const a = document.createElement("a"); a.href = href; a.target = "_blank"; a.textContent = text; return a; }

  async function showIn3D(jobId) {
    const r = await fetch(API + "/viewer/show", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify({ job: jobId }) });
    if (!r.ok) showError("3-D view: " + errorText(r.status, await getJSON(r)));
    else document.body.dataset.viewer = "shown";
  }

  async function render(p) {
    const sole = await soleOf(p.robot || "talos");
    last = { p, sole };
    draw();
  }

  // ------------------------------------------------------------------ drawing

  function prep(canvas) {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    return { ctx, w, h };
  }

  function niceTicks(lo, hi, n) {
    const span = hi - lo || 1, raw = span / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
    const out = []; for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-12; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  const fin = (v) => typeof v === "number" && isFinite(v);

  function range(arrs, pad) {
    let lo = Infinity, hi = -Infinity;
    for (const a of arrs) for (const v of a) { if (!fin(v)) continue; if (v < lo) lo = v; if (v > hi) hi = v; }
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-9) { lo -= 0.01; hi += 0.01; }
    const p = (hi - lo) * pad; return [lo - p, hi + p];
  }

  function axes(ctx, box, xr, yr, xs, ys) {
    ctx.font = "11px system-ui, sans-serif"; ctx.fillStyle = "#555"; ctx.strokeStyle = "#eee"; ctx.lineWidth = 1;
    for (const v of niceTicks(xr[0], xr[1], 8)) {
      const x = xs(v); ctx.beginPath(); ctx.moveTo(x, box.y0); ctx.lineTo(x, box.y1); ctx.stroke();
      ctx.textAlign = "center"; ctx.fillText(+v.toFixed(3), x, box.y1 + 13);
    }
    for (const v of niceTicks(yr[0], yr[1], 5)) {
      const y = ys(v); ctx.beginPath(); ctx.moveTo(box.x0, y); ctx.lineTo(box.x1, y); ctx.stroke();
      ctx.textAlign = "right"; ctx.fillText(+v.toFixed(3), box.x0 - 4, y + 3);
    }
    ctx.strokeStyle = "#999"; ctx.strokeRect(box.x0, box.y0, box.x1 - box.x0, box.y1 - box.y0);
  }

  // a gap (null: e.g. no measured CoP while no foot touches) breaks the line
  function polyline(ctx, xs, ys, X, Y, color, width, dash) {
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []);
    ctx.beginPath();
    let pen = false;
    for (let i = 0; i < X.length; i++) {
      if (!fin(X[i]) || !fin(Y[i])) { pen = false; continue; }
      const x = xs(X[i]), y = ys(Y[i]); if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y); pen = true;
    }
    ctx.stroke(); ctx.setLineDash([]);
  }

  // series: [{y: [...], color, width, dash}] against x
  function timePlot(canvas, x, series, xlabel) {
    const { ctx, w, h } = prep(canvas);
    const box = { x0: 56, x1: w - 12, y0: 10, y1: h - 30 };
    const xr = [x[0] || 0, x[x.length - 1] || 1];
    const yr = range(series.map((s) => s.y), 0.08);
    const xs = (v) => box.x0 + (v - xr[0]) / (xr[1] - xr[0] || 1) * (box.x1 - box.x0);
    const ys = (v) => box.y1 - (v - yr[0]) / (yr[1] - yr[0]) * (box.y1 - box.y0);
    axes(ctx, box, xr, yr, xs, ys);
    ctx.save(); ctx.beginPath(); ctx.rect(box.x0, box.y0, box.x1 - box.x0, box.y1 - box.y0); ctx.clip();
    for (const s of series) polyline(ctx, xs, ys, s.x || x, s.y, s.color, s.width || 2, s.dash);
    ctx.restore();
    ctx.fillStyle = "#555"; ctx.textAlign = "right"; ctx.fillText(xlabel || "t [s]", box.x1, h - 3);
  }

  function soleCorners(f, sole) {
    const cy = f.side === "left" ? sole.center_y : -sole.center_y;
    const c = Math.cos(f.yaw || 0), s = Math.sin(f.yaw || 0);
    const hl = sole.length / 2, hw = sole.width / 2;
    return [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]].map(([dx, dy]) => {
      const lx = sole.center_x + dx, ly = cy + dy;
      return [f.x + c * lx - s * ly, f.y + s * lx + c * ly];
    });
  }

  function copOf(p) {
    const c = p.simulation && p.simulation.cop;
    return Array.isArray(c) && c.length ? c : null;
  }

  function topView(canvas, p, sole, cop) {
    const { ctx, w, h } = prep(canvas);
    const box = { x0: 56, x1: w - 12, y0: 10, y1: h - 30 };
    const rects = p.footsteps.map((f) => soleCorners(f, sole));
    const X = [], Y = [];
    for (const r of rects) for (const [a, b] of r) { X.push(a); Y.push(b); }
    for (const q of p.zmp) { X.push(q[0]); Y.push(q[1]); }
    let xr = range([X], 0.05), yr = range([Y], 0.1);
    // equal scale on both axes
    const bw = box.x1 - box.x0, bh = box.y1 - box.y0;
    const k = Math.min(bw / (xr[1] - xr[0]), bh / (yr[1] - yr[0]));
    const xm = (xr[0] + xr[1]) / 2, ym = (yr[0] + yr[1]) / 2;
    xr = [xm - bw / k / 2, xm + bw / k / 2]; yr = [ym - bh / k / 2, ym + bh / k / 2];
    const xs = (v) => box.x0 + (v - xr[0]) * k, ys = (v) => box.y1 - (v - yr[0]) * k;
    axes(ctx, box, xr, yr, xs, ys);
    ctx.save(); ctx.beginPath(); ctx.rect(box.x0, box.y0, bw, bh); ctx.clip();
    // support polygons: light grey fill
    ctx.fillStyle = "rgba(120,120,120,0.10)"; ctx.strokeStyle = "rgba(90,90,90,0.45)"; ctx.lineWidth = 1;
    for (const sp of p.support_polygons || []) {
      ctx.beginPath(); sp.vertices.forEach(([a, b], i) => (i ? ctx.lineTo(xs(a), ys(b)) : ctx.moveTo(xs(a), ys(b))));
      ctx.closePath(); ctx.fill(); ctx.stroke();
    }
    // soles
    p.footsteps.forEach((f, i) => {
      const col = f.side === "left" ? COL.left : COL.right;
      ctx.strokeStyle = col; ctx.lineWidth = 2; ctx.fillStyle = col + "22";
      ctx.beginPath(); rects[i].forEach(([a, b], j) => (j ? ctx.lineTo(xs(a), ys(b)) : ctx.moveTo(xs(a), ys(b))));
      ctx.closePath(); ctx.fill(); ctx.stroke();
      ctx.fillStyle = col; ctx.font = "10px system-ui"; ctx.textAlign = "center"; ctx.fillText(String(i), xs(f.x), ys(f.y) + 3);
    });
    const col = (a, j) => a.map((q) => q[j]);
    polyline(ctx, xs, ys, col(p.com, 0), col(p.com, 1), COL.com, 1, [4, 3]);
    if (p.zmp_multibody) polyline(ctx, xs, ys, col(p.zmp_multibody, 0), col(p.zmp_multibody, 1), COL.mb, 1.5);
    if (cop) polyline(ctx, xs, ys, col(cop, 0), col(cop, 1), COL.cop, 1.5);
    polyline(ctx, xs, ys, col(p.zmp, 0), col(p.zmp, 1), COL.model, 2.5);
    polyline(ctx, xs, ys, col(p.zmp_reference, 0), col(p.zmp_reference, 1), COL.ref, 2, [7, 5]);
    ctx.restore();
    ctx.fillStyle = "#555"; ctx.textAlign = "right"; ctx.fillText("x [m] (y up)", box.x1, h - 3);
  }

  function metricsTable(m, sim) {
    const tb = $("metrics").querySelector("tbody"); tb.innerHTML = "";
    const rows = Object.entries(m || {});
    // the simulation's verdict and figures (its arrays, cop and q, are plotted / replayed instead)
    for (const [k, v] of Object.entries(sim || {})) if (!Array.isArray(v) && (typeof v !== "object" || v === null)) rows.push(["simulation." + k, v]);
    for (const [k, v] of rows) {
      const tr = document.createElement("tr");
      const a = document.createElement("td"); a.textContent = k;
      const b = document.createElement("td"); b.className = "num";
      b.textContent = typeof v === "number" ? (Math.abs(v) >= 1e-3 || v === 0 ? v.toFixed(4) : v.toExponential(3)) : v === null ? "—" : JSON.stringify(v);
      tr.append(a, b); tb.appendChild(tr);
    }
  }

  function draw() {
    if (!last) return;
    const { p, sole } = last;
    const t = p.t, j = (a, i) => a.map((q) => q[i]);
    const cop = copOf(p);  // the simulation's measured CoP: samples 0 .. cop.length - 1 (a fall ends it early)
    const tc = cop ? t.slice(0, cop.length) : null;
    for (const [id, i] of [["plot-zmp-x", 0], ["plot-zmp-y", 1]]) {
      // the reference last, dashed: the model tracks it closely and would hide it
      const s = [];
      if (cop) s.push({ x: tc, y: j(cop, i), color: COL.cop, width: 1.5 });
      if (p.zmp_multibody) s.push({ y: j(p.zmp_multibody, i), color: COL.mb, width: 1.5 });
      s.push({ y: j(p.zmp, i), color: COL.model, width: 2.5 }, { y: j(p.zmp_reference, i), color: COL.ref, width: 2, dash: [7, 5] });
      timePlot($(id), t, s);
    }
    const err = (a) => a.map((q, k) => (fin(q[0]) && fin(q[1]) ? Math.hypot(q[0] - p.zmp_reference[k][0], q[1] - p.zmp_reference[k][1]) : NaN));
    const es = [{ y: err(p.zmp), color: COL.model, width: 1.5 }];
    if (p.zmp_multibody) es.unshift({ y: err(p.zmp_multibody), color: COL.mb, width: 2 });
    if (cop) es.unshift({ x: tc, y: err(cop), color: COL.cop, width: 1.5 });
    timePlot($("plot-error"), t, es);
    topView($("plot-top"), p, sole, cop);
    metricsTable(p.metrics, p.simulation);
    for (const el of document.querySelectorAll(".sim-only")) el.hidden = !cop;
  }

  let rt = 0;
  window.addEventListener("resize", () => { clearTimeout(rt); rt = setTimeout(draw, 100); });
  window.quadgait = { draw, body, render, get pattern() { return last && last.p; } };
  loadEngines();
  setupViewer();
})();
