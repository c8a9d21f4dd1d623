// The drawing page of periodic-ds: pointer input, job polling, figure drawing and rollout animation.
// Plain JS, no build step. The server computes every number (fits, grids, rollouts); this file draws them.
"use strict";
(() => {
  const canvas = document.getElementById("plot");
  const ctx = canvas.getContext("2d");
  const layer = document.createElement("canvas");  // the static figure (contours, field, loop), redrawn on change
  layer.width = canvas.width;
  layer.height = canvas.height;
  const lctx = layer.getContext("2d");
  const $ = (id) => document.getElementById(id);
  const M = { left: 64, right: 16, top: 14, bottom: 52 };
  const COLORS = { stroke: "#f0a04b", demo: "#111", level: "#c62828", contour: "#8a93a0", arrow: "#3b6ea8",
                   start: "#2e7d32" };
  const ROLLOUT_COLORS = ["#2e7d32", "#6a1b9a", "#00838f", "#ad1457", "#5d4037", "#283593"];
  const DRAWING_BOX = [[0, 1], [0, 1]];

  const S = {
    mode: "draw", view: DRAWING_BOX, units: "canvas units", stroke: [], lastStroke: null, drawing: false,
    job: null, model: null, scene: null, sceneOffset: [0, 0], offset: [0, 0], drag: null,
    starts: [], rollouts: [], seq: 0, pollTimer: null, counts: { contours: 0, arrows: 0 },
  };

  // ------------------------------------------------------------------ coordinates
  function box() {
    return { x: M.left, y: M.top, w: canvas.width - M.left - M.right, h: canvas.height - M.top - M.bottom };
  }
  function toPx(p, shift) {
    const b = box(), v = S.view, dx = shift ? shift[0] : 0, dy = shift ? shift[1] : 0;
    return [b.x + (p[0] + dx - v[0][0]) / (v[0][1] - v[0][0]) * b.w,
            b.y + (v[1][1] - p[1] - dy) / (v[1][1] - v[1][0]) * b.h];
  }
  function eventPoint(e) {
    const r = canvas.getBoundingClientRect(), b = box(), v = S.view;
    const px = (e.clientX - r.left) * canvas.width / r.width, py = (e.clientY - r.top) * canvas.height / r.height;
    return [v[0][0] + (px - b.x) / b.w * (v[0][1] - v[0][0]), v[1][1] - (py - b.y) / b.h * (v[1][1] - v[1][0])];
  }
  const fmt = (x) => (Math.abs(x) < 1e-12 ? "0" : Number(x.toPrecision(3)).toString());

  function niceTicks(lo, hi) {
    const raw = (hi - lo) / 6, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw);
    const out = [];
    for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9 * step; t += step) out.push(Math.round(t / step) * step);
    return out;
  }

  // ------------------------------------------------------------------ the static layer
  function polyline(c, pts, shift) {
    if (!pts.length) return;
    c.beginPath();
    const p0 = toPx(pts[0], shift);
    c.moveTo(p0[0], p0[1]);
    for (let i = 1; i < pts.length; i++) { const p = toPx(pts[i], shift); c.lineTo(p[0], p[1]); }
    c.stroke();
  }

  function drawAxes(c) {
    const b = box(), v = S.view;
    c.save();
    c.strokeStyle = "#9aa3ae"; c.lineWidth = 1; c.fillStyle = "#333"; c.font = "12px system-ui, sans-serif";
    c.strokeRect(b.x, b.y, b.w, b.h);
    c.textAlign = "center"; c.textBaseline = "top";
    for (const t of niceTicks(v[0][0], v[0][1])) {
      const x = toPx([t, v[1][0]])[0];
      c.beginPath(); c.moveTo(x, b.y + b.h); c.lineTo(x, b.y + b.h + 5); c.stroke();
      c.fillText(fmt(t), x, b.y + b.h + 7);
    }
    c.textAlign = "right"; c.textBaseline = "middle";
    for (const t of niceTicks(v[1][0], v[1][1])) {
      const y = toPx([v[0][0], t])[1];
      c.beginPath(); c.moveTo(b.x - 5, y); c.lineTo(b.x, y); c.stroke();
      c.fillText(fmt(t), b.x - 7, y);
    }
    c.font = "13px system-ui, sans-serif"; c.textAlign = "center"; c.textBaseline = "alphabetic";
    c.fillText(`x (${S.units})`, b.x + b.w / 2, canvas.height - 10);
    c.translate(16, b.y + b.h / 2); c.rotate(-Math.PI / 2);
    c.fillText(`y (${S.units}, up)`, 0, 0);
    c.restore();
  }

  function drawArrow(c, x, y, ux, uy, len) {
    const a = Math.atan2(uy, ux), hx = x + len * Math.cos(a), hy = y + len * Math.sin(a), h = Math.min(5, 0.45 * len);
    c.beginPath(); c.moveTo(x, y); c.lineTo(hx, hy);
    c.moveTo(hx, hy); c.lineTo(hx - h * Math.cos(a - 0.45), hy - h * Math.sin(a - 0.45));
    c.moveTo(hx, hy); c.lineTo(hx - h * Math.cos(a + 0.45), hy - h * Math.sin(a + 0.45));
    c.stroke();
  }

  function renderLayer() {
    const c = lctx, b = box();
    c.setTransform(1, 0, 0, 1, 0, 0);
    c.fillStyle = "#fff"; c.fillRect(0, 0, layer.width, layer.height);
    c.save();
    c.beginPath(); c.rect(b.x, b.y, b.w, b.h); c.clip();
    let contours = 0, arrows = 0;
    const sc = S.scene;
    if (sc) {
      const shift = [S.offset[0] - S.sceneOffset[0], S.offset[1] - S.sceneOffset[1]];
      c.lineJoin = "round";
      for (const level of sc.contours) {
        const isLoop = Math.abs(level.relative - 1) < 1e-9;
        if (isLoop) continue;
        c.strokeStyle = COLORS.contour; c.lineWidth = 1; c.setLineDash([]);
        for (const line of level.lines) { polyline(c, line, shift); contours++; }
      }
      // the velocity field: arrow length ∝ speed, the fastest arrow about one grid cell
      const n = Math.round(Math.sqrt(sc.field.points.length)), cell = b.w / Math.max(n, 1);
      let vmax = 0;
      for (const v of sc.field.velocity) vmax = Math.max(vmax, Math.hypot(v[0], v[1]));
      c.strokeStyle = COLORS.arrow; c.lineWidth = 1.2; c.globalAlpha = 0.8;
      sc.field.points.forEach((p, i) => {
        const v = sc.field.velocity[i], s = Math.hypot(v[0], v[1]);
        if (!(vmax > 0) || !(s > 0)) return;
        const q = toPx(p, shift);
        drawArrow(c, q[0], q[1], v[0], -v[1], Math.max(2, 0.85 * cell * s / vmax));
        arrows++;
      });
      c.globalAlpha = 1;
      const loop = sc.contours.find((l) => Math.abs(l.relative - 1) < 1e-9);
      c.strokeStyle = COLORS.level; c.lineWidth = 3.5;
      if (loop) for (const line of loop.lines) { polyline(c, line, shift); contours++; }
      c.strokeStyle = COLORS.demo; c.lineWidth = 1.6; c.setLineDash([6, 4]);
      polyline(c, sc.demonstration, shift);
      c.setLineDash([]);
      const cx = toPx(sc.center, shift);
      c.strokeStyle = "#000"; c.lineWidth = 2.2;
      c.beginPath(); c.moveTo(cx[0] - 7, cx[1]); c.lineTo(cx[0] + 7, cx[1]);
      c.moveTo(cx[0], cx[1] - 7); c.lineTo(cx[0], cx[1] + 7); c.stroke();
    }
    if (S.stroke.length) {
      c.strokeStyle = COLORS.stroke; c.lineWidth = 3; c.globalAlpha = sc ? 0.55 : 1; c.lineCap = "round";
      polyline(c, S.stroke);
      c.globalAlpha = 1;
    }
    c.restore();
    drawAxes(c);
    S.counts = { contours, arrows };
    canvas.dataset.contours = String(contours);
    canvas.dataset.arrows = String(arrows);
    canvas.dataset.loopPoints = String(sc ? sc.demonstration.length : 0);
    canvas.dataset.strokePoints = String(S.stroke.length);
    canvas.dataset.offset = `${S.offset[0]},${S.offset[1]}`;
  }

  // ------------------------------------------------------------------ the animation (rollouts in real time)
  function frame(now) {
    ctx.drawImage(layer, 0, 0);
    const b = box();
    ctx.save();
    ctx.beginPath(); ctx.rect(b.x, b.y, b.w, b.h); ctx.clip();
    let points = 0;
    S.starts.forEach((p, i) => {
      const color = ROLLOUT_COLORS[i % ROLLOUT_COLORS.length];
      const r = S.rollouts[i];
      if (r && r.path.length) {
        const shift = [S.offset[0] - r.offset[0], S.offset[1] - r.offset[1]];  // dragging: shown moved until recomputed
        const n = r.path.length, k = Math.floor((now - r.t0) / 1000 / r.dt);
        const shown = Math.max(1, Math.min(n, k + 1));
        points += shown;
        ctx.strokeStyle = color; ctx.lineWidth = 2.2; ctx.globalAlpha = S.drag ? 0.35 : 0.9; ctx.lineJoin = "round";
        polyline(ctx, r.path.slice(0, shown), shift);
        // after the rollout's end the dot keeps going round its last lap: the settled motion, in real time
        let head = shown - 1;
        if (k >= n) {
          const lap = Math.max(2, Math.min(n - 1, Math.round(r.period / r.dt)));
          head = n - 1 - lap + ((k - n) % lap);
        }
        const q = toPx(r.path[head], shift);
        ctx.globalAlpha = 1; ctx.fillStyle = color;
        ctx.beginPath(); ctx.arc(q[0], q[1], 5.5, 0, 2 * Math.PI); ctx.fill();
      }
      const s = toPx(p);
      ctx.globalAlpha = 1; ctx.fillStyle = "#fff"; ctx.strokeStyle = color; ctx.lineWidth = 2.5;
      ctx.beginPath(); ctx.arc(s[0], s[1], 6, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    });
    ctx.restore();
    canvas.dataset.rollouts = String(S.rollouts.filter(Boolean).length);
    canvas.dataset.rolloutPoints = String(points);
    requestAnimationFrame(frame);
  }

  // ------------------------------------------------------------------ status, errors, verdict
  function setState(state, text) {
    canvas.dataset.state = state;
    $("status").dataset.state = state;
    if (text !== undefined) $("status").textContent = text;
  }
  function showError(message) {
    const el = $("error");
    if (!message) { el.hidden = true; el.textContent = ""; return; }
    el.hidden = false;
    el.textContent = message;
  }
  function showNotes(notes) {
    $("notes").textContent = notes && notes.length ? `Your stroke: ${notes.join("; ")}.` : "";
  }
  async function readError(resp) {
    try {
      const body = await resp.json();
      if (typeof body.detail === "string") return body.detail;
      return JSON.stringify(body.detail);
    } catch (e) {
      return `${resp.status} ${resp.statusText}`;
    }
  }

  function showVerify(report) {
    const tbody = $("verify").querySelector("tbody");
    tbody.textContent = "";
    const verdict = $("verdict");
    if (!report) { verdict.textContent = ""; verdict.className = "verdict"; return; }
    verdict.textContent = report.verdict;
    verdict.className = `verdict ${report.passed ? "ok" : "fail"}`;
    for (const check of report.checks) {
      const tr = document.createElement("tr");
      const cells = [check.name, check.passed ? "ok" : "FAIL", check.message];
      cells.forEach((text, j) => {
        const td = document.createElement("td");
        td.textContent = text;
        if (j === 1) td.className = check.passed ? "ok" : "fail";
        tr.appendChild(td);
      });
      tbody.appendChild(tr);
    }
  }

  function updateDownload() {
    const a = $("download");
    if (!S.model) { a.classList.add("disabled"); a.setAttribute("aria-disabled", "true"); a.href = "#"; return; }
    a.classList.remove("disabled");
    a.setAttribute("aria-disabled", "false");
    a.href = `/api/models/${S.model}/download?dx=${S.offset[0]}&dy=${S.offset[1]}`;
    $("offset-text").textContent = `Offset of the skill: (${fmt(S.offset[0])}, ${fmt(S.offset[1])}) ${S.units}`;
    $("reset-offset").disabled = !(S.offset[0] || S.offset[1]);
  }

  // ------------------------------------------------------------------ fitting
  function resetModel() {
    S.model = null; S.scene = null; S.rollouts = []; S.starts = []; S.offset = [0, 0]; S.sceneOffset = [0, 0];
    canvas.dataset.model = "";
    showVerify(null);
    $("figure-title").textContent = "Your loop";
    updateDownload();
  }

  async function submit(request) {
    showError("");
    if (S.pollTimer) clearTimeout(S.pollTimer);
    setState("fitting", "Sending…");
    let resp;
    try {
      resp = await fetch(request.url, request.init);
    } catch (e) {
      setState("error", "The server cannot be reached.");
      showError(`The server cannot be reached (${e}). Is "periodic-ds app" still running?`);
      return;
    }
    if (!resp.ok) {
      const message = await readError(resp);
      if (resp.status === 429 || resp.status === 503) {  // the queue is full, or the server is stopping
        const wait = Number(resp.headers.get("Retry-After")) || 30;
        canvas.dataset.busy = String(wait);
        setState("error", `Not fitted: the server is busy. Try again in about ${wait} s (press “Fit the stroke again”).`);
      } else if (resp.status === 401) {
        setState("error", "Not fitted: this page needs its token.");
      } else {
        setState("error", "Not fitted: see the message below.");
      }
      showError(message);
      return;
    }
    canvas.dataset.busy = "";
    const body = await resp.json();
    S.job = body.id;
    showNotes(body.notes);
    $("progress").hidden = false;
    $("progress").value = 0;
    poll(body.id);
  }

  function fitStroke(points) {
    S.lastStroke = points;
    $("refit").disabled = false;
    submit({ url: "/api/fit", init: { method: "POST", headers: { "Content-Type": "application/json" },
             body: JSON.stringify({ points, preset: $("quick").checked ? "quick" : "full" }) } });
  }

  async function poll(jobId) {
    if (jobId !== S.job) return;
    let status;
    try {
      const resp = await fetch(`/api/jobs/${jobId}`);
      if (!resp.ok) { setState("error", "Not fitted."); showError(await readError(resp)); $("progress").hidden = true; return; }
      status = await resp.json();
    } catch (e) {
      S.pollTimer = setTimeout(() => poll(jobId), 1000);
      return;
    }
    if (jobId !== S.job) return;
    if (status.state === "done") { $("progress").hidden = true; fitted(status); return; }
    if (status.state === "error") {
      $("progress").hidden = true;
      setState("error", `Not fitted (after ${status.elapsed} s): see the message below.`);
      showError(status.error);
      return;
    }
    const stage = status.stage || "waiting for the fitting process to start";
    const pct = /(\d+)%/.exec(stage);
    if (pct) $("progress").value = Number(pct[1]);
    setState("fitting", `Fitting… ${status.elapsed.toFixed(0)} s (${status.preset} fit): ${stage}`);
    S.pollTimer = setTimeout(() => poll(jobId), 500);
  }

  async function fitted(status) {
    const result = status.result;
    S.model = result.model;
    canvas.dataset.model = S.model;
    S.view = result.view;
    S.units = (S.view[0][0] === 0 && S.view[0][1] === 1 && S.view[1][0] === 0 && S.view[1][1] === 1)
      ? "canvas units" : "file units";
    S.stroke = result.stroke;
    S.offset = [0, 0];
    await loadScene();
    showVerify(result.verify);
    const warn = result.warnings && result.warnings.length ? ` Warnings: ${result.warnings.join(" ")}` : "";
    setState("done", `Fitted in ${result.fit_seconds.toFixed(1)} s (${status.preset} fit, ${result.energy} energy), ` +
             `verified in ${result.verify_seconds.toFixed(1)} s; one lap takes ${result.period.toFixed(2)} s. ` +
             "Click to drop start points." + warn);
    $("figure-title").textContent = `Learned energy V, velocity field and rollouts — verify ${result.verify.passed ? "PASSED" : "FAILED"}`;
    document.querySelector('input[name="mode"][value="start"]').checked = true;
    setMode("start");
    updateDownload();
    if (S.starts.length) requestRollouts(S.starts.map((_, i) => i));
  }

  async function loadScene() {
    if (!S.model) return;
    const offset = S.offset.slice();
    const resp = await fetch(`/api/models/${S.model}/scene?dx=${offset[0]}&dy=${offset[1]}`);
    if (!resp.ok) { showError(await readError(resp)); return; }
    const sc = await resp.json();
    S.scene = sc;
    S.sceneOffset = offset;
    renderLayer();
  }

  async function requestRollouts(indices) {
    if (!S.model || !indices.length) return;
    const seq = ++S.seq, offset = S.offset.slice();
    const starts = indices.map((i) => S.starts[i]);
    const resp = await fetch(`/api/models/${S.model}/rollout`, { method: "POST",
      headers: { "Content-Type": "application/json" }, body: JSON.stringify({ starts, offset }) });
    if (!resp.ok) { showError(await readError(resp)); return; }
    const body = await resp.json();
    if (indices.length > 1 && seq !== S.seq) return;  // a newer full request (after a drag) supersedes this one
    const t0 = performance.now();
    indices.forEach((i, j) => {
      S.rollouts[i] = { path: body.paths[j], dt: body.dt, period: body.period, offset: body.offset, t0 };
    });
  }

  // ------------------------------------------------------------------ pointer input (mouse, pen, touch)
  function setMode(mode) {
    S.mode = mode;
    canvas.dataset.mode = mode;
  }
  document.querySelectorAll('input[name="mode"]').forEach((el) => el.addEventListener("change", () => setMode(el.value)));

  canvas.addEventListener("pointerdown", (e) => {
    if (e.pointerType === "mouse" && e.button !== 0) return;
    e.preventDefault();
    canvas.setPointerCapture(e.pointerId);
    const p = eventPoint(e);
    if (S.mode === "draw") {
      if (S.pollTimer) clearTimeout(S.pollTimer);
      S.job = null;
      resetModel();
      S.view = DRAWING_BOX; S.units = "canvas units";
      S.drawing = true;
      S.stroke = [[p[0], p[1], e.timeStamp]];
      showError(""); showNotes(null);
      setState("drawing", "Drawing… lift to fit (end where you started).");
      renderLayer();
    } else if (!S.model) {
      showError("Fit a loop first: choose “Draw a loop” and draw a closed loop, or upload a CSV.");
    } else if (S.mode === "start") {
      const v = S.view;
      if (p[0] < v[0][0] || p[0] > v[0][1] || p[1] < v[1][0] || p[1] > v[1][1]) return;  // a click on the axes
      S.starts.push(p);
      requestRollouts([S.starts.length - 1]);
    } else if (S.mode === "drag") {
      S.drag = { from: p, offset: S.offset.slice() };
      canvas.style.cursor = "grabbing";
    }
  });

  canvas.addEventListener("pointermove", (e) => {
    if (S.drawing) {
      const events = typeof e.getCoalescedEvents === "function" ? e.getCoalescedEvents() : [];
      for (const ev of events.length ? events : [e]) {
        const p = eventPoint(ev);
        S.stroke.push([p[0], p[1], ev.timeStamp]);
      }
      renderLayer();
    } else if (S.drag) {
      const p = eventPoint(e);
      S.offset = [S.drag.offset[0] + p[0] - S.drag.from[0], S.drag.offset[1] + p[1] - S.drag.from[1]];
      renderLayer();  // instant: the picture is moved here, the server's moved system follows on release
      updateDownload();
    }
  });

  function endPointer(e) {
    if (S.drawing) {
      S.drawing = false;
      const p = eventPoint(e);
      S.stroke.push([p[0], p[1], e.timeStamp]);
      renderLayer();
      fitStroke(S.stroke.map((q) => q.slice()));
    } else if (S.drag) {
      S.drag = null;
      canvas.style.cursor = "";
      updateDownload();
      loadScene();
      requestRollouts(S.starts.map((_, i) => i));
    }
  }
  canvas.addEventListener("pointerup", endPointer);
  canvas.addEventListener("pointercancel", endPointer);

  // ------------------------------------------------------------------ buttons
  $("refit").addEventListener("click", () => { if (S.lastStroke) { resetModel(); fitStroke(S.lastStroke); } });
  $("file").addEventListener("change", () => {
    const file = $("file").files[0];
    if (!file) return;
    resetModel();
    S.stroke = [];
    const form = new FormData();
    form.append("file", file);
    form.append("preset", $("quick").checked ? "quick" : "full");
    submit({ url: "/api/fit-file", init: { method: "POST", body: form } });
    $("file").value = "";
  });
  $("clear-starts").addEventListener("click", () => { S.starts = []; S.rollouts = []; });
  $("reset-offset").addEventListener("click", () => {
    S.offset = [0, 0];
    renderLayer(); updateDownload(); loadScene();
    requestRollouts(S.starts.map((_, i) => i));
  });

  renderLayer();
  updateDownload();
  requestAnimationFrame(frame);
})();
