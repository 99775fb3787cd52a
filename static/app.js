// quadgait's workspace page. The 3-D view (viser, embedded, this page's own session: the iframe connects
// viser's websocket at /s/<session>) is the workspace; the plan is edited beside it (robot, engine, walk
// command or footstep table, footsteps dragged in the 3-D view); the plots (plotly.js, served from the
// installed plotly package) share one time with the 3-D view: the service's playback clock of this
// session, driven and read over WebSocket /api/v1/viewer/sessions/<session>/ws. A walk is computed as a
// job (POST /api/v1/jobs, its progress polled), once per engine compared.
"use strict";
(function () {
  const API = "/api/v1";
  const WAIT_S = 1;          // a job's status request is held up to this long [s] (the progress bar's period)
  const SHOW_WAIT_S = 10;    // POST /viewer/show answers once the 3-D view holds the walk (at most this late)
  const CURSOR_MS = 40;      // plots' time cursor redrawn at most this often
  const $ = (id) => document.getElementById(id);
  const form = $("plan"), statusEl = $("status"), errBox = $("error");
  const css = getComputedStyle(document.documentElement);
  const C = (name) => css.getPropertyValue(name).trim();
  const COL = { ref: C("--ref"), model: C("--model"), mb: C("--mb"), com: C("--com"), left: C("--left"),
                right: C("--right"), cop: C("--cop"), poly: C("--poly") };
  const OTHERS = ["#e377c2", "#7f7f7f", "#bcbd22", "#ff9896", "#8c564b", "#17becf"];  // compared engines
  const SESSION = (crypto.randomUUID ? crypto.randomUUID().replace(/-/g, "") : Math.random().toString(36).slice(2) + Date.now().toString(36)).slice(0, 24);
  const hasPlotly = typeof window.Plotly !== "undefined";

  const S = {
    robots: {},            // name -> GET /robots/{name} (sole, ...)
    footsteps: [],         // the table: [{side, x, y, yaw [rad]}]
    fault: null,           // {footstep, message} of the last refusal
    runs: [],              // [{engine, job, pattern}] of the last computation, the first one shown in 3-D
    clock: { t: 0, playing: false, duration: 0, speed: 1, job: null },
    ws: null, wsOpen: false, viewerOn: false,
    timing: null,          // the last computation: click -> plots and -> robot [ms]
    seq: 0,                // computations started (a newer one makes an older one's answer stale)
  };

  // ------------------------------------------------------------------ helpers

  const fin = (v) => typeof v === "number" && isFinite(v);
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  async function getJSON(r) { try { return await r.json(); } catch (e) { return null; } }
  function setState(s) {
    document.body.dataset.state = s;
    const stale = (s === "computing" || s === "error") && S.runs.length > 0;
    document.body.classList.toggle("stale", stale);
    const b = $("stale-badge");
    b.hidden = !stale && s !== "partial";
    b.textContent = s === "partial" ? "CoM and ZMP of this plan; the whole body (joints, multi-body ZMP, 3-D robot) is being computed…"
      : s === "computing" ? "computing… (shown: the previous plan)" : "stale: the last plan failed; shown is the previous one";
  }
  function download(name, text, type) {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: type || "application/json" }));
    a.download = name; document.body.appendChild(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 5000);
  }

  // ------------------------------------------------------------------ robots, engines

  async function loadRobots() {
    const sel = $("robot");
    try {
      const list = await (await fetch(API + "/robots")).json();
      sel.innerHTML = "";
      for (const r of list) {
        if (!r.available) continue;  // only robots that load
        const o = document.createElement("option"); o.value = o.textContent = r.name;
        if (r.name === "talos") o.selected = true;
        sel.appendChild(o);
      }
      const off = list.filter((r) => !r.available);
      if (off.length) sel.title = "not available: " + off.map((r) => `${r.name} (${r.reason})`).join("; ");
    } catch (e) { showError("GET /robots failed: " + e); }
    await robotInfo(sel.value);
  }

  async function robotInfo(name) {
    if (!name || S.robots[name]) return S.robots[name];
    try {
      const r = await fetch(API + "/robots/" + encodeURIComponent(name));
      if (r.ok) S.robots[name] = await r.json();
    } catch (e) { /* the plots fall back to a generic sole */ }
    return S.robots[name];
  }
  const soleOf = (name) => (S.robots[name] && S.robots[name].sole) || { length: 0.21, width: 0.138, center_x: 0, center_y: 0 };

  async function loadEngines() {
    const sel = $("engine"), cmp = $("compare");
    try {
      const engines = await (await fetch(API + "/engines")).json();
      sel.innerHTML = ""; cmp.innerHTML = "";
      for (const e of engines) {
        const o = document.createElement("option");
        o.value = e.name; o.textContent = e.name + (e.online ? " (on-line)" : "");
        o.title = e.description || ""; if (e.default) o.selected = true;
        sel.appendChild(o);
        const l = document.createElement("label"); l.className = "check";
        const c = document.createElement("input"); c.type = "checkbox"; c.name = "compare"; c.value = e.name;
        l.append(c, " " + e.name); l.title = e.description || ""; cmp.appendChild(l);
      }
    } catch (e) { showError("GET /engines failed: " + e); }
  }

  // ------------------------------------------------------------------ the footstep table

  const DEG = 180 / Math.PI;
  function renderTable() {
    const tb = $("footsteps").querySelector("tbody"); tb.innerHTML = "";
    S.footsteps.forEach((f, i) => {
      const tr = document.createElement("tr"); tr.dataset.index = i;
      if (i < 2) tr.className = "start";
      if (S.fault && S.fault.footstep === i) tr.classList.add("fault");
      const td = (el) => { const c = document.createElement("td"); if (el) c.append(el); tr.appendChild(c); return c; };
      td(document.createTextNode(String(i)));
      const side = document.createElement("select");
      for (const s of ["left", "right"]) { const o = document.createElement("option"); o.value = o.textContent = s; side.appendChild(o); }
      side.value = f.side; side.dataset.loc = `footsteps.${i}.side`; side.dataset.label = `Footstep ${i} side`;
      side.addEventListener("change", () => { f.side = side.value; tableEdited(); });
      td(side);
      for (const [k, scale, , lo, hi] of [["x", 1, 0.01, -100, 100], ["y", 1, 0.01, -100, 100], ["yaw", DEG, 1, -360, 360]]) {
        const inp = document.createElement("input"); inp.type = "text"; inp.className = "num"; inp.inputMode = "decimal";
        inp.dataset.min = lo; inp.dataset.max = hi; inp.dataset.unit = k === "yaw" ? "°" : "m";
        inp.value = +(f[k] * scale).toFixed(k === "yaw" ? 1 : 3); inp.required = true;
        inp.dataset.loc = `footsteps.${i}.${k}`; inp.dataset.label = `Footstep ${i} ${k}`;
        inp.addEventListener("change", () => { if (checkField(inp)) { f[k] = Number(inp.value) / scale; tableEdited(); } });
        inp.addEventListener("input", () => checkField(inp));
        td(inp);
      }
      const del = document.createElement("button"); del.type = "button"; del.textContent = "✕"; del.title = "delete footstep " + i;
      del.className = "fs-del";
      del.addEventListener("click", () => { S.footsteps.splice(i, 1); tableEdited(); renderTable(); });
      td(del);
      if (S.fault && S.fault.footstep === i) {
        const m = document.createElement("tr"); m.className = "fault";
        const c = document.createElement("td"); c.colSpan = 6; c.className = "msg"; c.textContent = S.fault.message;
        m.appendChild(c); tb.append(tr, m);
      } else tb.appendChild(tr);
    });
  }
  function tableEdited() { form.querySelector('input[name=source][value=footsteps]').checked = true; }
  function addStep() {
    const fs = S.footsteps, n = fs.length;
    if (n === 0) {
      const w = ((S.robots[$("robot").value] || {}).foot_spacing) || 0.2;
      fs.push({ side: "left", x: 0, y: w / 2, yaw: 0 }, { side: "right", x: 0, y: -w / 2, yaw: 0 });
    } else {
      const last = fs[n - 1], side = last.side === "left" ? "right" : "left";
      const prev = [...fs].reverse().find((f) => f.side === side) || { x: last.x, y: -last.y, yaw: last.yaw };
      fs.push({ side, x: +(last.x + 0.2).toFixed(3), y: prev.y, yaw: prev.yaw });
    }
    tableEdited(); renderTable();
  }
  function footstepsOf(j) {
    const list = Array.isArray(j) ? j : j && Array.isArray(j.footsteps) ? j.footsteps : null;
    if (!list) throw new Error("expected a list of footsteps, or an object with 'footsteps'");
    return list.map((f, i) => {
      if (!f || (f.side !== "left" && f.side !== "right") || !fin(f.x) || !fin(f.y) || (f.yaw !== undefined && !fin(f.yaw)))
        throw new Error(`footstep ${i}: needs side 'left' or 'right' and numbers x, y [m] (yaw [rad] optional)`);
      return { side: f.side, x: f.x, y: f.y, yaw: f.yaw || 0 };
    });
  }

  // ------------------------------------------------------------------ the request and its checks

  function fieldLabel(el) { return el.dataset.label || el.name; }
  function fieldMsg(el) {
    let m = el.parentElement.querySelector(".field-error");
    if (!m) { m = document.createElement("span"); m.className = "field-error"; el.insertAdjacentElement("afterend", m); }
    return m;
  }
  function markField(el, msg) {
    el.setAttribute("aria-invalid", msg ? "true" : "false");
    const m = el.closest("td") ? null : fieldMsg(el);
    if (m) { m.textContent = msg || ""; m.hidden = !msg; }
    el.title = msg || "";
  }
  // number fields are text fields checked here: what was typed stays visible, and what is not a number is
  // said so (a type=number field would drop it and send nothing, i.e. the service's default)
  const NUMBER = /^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$/;
  function checkField(el) {
    if (el.disabled || !el.classList.contains("num")) return true;
    const raw = el.value.trim(), d = el.dataset, unit = d.unit ? " " + d.unit : "";
    let msg = "";
    if (raw === "") msg = el.required ? "required" : "";
    else if (!NUMBER.test(raw)) msg = "not a number";
    else {
      const v = Number(raw);
      if (d.int && !Number.isInteger(v)) msg = "a whole number";
      else if (d.min !== undefined && v < Number(d.min)) msg = `at least ${d.min}${unit}`;
      else if (d.max !== undefined && v > Number(d.max)) msg = `at most ${d.max}${unit}`;
    }
    markField(el, msg);
    return !msg;
  }
  function checkAll() {
    const bad = [];
    const fromWalk = source() === "walk";
    for (const el of form.querySelectorAll("input.num")) {
      if (fromWalk && el.dataset.loc && el.dataset.loc.startsWith("footsteps.")) { markField(el, ""); continue; }
      if (!fromWalk && el.closest("#walk-fields")) { markField(el, ""); continue; }
      if (!checkField(el)) bad.push(`${fieldLabel(el)}: ${el.title}`);
    }
    if (!fromWalk && S.footsteps.length < 2) bad.push("Footsteps: the table needs the two starting feet at least");
    return bad;
  }
  const source = () => (form.querySelector("input[name=source]:checked") || {}).value || "walk";

  function requestBody(engine) {
    const f = new FormData(form);
    const num = (k) => { const v = (f.get(k) || "").trim(); return v === "" ? undefined : Number(v); };
    const b = { robot: f.get("robot") || undefined, engine,
                timing: { single_support: num("single_support"), double_support: num("double_support") },
                include: { joints: f.get("multibody") === "on", multibody: f.get("multibody") === "on", simulation: f.get("simulation") === "on" } };
    if (source() === "walk") {
      b.walk = { steps: num("steps"), stride: num("stride"), turn: num("turn") };
      if (num("width") !== undefined) b.walk.width = num("width");
    } else b.footsteps = S.footsteps.map((s) => ({ side: s.side, x: s.x, y: s.y, yaw: s.yaw }));
    for (const k of Object.keys(b.timing)) if (b.timing[k] === undefined) delete b.timing[k];
    return b;
  }

  // ------------------------------------------------------------------ errors, in the words of the form

  function clearErrors() {
    errBox.textContent = ""; errBox.hidden = true;
    for (const el of form.querySelectorAll("[aria-invalid=true]")) markField(el, "");
    if (S.fault) { S.fault = null; renderTable(); sendView({ fault: null }); }
  }
  function showError(text) { errBox.textContent = text; errBox.hidden = false; }
  const WORDS = { "walk.steps": "Steps", "walk.stride": "Stride", "walk.width": "Width", "walk.turn": "Turn",
                  "timing.single_support": "Single support", "timing.double_support": "Double support",
                  robot: "Robot", engine: "Engine", footsteps: "Footsteps" };
  function explain(status, j, engine) {
    const lines = [];
    const items = j && Array.isArray(j.detail) ? j.detail : [];
    let step = j && Number.isInteger(j.footstep) ? j.footstep : null, first = null;
    const words = (m) => String(m).replace(/footsteps\[(\d+)\]/g, "footstep $1");  // the table's words
    for (const d of items) {
      const path = (d.loc || []).slice(d.loc && (d.loc[0] === "body" || d.loc[0] === "query") ? 1 : 0);
      if (path[0] === "footsteps" && Number.isInteger(path[1])) step = path[1];
      const loc = path.join(".");
      const el = loc ? form.querySelector(`[data-loc="${CSS.escape(loc)}"]`) : null;
      const word = el ? fieldLabel(el) : WORDS[loc] || (path[0] === "footsteps" && Number.isInteger(path[1]) ? `Footstep ${path[1]}${path[2] ? " " + path[2] : ""}` : loc || "Plan");
      if (el) markField(el, words(d.msg));
      lines.push(`${word}: ${words(d.msg)}`);
      if (first === null) first = words(d.msg);
    }
    if (!items.length) lines.push(j && j.detail !== undefined ? (typeof j.detail === "string" ? j.detail : JSON.stringify(j.detail)) : `the service answered ${status}`);
    if (j && j.known) lines.push("known: " + j.known.join(", "));
    if (step !== null) {
      const fs = S.footsteps[step];
      S.fault = { footstep: step, message: lines[0] };
      if (source() === "footsteps") renderTable();
      sendView({ fault: { footstep: step, message: first || lines[0], ...(fs && source() === "footsteps" ? { x: fs.x, y: fs.y } : {}) } });
    }
    return (engine ? `${engine}: ` : "") + lines.join("\n");
  }

  // ------------------------------------------------------------------ computing

  // marks: where the time of a computation goes, [ms] since the click (state.timing, bench_workspace).
  // A walk with the whole body comes in two parts: the engine's pattern (CoM, ZMP) as soon as the engine is
  // done (onPattern draws the plots from it), then the result once the IK and the multi-body ZMP are (its
  // heavy parts left out: the joints are drawn by the service's 3-D view, not here; and once the page has the
  // pattern part, its series too: the result adds the multi-body ZMP, metrics and flags to that same pattern).
  // The status request is held by the service until the part or the end is there (?wait=), instead of a poll loop.
  const LIGHT = "exclude=joints,yaw_moment,yaw_moment_capacity,simulation.q";
  const SERIES = ",t,com,zmp,zmp_reference";
  async function computeJob(b, onProgress, marks, onPattern, onDone) {
    const t0 = marks ? marks.t0 : 0, mark = (k) => { if (marks) marks[k] = performance.now() - t0; };
    const r = await fetch(API + "/jobs", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(b) });
    const created = await getJSON(r);
    if (!r.ok) throw { status: r.status, body: created };
    mark("created");
    const wholeBody = !!(b.include && (b.include.joints || b.include.multibody || b.include.simulation));
    let partDone = !(onPattern && wholeBody), part = null, ended = null;
    for (;;) {
      const until = partDone ? "done" : "pattern";
      const s = await fetch(`${API}/jobs/${created.id}?wait=${WAIT_S}&until=${until}`);
      const st = await getJSON(s);
      if (!s.ok) throw { status: s.status, body: st };
      if (st.state === "done" || st.state === "failed" || st.state === "cancelled") { ended = st.state; break; }
      if (!partDone && st.parts && st.parts.includes("pattern")) {
        partDone = true;
        mark("pattern_seen");
        const pr = await fetch(`${API}/jobs/${created.id}/result?part=pattern`);
        if (pr.ok) {
          const pj = await getJSON(pr);
          mark("pattern_fetched");
          if (pj) { part = pj; await onPattern(created.id, pj); }
        }
        continue;
      }
      if (onProgress) onProgress(st);
    }
    mark("done");
    // the 3-D view loads the job's result itself: asked as soon as the job is done, so that the scene's upload to
    // the view's browser overlaps the page's own fetch and plots (the view's load of the result costs the service
    // 11-44 ms, measured: docs/results.md, web; it waited for the page's fetch before, 40-150 ms later)
    if (onDone && ended === "done") onDone(created.id);
    const res = await fetch(`${API}/jobs/${created.id}/result?${LIGHT}${part ? SERIES : ""}`);
    const text = await res.text();
    mark("fetched");
    let j = null; try { j = JSON.parse(text); } catch (e) { /* an empty or non-JSON answer: its status speaks */ }
    mark("parsed");
    if (marks) marks.bytes = text.length;
    if (!res.ok) throw { status: res.status, body: j };
    return { job: created.id, pattern: part && j ? { ...part, ...j } : j };
  }

  async function compute() {
    const bad = checkAll();
    clearErrors();
    if (bad.length) { showError("Not computed — check the fields:\n" + bad.join("\n")); setState(S.runs.length ? "error" : "idle"); checkAll(); return; }
    const seq = ++S.seq, t0 = performance.now(), marks = { t0 };
    const primary = $("engine").value;
    const engines = [primary, ...[...form.querySelectorAll("input[name=compare]:checked")].map((c) => c.value).filter((e) => e !== primary)];
    const before = S.runs;  // what is shown: back on screen if this computation fails after its first part
    let tPattern = null, shown = null;
    setState("computing"); statusEl.textContent = "computing…"; $("progress").hidden = false; $("progress").value = 0;
    const onPattern = async (job, p) => {  // the plots from the engine's pattern, while the whole body is computed
      if (seq !== S.seq) return;
      await robotInfo(p.robot);
      S.runs = [{ engine: primary, job, pattern: p, partial: true }];
      drawAll();
      tPattern = marks.pattern = performance.now() - t0;
      if (source() === "walk") { S.footsteps = footstepsOf(p); renderTable(); }
      setState("partial");
      statusEl.textContent = `CoM and ZMP in ${(tPattern / 1000).toFixed(2)} s; computing the whole body…`;
    };
    // the 3-D view loads the job's result itself: asked as soon as the job is done (computeJob)
    const onDone = (job) => { if (seq === S.seq) shown = show3D(job); };
    const tasks = engines.map((e) => computeJob(requestBody(e), e === primary ? (st) => {
      if (seq !== S.seq) return;
      $("progress").value = st.progress;
      if (tPattern === null) statusEl.textContent = `computing… ${Math.round(100 * st.progress)} %` + (st.messages && st.messages.length ? ` (${st.messages[st.messages.length - 1]})` : "");
    } : null, e === primary ? marks : null, e === primary ? onPattern : null, e === primary ? onDone : null).then((r) => ({ engine: e, ...r }), (err) => ({ engine: e, err })));
    const first = await tasks[0];
    if (seq !== S.seq) return;  // a newer computation started meanwhile
    if (first.err) {
      if (tPattern !== null) { S.runs = before; if (before.length) drawAll(); else clearPlots(); }
      fail(first.err, primary); return;
    }
    if (!shown) shown = show3D(first.job);
    await robotInfo(first.pattern.robot);
    S.runs = [first];
    drawAll();
    const tPlots = performance.now() - t0;
    marks.plots = tPlots;
    if (source() === "walk" && tPattern === null) { S.footsteps = footstepsOf(first.pattern); renderTable(); }
    setExports(first.job, requestBody(primary).include.joints);
    const okShown = await shown;
    const tRobot = performance.now() - t0;
    delete marks.t0;
    // plots_ms: the first plots (the engine's pattern when the whole body comes after it); full_plots_ms: with
    // the whole body's (multi-body ZMP); robot_ms: the 3-D view holds the new walk (its browser confirmed it)
    S.timing = { plots_ms: tPattern !== null ? tPattern : tPlots, full_plots_ms: tPlots, robot_ms: tRobot, job: first.job, shown: okShown, marks };
    const p = first.pattern;
    statusEl.textContent = `${p.t.length} samples, ${p.t[p.t.length - 1].toFixed(2)} s, ${p.engine}: plots in ${(S.timing.plots_ms / 1000).toFixed(2)} s` +
      (tPattern !== null ? ` (whole body ${(tPlots / 1000).toFixed(2)} s)` : "") + `, robot in ${(tRobot / 1000).toFixed(2)} s`;
    setState("plotted");
    $("progress").hidden = true;
    const rest = await Promise.all(tasks.slice(1));
    if (seq !== S.seq) return;
    const errs = [];
    for (const r of rest) { if (r.err) errs.push(explainErr(r.err, r.engine)); else S.runs.push(r); }
    if (rest.length) drawAll();
    if (errs.length) showError("Compared engines that failed:\n" + errs.join("\n"));
    document.body.dataset.compared = String(S.runs.length);
  }
  function explainErr(e, engine) { return e && e.status !== undefined ? explain(e.status, e.body, engine) : `${engine}: request failed: ${e}`; }
  function fail(e, engine) {
    showError(explainErr(e, engine));
    statusEl.textContent = ""; $("progress").hidden = true;
    setState("error");
  }

  // ------------------------------------------------------------------ the 3-D view and its shared clock

  // the 3-D view from another site than the page's (localhost and 127.0.0.1 are two): the browser then runs it
  // in a renderer process of its own, so that its WebGL (software WebGL without a GPU: most of a core) and its
  // message handling never hold up the page's own requests and plots (settings.viewer_host names another)
  function otherSite(h) { return h === "localhost" ? "127.0.0.1" : h === "127.0.0.1" ? "localhost" : h; }

  async function setupViewer() {
    const note = $("viewer-note"), frame = $("viewer");
    try {
      const v = await (await fetch(API + "/viewer")).json();
      if (!v.enabled) { note.textContent = "The 3-D view is off (QUADGAIT_VIEWER_ENABLED=false); plots and playback work without it."; return; }
      S.viewerOn = true;
      const host = v.host || otherSite(location.hostname), port = v.port;
      const ws = `${location.protocol === "https:" ? "wss" : "ws"}://${host}:${port}/s/${SESSION}`;
      const url = `${location.protocol}//${host}:${port}/?websocket=${encodeURIComponent(ws)}`;
      const full = `${location.protocol}//${host}:${port}/`;
      const a = document.createElement("a"); a.href = full; a.target = "_blank";
      const ctl = new AbortController(), timer = setTimeout(() => ctl.abort(), 4000);
      try {
        await fetch(full, { mode: "no-cors", signal: ctl.signal });  // opaque, but it resolves only if the port answers
      } catch (e) {
        S.viewerOn = false; a.textContent = full;
        note.innerHTML = ""; note.append(`The 3-D view is not reachable from this browser (port ${port}): `, a, ". Plots and playback work without it.");
        return;
      } finally { clearTimeout(timer); }
      frame.src = url; frame.hidden = false;
      a.textContent = "open the full viewer";
      note.innerHTML = ""; note.append("3-D view (viser) — ", a);
      connectSession();
    } catch (e) { note.textContent = "GET /viewer failed: " + e; }
  }

  function connectSession() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}${API}/viewer/sessions/${SESSION}/ws`);
    S.ws = ws;
    ws.onopen = () => { S.wsOpen = true; };
    ws.onclose = () => { S.wsOpen = false; S.ws = null; setTimeout(connectSession, 1000); };
    ws.onmessage = (ev) => {
      let m; try { m = JSON.parse(ev.data); } catch (e) { return; }
      if (m.type === "state") {
        S.view = m;
        if (!m.connected) return;
        const cur = S.runs[0];
        if (cur && m.job === cur.job) { S.clock.playing = m.playing; setTime(m.t); }
      } else if (m.type === "drag") dragged(m);
    };
  }
  function sendView(msg) { if (S.ws && S.wsOpen) { S.ws.send(JSON.stringify(msg)); return true; } return false; }

  async function show3D(job) {
    if (!S.viewerOn) return false;
    try {
      const r = await fetch(API + "/viewer/show", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify({ job, session: SESSION, wait: SHOW_WAIT_S }) });
      const j = await getJSON(r);
      if (!r.ok) { showError("3-D view: " + explain(r.status, j)); return false; }
      S.clock.t = 0; S.clock.playing = false;
      sendView({ speed: Number($("speed").value), follow: $("follow").checked, labels: $("labels").checked, planned: $("planned").checked, simulated: $("simulated").checked });
      return j;  // what the view drew; received: its browser holds it
    } catch (e) { showError("3-D view: " + e); return false; }
  }

  function dragged(m) {
    if (!S.footsteps[m.index]) return;
    const f = S.footsteps[m.index];
    f.x = +m.x.toFixed(4); f.y = +m.y.toFixed(4);
    tableEdited(); renderTable();
    statusEl.textContent = `footstep ${m.index} moved to (${f.x.toFixed(3)}, ${f.y.toFixed(3)}) m: re-planning…`;
    compute();
  }

  // the clock: the service's (this session's 3-D view) when connected, else the page's own
  let localLast = 0;
  function tick(now) {
    const c = S.clock;
    if (c.playing && !(S.wsOpen && S.view && S.view.connected)) {
      const dt = localLast ? (now - localLast) / 1000 : 0;
      let t = c.t + dt * c.speed; if (t > c.duration) t = 0;
      setTime(t);
    }
    localLast = now;
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    S.clock.playing = on;
    $("play").textContent = on ? "⏸" : "▶"; $("play").setAttribute("aria-label", on ? "pause" : "play");
    sendView({ play: on });
  }
  function seek(t) {
    t = Math.max(0, Math.min(S.clock.duration, t));
    sendView({ seek: t });
    setTime(t);
  }
  let cursorAt = 0, cursorTimer = 0;
  function setTime(t) {
    S.clock.t = t;
    $("time").value = t; $("time-out").textContent = t.toFixed(2) + " s";
    $("play").textContent = S.clock.playing ? "⏸" : "▶";
    const now = performance.now();
    if (now - cursorAt >= CURSOR_MS) { cursorAt = now; moveCursors(t); }
    else { clearTimeout(cursorTimer); cursorTimer = setTimeout(() => { cursorAt = performance.now(); moveCursors(S.clock.t); }, CURSOR_MS); }
  }

  // ------------------------------------------------------------------ plots (plotly.js)

  const TIME_PLOTS = ["plot-zmp-x", "plot-zmp-y", "plot-error"];
  const CONFIG = (name) => ({ responsive: true, displaylogo: false, scrollZoom: false,
                              toImageButtonOptions: { format: "png", filename: "quadgait-" + name, scale: 2 },
                              modeBarButtonsToRemove: ["lasso2d", "select2d"] });
  function baseLayout(title, ytitle) {
    return { title: { text: title, font: { size: 13 }, x: 0.01, xanchor: "left" }, margin: { l: 56, r: 10, t: 30, b: 38 },
             xaxis: { title: { text: "time [s]", standoff: 4 } }, yaxis: { title: { text: ytitle, standoff: 4 } },
             hovermode: "x unified", showlegend: true, legend: { orientation: "h", y: -0.22, font: { size: 10 } },
             uirevision: "keep" };
  }
  const col = (a, i) => a.map((q) => (q && fin(q[i]) ? q[i] : null));
  const copOf = (p) => (p.simulation && Array.isArray(p.simulation.cop) && p.simulation.cop.length ? p.simulation.cop : null);

  function drawAll() {
    if (!hasPlotly || !S.runs.length) return;
    const p = S.runs[0].pattern, t = p.t, cop = copOf(p), tc = cop ? t.slice(0, cop.length) : null;
    S.clock.duration = t[t.length - 1]; $("time").max = S.clock.duration; $("time").step = p.sampling_period || 0.005;
    $("time").disabled = false; $("play").disabled = false;
    const multi = S.runs.length > 1;
    for (const [id, i, axis] of [["plot-zmp-x", 0, "x"], ["plot-zmp-y", 1, "y"]]) {
      const tr = [];
      tr.push({ x: t, y: col(p.com, i), name: "CoM", line: { color: COL.com, width: 1, dash: "dash" } });
      if (cop) tr.push({ x: tc, y: col(cop, i), name: "CoP (simulated)", line: { color: COL.cop, width: 1.5 } });
      if (p.zmp_multibody) tr.push({ x: t, y: col(p.zmp_multibody, i), name: "ZMP multi-body", line: { color: COL.mb, width: 1.5 } });
      tr.push({ x: t, y: col(p.zmp, i), name: multi ? `ZMP model — ${p.engine}` : "ZMP model", line: { color: COL.model, width: 2.2 }, meta: { engine: p.engine } });
      S.runs.slice(1).forEach((r, k) => tr.push({ x: r.pattern.t, y: col(r.pattern.zmp, i), name: `ZMP model — ${r.engine}`, line: { color: OTHERS[k % OTHERS.length], width: 2, dash: "dot" }, meta: { engine: r.engine } }));
      tr.push({ x: t, y: col(p.zmp_reference, i), name: "ZMP reference", line: { color: COL.ref, width: 2, dash: "dash" } });
      for (const s of tr) { s.type = "scatter"; s.mode = "lines"; s.hovertemplate = "%{y:.4f} m"; }
      Plotly.react(id, tr, baseLayout(`ZMP ${axis} over time`, `${axis} [m]`), CONFIG("zmp-" + axis));
    }
    const err = (a, ref) => a.map((q, k) => (q && fin(q[0]) && fin(q[1]) ? 1000 * Math.hypot(q[0] - ref[k][0], q[1] - ref[k][1]) : null));
    const es = [];
    if (cop) es.push({ x: tc, y: err(cop, p.zmp_reference), name: "CoP (simulated) − reference", line: { color: COL.cop, width: 1.5 } });
    if (p.zmp_multibody) es.push({ x: t, y: err(p.zmp_multibody, p.zmp_reference), name: "multi-body − reference", line: { color: COL.mb, width: 2 } });
    es.push({ x: t, y: err(p.zmp, p.zmp_reference), name: multi ? `model − reference — ${p.engine}` : "model − reference", line: { color: COL.model, width: 1.5 } });
    S.runs.slice(1).forEach((r, k) => es.push({ x: r.pattern.t, y: err(r.pattern.zmp, r.pattern.zmp_reference), name: `model − reference — ${r.engine}`, line: { color: OTHERS[k % OTHERS.length], width: 1.5, dash: "dot" } }));
    for (const s of es) { s.type = "scatter"; s.mode = "lines"; s.hovertemplate = "%{y:.1f} mm"; }
    Plotly.react("plot-error", es, baseLayout("ZMP error |zmp − zmp_ref|", "error [mm]"), CONFIG("zmp-error"));
    drawTop(p, cop);
    metricsTable();
    verdict(p);
    for (const el of document.querySelectorAll(".sim-only")) el.hidden = !cop;
    moveCursors(S.clock.t);
  }

  function clearPlots() {
    if (!hasPlotly) return;
    for (const id of [...TIME_PLOTS, "plot-top"]) Plotly.react(id, [], $(id).layout || {}, CONFIG(id));
    for (const c of document.querySelectorAll("#plots .cursor")) c.hidden = true;
  }

  function soleCorners(f, sole) {
    const cy = f.side === "left" ? sole.center_y : -sole.center_y;
    const c = Math.cos(f.yaw || 0), s = Math.sin(f.yaw || 0), hl = sole.length / 2, hw = sole.width / 2;
    return [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw], [hl, hw]].map(([dx, dy]) => {
      const lx = sole.center_x + dx, ly = cy + dy;
      return [f.x + c * lx - s * ly, f.y + s * lx + c * ly];
    });
  }
  function drawTop(p, cop) {
    const sole = soleOf(p.robot), tr = [];
    for (const side of ["left", "right"]) {
      const X = [], Y = [];
      p.footsteps.forEach((f) => { if (f.side !== side) return; for (const [a, b] of soleCorners(f, sole)) { X.push(a); Y.push(b); } X.push(null); Y.push(null); });
      tr.push({ x: X, y: Y, name: side + " soles", fill: "toself", line: { color: side === "left" ? COL.left : COL.right, width: 1.5 }, hoverinfo: "skip" });
    }
    const X = [], Y = [];
    for (const sp of p.support_polygons || []) { for (const [a, b] of sp.vertices) { X.push(a); Y.push(b); } X.push(sp.vertices[0][0], null); Y.push(sp.vertices[0][1], null); }
    tr.push({ x: X, y: Y, name: "support polygons", line: { color: "rgba(60,60,60,0.35)", width: 1 }, hoverinfo: "skip" });
    tr.push({ x: col(p.com, 0), y: col(p.com, 1), name: "CoM", line: { color: COL.com, width: 1, dash: "dash" } });
    if (p.zmp_multibody) tr.push({ x: col(p.zmp_multibody, 0), y: col(p.zmp_multibody, 1), name: "ZMP multi-body", line: { color: COL.mb, width: 1.5 } });
    if (cop) tr.push({ x: col(cop, 0), y: col(cop, 1), name: "CoP (simulated)", line: { color: COL.cop, width: 1.5 } });
    tr.push({ x: col(p.zmp, 0), y: col(p.zmp, 1), name: "ZMP model", line: { color: COL.model, width: 2 } });
    tr.push({ x: col(p.zmp_reference, 0), y: col(p.zmp_reference, 1), name: "ZMP reference", line: { color: COL.ref, width: 2, dash: "dash" } });
    for (const s of tr) { s.type = "scatter"; s.mode = "lines"; if (!s.hoverinfo) s.hovertemplate = "(%{x:.3f}, %{y:.3f}) m"; }
    const lay = baseLayout("top view: footsteps, support polygons, ZMP paths", "y [m]");
    lay.xaxis = { title: { text: "x [m]", standoff: 4 } }; lay.yaxis = { title: { text: "y [m]", standoff: 4 }, scaleanchor: "x", scaleratio: 1 };
    lay.hovermode = "closest";
    Plotly.react("plot-top", tr, lay, CONFIG("top"));
  }

  // the time cursor: an overlay on each plot placed with the plot's own axis (no plotly redraw per frame)
  function placeCursor(id, t) {
    const gd = $(id), fl = gd && gd._fullLayout, cur = gd && gd.parentElement.querySelector(".cursor");
    if (!fl || !fl.xaxis || !fl._size || !cur) return;
    const x = fl._size.l + fl.xaxis.l2p(t);
    cur.style.left = x.toFixed(1) + "px"; cur.style.top = fl._size.t + "px"; cur.style.height = fl._size.h + "px";
    cur.hidden = !(x >= fl._size.l - 0.5 && x <= fl._size.l + fl._size.w + 0.5);
    cur.dataset.t = t.toFixed(4);
  }
  function placeDot(t) {
    const gd = $("plot-top"), fl = gd && gd._fullLayout, dot = gd && gd.parentElement.querySelector(".cursor");
    if (!fl || !fl.xaxis || !fl.yaxis || !fl._size || !dot || !S.runs.length) return;
    const p = S.runs[0].pattern;
    let k = Math.round(t / (p.sampling_period || 0.005)); k = Math.max(0, Math.min(p.t.length - 1, k));
    const c = p.com[k];
    dot.style.left = (fl._size.l + fl.xaxis.l2p(c[0])).toFixed(1) + "px";
    dot.style.top = (fl._size.t + fl.yaxis.l2p(c[1])).toFixed(1) + "px";
    dot.hidden = false; dot.dataset.t = t.toFixed(4);
  }
  function moveCursors(t) {
    if (!hasPlotly || !S.runs.length) return;
    for (const id of TIME_PLOTS) placeCursor(id, t);
    placeDot(t);
  }

  // ------------------------------------------------------------------ results: metrics, verdict, exports

  const METRICS = [
    ["zmp_error_max", "model ZMP error, max", 1e3, "mm", 1], ["zmp_error_rms", "model ZMP error, RMS", 1e3, "mm", 1],
    ["multibody_zmp_error_max", "multi-body ZMP error, max", 1e3, "mm", 1], ["multibody_zmp_error_rms", "multi-body ZMP error, RMS", 1e3, "mm", 1],
    ["support_margin_min", "support margin, min (model ZMP)", 1e3, "mm", 1], ["multibody_support_margin_min", "support margin, min (multi-body ZMP)", 1e3, "mm", 1],
    ["compute_seconds", "engine compute time", 1e3, "ms", 0], ["ik_seconds", "whole-body IK time", 1e3, "ms", 0], ["multibody_seconds", "multi-body ZMP time", 1e3, "ms", 0],
  ];
  const SIM = [["cop_error_max", "measured CoP error, max", 1e3, "mm", 1], ["cop_error_rms", "measured CoP error, RMS", 1e3, "mm", 1]];
  function metricsTable() {
    const tbl = $("metrics"), head = tbl.querySelector("thead tr"), tb = tbl.querySelector("tbody");
    head.innerHTML = "<th>metric</th>" + S.runs.map((r) => `<th>${r.engine}</th>`).join("");
    tb.innerHTML = "";
    const row = (label, vals) => {
      if (vals.every((v) => v === null)) return;
      const tr = document.createElement("tr");
      const a = document.createElement("td"); a.textContent = label; tr.appendChild(a);
      for (const v of vals) { const b = document.createElement("td"); b.className = "num"; b.textContent = v === null ? "—" : v; tr.appendChild(b); }
      tb.appendChild(tr);
    };
    const fmt = (v, s, u, d) => (fin(v) ? `${(v * s).toFixed(d)} ${u}` : null);
    row("duration", S.runs.map((r) => `${r.pattern.t[r.pattern.t.length - 1].toFixed(2)} s`));
    row("samples", S.runs.map((r) => `${r.pattern.t.length} at ${Math.round(1000 * (r.pattern.sampling_period || 0.005))} ms`));
    row("footsteps", S.runs.map((r) => String(r.pattern.footsteps.length)));
    for (const [k, label, s, u, d] of METRICS) row(label, S.runs.map((r) => fmt((r.pattern.metrics || {})[k], s, u, d)));
    for (const [k, label, s, u, d] of SIM) row(label, S.runs.map((r) => fmt((r.pattern.simulation || {})[k], s, u, d)));
  }
  function verdictOf(sim) {
    const v = sim.verdict || (sim.walked ? "walked" : "fell");
    if (v === "walked") return [v, "Simulation: walked"];
    if (v === "drifted") return [v, `Simulation: drifted — ${sim.drift_reason || ""}`];
    return ["fell", `Simulation: fell${fin(sim.fall_time) ? ` at ${sim.fall_time.toFixed(2)} s` : ""} — ${sim.fall_reason || ""}`];
  }
  function verdict(p) {
    const el = $("verdict");
    if (!p.simulation) { el.hidden = true; el.className = "verdict"; return; }
    const [cls, text] = verdictOf(p.simulation);
    el.className = "verdict " + cls; el.textContent = text; el.hidden = false; el.dataset.verdict = cls;
  }
  function setExports(job, joints) {
    const base = `${API}/jobs/${job}/result?format=`;
    for (const [id, fmt, ext] of [["dl-json", "json", ".json"], ["dl-csv", "csv", ".csv"], ["dl-joints", "joints.csv", ".joints.csv"], ["dl-mcap", "mcap", ".mcap"]]) {
      const a = $(id); a.href = base + encodeURIComponent(fmt); a.download = `quadgait-${job}${ext}`;
    }
    $("dl-joints").hidden = !joints;  // the page's copy leaves the joints out (exclude=joints): the request says
    $("exports").hidden = false;
  }

  // ------------------------------------------------------------------ wiring

  form.addEventListener("submit", (ev) => { ev.preventDefault(); compute(); });
  for (const el of form.querySelectorAll("#walk-fields input")) el.addEventListener("input", () => { form.querySelector("input[name=source][value=walk]").checked = true; });
  for (const el of form.querySelectorAll("input.num")) el.addEventListener("input", () => checkField(el));
  $("robot").addEventListener("change", () => robotInfo($("robot").value));
  $("fs-add").addEventListener("click", addStep);
  $("fs-export").addEventListener("click", () => download("footsteps.json", JSON.stringify({ footsteps: S.footsteps }, null, 2)));
  $("fs-import").addEventListener("change", async (ev) => {
    const file = ev.target.files[0]; if (!file) return;
    try { S.footsteps = footstepsOf(JSON.parse(await file.text())); tableEdited(); renderTable(); clearErrors(); statusEl.textContent = `${S.footsteps.length} footsteps imported from ${file.name}`; }
    catch (e) { showError(`Import ${file.name}: ${e.message || e}`); }
    ev.target.value = "";
  });
  $("play").addEventListener("click", () => setPlaying(!S.clock.playing));
  $("time").addEventListener("input", () => seek(Number($("time").value)));
  $("speed").addEventListener("change", () => { S.clock.speed = Number($("speed").value); sendView({ speed: S.clock.speed }); });
  for (const id of ["follow", "labels", "planned", "simulated"]) $(id).addEventListener("change", () => sendView({ [id]: $(id).checked }));
  for (const id of TIME_PLOTS) {
    const gd = $(id);
    if (hasPlotly) {
      Plotly.newPlot(gd, [], baseLayout({ "plot-zmp-x": "ZMP x over time", "plot-zmp-y": "ZMP y over time", "plot-error": "ZMP error" }[id], ""), CONFIG(id));
      gd.on("plotly_click", (d) => { if (d.points && d.points.length) seek(Number(d.points[0].x)); });
      gd.on("plotly_relayout", () => placeCursor(id, S.clock.t));  // zoomed, panned: the cursor stays at its time
    }
  }
  if (hasPlotly) {
    Plotly.newPlot("plot-top", [], { title: { text: "top view", font: { size: 13 } }, margin: { l: 56, r: 10, t: 30, b: 38 } }, CONFIG("top"));
    $("plot-top").on("plotly_relayout", () => placeDot(S.clock.t));
  }
  // viser lays its page out for a phone below 577 px (its panel a bottom sheet over the view, always opened
  // and not closable from the service): a narrower view gets viser's page at VIEW_MIN_PX, scaled to fit,
  // where its panel is a window the service minimizes (app.viewer.gui)
  const VIEW_MIN_PX = 600;
  function fitViewer() {
    const frame = $("viewer"), box = frame.parentElement, w = box.clientWidth, h = box.clientHeight;
    const s = w > 0 && w < VIEW_MIN_PX ? w / VIEW_MIN_PX : 1;
    frame.style.width = s < 1 ? VIEW_MIN_PX + "px" : "";
    frame.style.height = s < 1 ? h / s + "px" : "";
    frame.style.transform = s < 1 ? `scale(${s})` : "";
    frame.style.transformOrigin = s < 1 ? "0 0" : "";
    frame.dataset.scale = String(s);
  }
  fitViewer();
  window.addEventListener("resize", () => { fitViewer(); setTimeout(() => moveCursors(S.clock.t), 150); });
  requestAnimationFrame(tick);
  const render = (p) => { S.runs = [{ engine: p.engine, job: null, pattern: p }]; drawAll(); };
  window.quadgait = { compute, seek, setPlaying, drawAll, render, session: SESSION, state: S, get pattern() { return S.runs.length ? S.runs[0].pattern : null; } };
  Promise.all([loadRobots(), loadEngines()]).then(() => { document.body.dataset.ready = "1"; });
  setupViewer();
})();
