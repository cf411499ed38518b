// clusterspace pilot station page. Plain JS, no build step, no network beyond this server.
// Map convention: ENU, up on screen is north (+y), angles counter-clockwise from east.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const DEG = 180 / Math.PI;
  const COLORS = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#be185d",
                  "#4d7c0f"];
  const TRAIL = 800;        // points kept per robot trail
  const PLOT_SECONDS = 30;  // time window of the variable plots
  const token = new URLSearchParams(location.search).get("token");

  const S = {               // everything the page knows; exposed as window.__pilot for tests
    ws: null, connected: false, init: null, state: null, latency: null, seq: 0,
    mode: null, trails: [], hist: [], view: null, drawn: null, keys: new Set(),
    pad: { connected: false, id: "", mustRelease: false }, lastInput: null, dirty: new Set(),
    errors: [], ticksSeen: [], me: null, inControl: false, controller: null,
  };
  window.__pilot = S;
  // Hooks for page parts in their own files (voice.js): send a message, hear every message.
  S.send = (obj) => send(obj);
  S.listeners = [];

  // ------------------------------------------------------------------ messages
  function note(text, cls = "info") {
    const box = $("messages");
    const div = document.createElement("div");
    div.className = cls;
    div.textContent = text;
    box.prepend(div);
    while (box.childNodes.length > 4) box.lastChild.remove();
  }
  function send(obj) {
    if (S.ws && S.ws.readyState === WebSocket.OPEN) { S.ws.send(JSON.stringify(obj)); return true; }
    return false;
  }

  // ------------------------------------------------------------------ connection
  function connect() {
    const url = new URL("ws", location.href);
    url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    url.search = token ? "?token=" + encodeURIComponent(token) : "";
    const ws = new WebSocket(url);
    S.ws = ws;
    ws.onopen = () => { S.connected = true; linkUi(); note("connected"); };
    ws.onclose = () => {
      S.connected = false; linkUi();
      if (!S.closing) setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => {
      let m;
      try { m = JSON.parse(ev.data); } catch (e) { return; }
      if (m.type === "init") onInit(m);
      else if (m.type === "state") onState(m);
      else if (m.type === "pong") S.latency = performance.now() - m.t;
      else if (m.type === "error") { S.errors.push(m); note("error: " + m.message, "err"); }
      else if (m.type === "ack") onAck(m);
      for (const f of S.listeners) { try { f(m); } catch (e) { console.error(e); } }
    };
  }

  function onInit(m) {
    S.init = m;
    S.me = m.client;  // this page's client id: "state.controller" names the page in control
    S.trails = Array.from({ length: m.n }, () => []);
    S.hist = [];
    $("scenario").textContent = `${m.scenario} · ${m.cluster} (${m.n} robots)`;
    buildSetpointForm(m);
    buildPlots(m);
    sideSetup(m);
  }

  function onAck(m) {
    if (m.of === "setpoint") {
      S.dirty.clear();
      document.querySelectorAll("#setpoints input").forEach((el) => el.classList.remove("dirty"));
      note("setpoints applied");
    } else if (m.of === "estop") note("E-STOP latched: the page in control presses Reset", "err");
    else if (m.of === "reset") note("e-stop reset: the robots stay held until you start them again");
    else if (m.of === "take_control") note("you are in control: nothing moves until you start");
  }

  // ------------------------------------------------------------------ state
  function onState(st) {
    const first = !S.state;
    S.state = st;
    S.mode = st.mode;
    S.ticksSeen.push(performance.now());
    if (S.ticksSeen.length > 30) S.ticksSeen.shift();
    const R = st.R_true || st.R_hat;
    if (R && S.init) {
      for (let i = 0; i < S.init.n; i++) {
        const tr = S.trails[i];
        tr.push([px(R, i), py(R, i), pz(R, i)]);
        if (tr.length > TRAIL) tr.shift();
      }
    }
    S.hist.push({ t: st.t, hat: st.C_hat, tru: st.C_true, des: st.C_des });
    while (S.hist.length && st.t - S.hist[0].t > PLOT_SECONDS) S.hist.shift();
    if (first) { fitView(); loadSetpoints(); }
    controlUi(st);
    statusUi(st);
  }

  // ------------------------------------------------------------------ who controls
  function controlUi(st) {
    const was = S.inControl, mine = S.me != null && st.controller === S.me;
    S.inControl = mine;
    S.controller = st.controller;
    if (was && !mine) {
      S.keys.clear();
      note(`${st.controller_label || "another page"} took control: this page is now a viewer`, "err");
    }
    const others = Math.max(0, (st.clients || 0) - 1);
    const count = `${st.clients} page${st.clients === 1 ? "" : "s"} connected`;
    const txt = $("control-text");
    txt.className = mine ? "mine" : (st.controller == null ? "nobody" : "");
    txt.textContent = mine
      ? `you are in control · ${others} viewer${others === 1 ? "" : "s"} · ${count}`
      : st.controller == null ? `nobody is in control · ${count}`
        : `viewer: ${st.controller_label} is in control · ${count}`;
    document.body.classList.toggle("viewer", !mine);
    $("take-control").hidden = mine || !$("take-confirm").hidden;
    if (mine) $("take-confirm").hidden = true;
  }
  function askTakeControl() {
    if (S.controller == null) { send({ type: "take_control" }); return; }  // nobody to take from
    $("take-confirm-text").textContent =
      `Take control from ${S.state ? S.state.controller_label : "the other page"}? It becomes a viewer and the robots stop.`;
    $("take-confirm").hidden = false;
    $("take-control").hidden = true;
  }
  function confirmTakeControl(yes) {
    $("take-confirm").hidden = true;
    $("take-control").hidden = S.inControl;
    if (yes) send({ type: "take_control" });
  }

  function statusUi(st) {
    const hold = $("hold");
    hold.textContent = st.held ? "HELD: " + st.reason + (st.hint ? " — " + st.hint : "") : "running";
    hold.classList.toggle("held", !!st.held);
    $("estop").classList.toggle("latched", !!st.estop);
    $("estop-banner").hidden = !st.estop;
    $("estop-banner-hint").textContent = S.inControl
      ? "Press Reset to clear the latch; the robots then stay held until you start them again."
      : `Only the page in control (${st.controller_label || "nobody yet"}) can reset it.`;
    $("banner-reset").hidden = !S.inControl;
    for (const b of document.querySelectorAll(".modes button"))
      b.classList.toggle("active", b.dataset.mode === st.mode);
    $("simtime").textContent = st.t.toFixed(1);
    $("traj-state").textContent = st.mode === "trajectory"
      ? `trajectory t=${(st.trajectory_t ?? 0).toFixed(1)} s · ${st.paused ? "paused" : "running"}`
      : "not in trajectory mode";
    loadSetpoints(true);
    updatePlotValues();
  }

  function linkUi() {
    $("link-dot").className = "dot " + (S.connected ? "up" : "down");
    $("link-text").textContent = S.connected ? "connected" : "offline";
    $("latency").textContent = S.latency == null ? "– ms" : S.latency.toFixed(0) + " ms";
    const t = S.ticksSeen;
    const rate = t.length > 2 ? (t.length - 1) * 1000 / (t[t.length - 1] - t[0]) : null;
    $("rate").textContent = rate == null ? "– Hz" : rate.toFixed(1) + " Hz";
  }

  // ------------------------------------------------------------------ setpoint form
  const isAngle = (i) => S.init.units[i] === "rad";
  function buildSetpointForm(m) {
    const form = $("setpoints");
    form.textContent = "";
    S.dirty.clear();
    m.vars.forEach((name, i) => {
      const lab = document.createElement("label");
      lab.textContent = name;
      lab.htmlFor = "sp-" + name;
      lab.title = m.docs[i] || m.kinds[i];
      const inp = document.createElement("input");
      inp.type = "number"; inp.step = "any"; inp.id = "sp-" + name; inp.name = name;
      const free = m.controlled && !m.controlled[i];
      if (free) {  // the scenario's controller leaves it free: nothing to set
        inp.disabled = true;
        inp.title = "uncontrolled in this scenario";
        lab.textContent = name + " (free)";
      }
      inp.addEventListener("input", () => { S.dirty.add(name); inp.classList.add("dirty"); });
      inp.addEventListener("keydown", (ev) => {
        if (ev.key === "Enter") { ev.preventDefault(); applySetpoints(); }
      });
      const unit = document.createElement("span");
      unit.className = "unit";
      unit.textContent = m.units[i] === "rad" ? "deg" : m.units[i];
      form.append(lab, inp, unit);
    });
  }
  function loadSetpoints(onlyClean = false) {
    if (!S.state || !S.init) return;
    S.init.vars.forEach((name, i) => {
      const el = $("sp-" + name);
      // the field being typed in is the operator's, the others follow the station
      if (onlyClean && (S.dirty.has(name) || el === document.activeElement)) return;
      const v = S.state.C_des[i];
      if (el && v != null) el.value = (isAngle(i) ? v * DEG : v).toFixed(isAngle(i) ? 2 : 3);
    });
    if (!onlyClean) {
      S.dirty.clear();
      document.querySelectorAll("#setpoints input").forEach((el) => el.classList.remove("dirty"));
    }
  }
  function applySetpoints() {
    const values = {};
    const names = S.dirty.size ? [...S.dirty]
      : S.init.vars.filter((_, i) => !S.init.controlled || S.init.controlled[i]);
    for (const name of names) {
      const i = S.init.vars.indexOf(name);
      const raw = $("sp-" + name).value.trim();
      const v = Number(raw);
      if (raw === "" || !Number.isFinite(v)) { note(`setpoint ${name}: not a number`, "err"); return; }
      values[name] = isAngle(i) ? v / DEG : v;
    }
    send({ type: "setpoint", values });
  }

  // ------------------------------------------------------------------ plots
  function buildPlots(m) {
    const box = $("plots");
    box.textContent = "";
    S.plots = m.vars.map((name, i) => {
      const div = document.createElement("div");
      const free = !!(m.controlled && !m.controlled[i]);
      div.className = free ? "plot free" : "plot";
      div.title = free ? "not regulated by this scenario's controller: no setpoint to track" : "";
      div.innerHTML = `<div class="hdr"><span>${name} <span class="unit">[${
        m.units[i] === "rad" ? "deg" : m.units[i]}]${m.controlled && !m.controlled[i] ? " free" : ""
        }</span></span><span class="val"></span></div>`;
      const cv = document.createElement("canvas");
      cv.id = "plot-" + name;
      div.append(cv);
      box.append(div);
      return { name, i, cv, val: div.querySelector(".val"), free };
    });
  }
  function updatePlotValues() {
    if (!S.plots || !S.state) return;
    for (const p of S.plots) {
      const k = isAngle(p.i) ? DEG : 1;
      const h = S.state.C_hat ? S.state.C_hat[p.i] : null, d = S.state.C_des[p.i];
      const hs = h == null ? "–" : (h * k).toFixed(2);
      p.val.textContent = p.free ? hs : `${hs} → ${d == null ? "–" : (d * k).toFixed(2)}`;
    }
  }
  function unwrapSeries(vals) {  // angles: unwrap so a plot does not jump at +-180 deg
    const out = []; let prev = null, off = 0;
    for (const v of vals) {
      if (v == null) { out.push(null); continue; }
      if (prev != null) {
        const d = v + off - prev;
        if (d > Math.PI) off -= 2 * Math.PI; else if (d < -Math.PI) off += 2 * Math.PI;
      }
      prev = v + off; out.push(prev);
    }
    return out;
  }
  function drawPlots() {
    if (!S.plots || !S.hist.length) return;
    const H = S.hist, t1 = H[H.length - 1].t, t0 = t1 - PLOT_SECONDS;
    for (const p of S.plots) {
      const cv = p.cv, ctx = cv.getContext("2d");
      const w = cv.clientWidth, h = cv.clientHeight, dpr = window.devicePixelRatio || 1;
      if (cv.width !== Math.round(w * dpr)) { cv.width = Math.round(w * dpr); cv.height = Math.round(h * dpr); }
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.clearRect(0, 0, w, h);
      const k = isAngle(p.i) ? DEG : 1;
      // Angles: unwrap the setpoint over time and draw each state within +-180 deg of it, so
      // neither the plot nor its range jumps at the wrap.
      const wrap = (a) => a - 2 * Math.PI * Math.round(a / (2 * Math.PI));
      // A free variable (diff-drive phi_i) has no setpoint: it is drawn about its own estimate.
      const desRaw = H.map((e) => (p.free ? (e.hat ? e.hat[p.i] : null) : e.des[p.i]));
      const des = isAngle(p.i) ? unwrapSeries(desRaw) : desRaw;
      const pick = (key) => H.map((e, j) => {
        const v = key === "des" ? des[j] : (e[key] ? e[key][p.i] : null);
        if (v == null) return null;
        return (isAngle(p.i) && key !== "des" && des[j] != null ? des[j] + wrap(v - des[j]) : v) * k;
      });
      const series = [["des", "#f59e0b", [5, 3]], ["hat", "#64748b", []], ["tru", "#2563eb", []]]
        .filter(([key]) => !(p.free && key === "des"))
        .map(([key, c, dash]) => ({ key, vals: pick(key), c, dash }));
      p.drawn = series.map((s) => s.key);
      let lo = Infinity, hi = -Infinity;
      for (const s of series) for (const v of s.vals) if (v != null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
      if (!Number.isFinite(lo)) continue;
      const pad = Math.max((hi - lo) * 0.1, isAngle(p.i) ? 1 : 0.05);
      lo -= pad; hi += pad;
      const X = (t) => ((t - t0) / PLOT_SECONDS) * (w - 2) + 1;
      const Y = (v) => h - 12 - ((v - lo) / (hi - lo)) * (h - 16);
      ctx.strokeStyle = "#eef0f3"; ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(0, Y((lo + hi) / 2)); ctx.lineTo(w, Y((lo + hi) / 2)); ctx.stroke();
      for (const s of series) {
        ctx.strokeStyle = s.c; ctx.setLineDash(s.dash); ctx.lineWidth = 1.5; ctx.beginPath();
        let pen = false;
        s.vals.forEach((v, j) => {
          if (v == null) { pen = false; return; }
          const x = X(H[j].t), y = Y(v);
          if (pen) ctx.lineTo(x, y); else { ctx.moveTo(x, y); pen = true; }
        });
        ctx.stroke();
      }
      ctx.setLineDash([]);
      ctx.fillStyle = "#6b7480"; ctx.font = "10px system-ui";
      ctx.fillText(hi.toFixed(1), 2, 9); ctx.fillText(lo.toFixed(1), 2, h - 2);
      ctx.fillText(`${PLOT_SECONDS} s`, w - 28, h - 2);
    }
  }

  // ------------------------------------------------------------------ robot poses
  // Where each robot's pose sits in a robot vector (init.robot_layout): 3 variables a robot
  // planar (x, y, heading), 4 or 6 in 3-D (x, y, z, yaw / x, y, z, roll, pitch, yaw).
  const layout = () => (S.init && S.init.robot_layout) || { stride: 3, x: 0, y: 1, z: null, yaw: 2 };
  const at = (R, i, key) => { const L = layout(); return L[key] == null ? null : R[L.stride * i + L[key]]; };
  const px = (R, i) => at(R, i, "x"), py = (R, i) => at(R, i, "y");
  const pz = (R, i) => at(R, i, "z") ?? 0, pyaw = (R, i) => at(R, i, "yaw") ?? 0;
  const headingIndex = () => (S.init ? Math.max(0, S.init.vars.indexOf(S.init.heading || "thc")) : 2);

  // ------------------------------------------------------------------ map
  const map = $("map");
  function robotsXY() {
    const st = S.state;
    if (!st || !S.init) return [];
    const R = st.R_true || st.R_hat;
    if (!R) return [];
    return Array.from({ length: S.init.n }, (_, i) => [px(R, i), py(R, i), pyaw(R, i)]);
  }
  function fitView() {
    const pts = robotsXY();
    if (S.state && S.state.R_des) for (let i = 0; i < S.init.n; i++) pts.push([px(S.state.R_des, i), py(S.state.R_des, i)]);
    for (const ob of (S.init && S.init.obstacles) || []) {
      if (ob.type === "circle") pts.push([ob.x - ob.r, ob.y - ob.r], [ob.x + ob.r, ob.y + ob.r]);
      else if (ob.type === "polygon") pts.push(...ob.points);
    }
    if (!pts.length) return;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const [x, y] of pts) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
    const span = Math.max(x1 - x0, y1 - y0, 4) * 1.8 + 4;
    const w = map.clientWidth || 800, h = map.clientHeight || 500;
    S.view = { cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, scale: Math.min(w, h) / span };
  }
  function toScreen(x, y) {
    const v = S.view, w = map.clientWidth, h = map.clientHeight;
    return [w / 2 + (x - v.cx) * v.scale, h / 2 - (y - v.cy) * v.scale];
  }
  function toWorld(sx, sy) {
    const v = S.view, w = map.clientWidth, h = map.clientHeight;
    return [v.cx + (sx - w / 2) / v.scale, v.cy - (sy - h / 2) / v.scale];
  }
  S.toScreen = toScreen;
  function niceStep(target) {
    const p = Math.pow(10, Math.floor(Math.log10(target)));
    for (const m of [1, 2, 5, 10]) if (m * p >= target) return m * p;
    return 10 * p;
  }
  function drawMap() {
    const w = map.clientWidth, h = map.clientHeight, dpr = window.devicePixelRatio || 1;
    if (map.width !== Math.round(w * dpr) || map.height !== Math.round(h * dpr)) {
      map.width = Math.round(w * dpr); map.height = Math.round(h * dpr);
    }
    const ctx = map.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    if (!S.view || !S.state || !S.init) { S.drawn = null; return; }
    if ($("follow").checked && S.state.C_hat) { S.view.cx = S.state.C_hat[0]; S.view.cy = S.state.C_hat[1]; }
    const sc = S.view.scale;
    // grid
    const step = niceStep(60 / sc);
    const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(w, h);
    ctx.lineWidth = 1;
    for (let x = Math.floor(wx0 / step) * step; x <= wx1; x += step) {
      const [sx] = toScreen(x, 0);
      ctx.strokeStyle = Math.abs(x) < 1e-9 ? "#cbd5e1" : "#f1f3f6";
      ctx.beginPath(); ctx.moveTo(sx, 0); ctx.lineTo(sx, h); ctx.stroke();
    }
    for (let y = Math.floor(wy0 / step) * step; y <= wy1; y += step) {
      const [, sy] = toScreen(0, y);
      ctx.strokeStyle = Math.abs(y) < 1e-9 ? "#cbd5e1" : "#f1f3f6";
      ctx.beginPath(); ctx.moveTo(0, sy); ctx.lineTo(w, sy); ctx.stroke();
    }
    // obstacles
    ctx.fillStyle = "rgba(100,116,139,.35)"; ctx.strokeStyle = "#475569";
    for (const ob of S.init.obstacles || []) {
      ctx.beginPath();
      if (ob.type === "circle") { const [sx, sy] = toScreen(ob.x, ob.y); ctx.arc(sx, sy, ob.r * sc, 0, 2 * Math.PI); }
      else if (ob.type === "polygon") ob.points.forEach(([x, y], j) => { const [sx, sy] = toScreen(x, y); if (j) ctx.lineTo(sx, sy); else ctx.moveTo(sx, sy); });
      ctx.closePath(); ctx.fill(); ctx.stroke();
    }
    // trails
    S.trails.forEach((tr, i) => {
      if (tr.length < 2) return;
      ctx.strokeStyle = COLORS[i % COLORS.length] + "66"; ctx.lineWidth = 1.5; ctx.beginPath();
      tr.forEach(([x, y], j) => { const [sx, sy] = toScreen(x, y); if (j) ctx.lineTo(sx, sy); else ctx.moveTo(sx, sy); });
      ctx.stroke();
    });
    const edges = S.init.edges;
    const drawShape = (R, style, dash, width) => {
      ctx.strokeStyle = style; ctx.setLineDash(dash); ctx.lineWidth = width; ctx.beginPath();
      for (const [a, b] of edges) {
        const [ax, ay] = toScreen(px(R, a), py(R, a)), [bx, by] = toScreen(px(R, b), py(R, b));
        ctx.moveTo(ax, ay); ctx.lineTo(bx, by);
      }
      ctx.stroke(); ctx.setLineDash([]);
    };
    // desired shape (what the operator asks for), then the actual one
    if (S.state.R_des) drawShape(S.state.R_des, "#f59e0b", [8, 5], 2);
    const R = S.state.R_true || S.state.R_hat;
    if (!R) { S.drawn = { robots: [], t: S.state.t, scale: sc }; return; }
    if (S.state.R_true && S.state.R_hat) drawShape(S.state.R_hat, "#94a3b8", [2, 3], 1);
    drawShape(R, "#334155", [], 2.5);
    // cluster frame at the estimated cluster pose
    const C = S.state.C_true || S.state.C_hat;
    if (C) {
      const [ox, oy] = toScreen(C[0], C[1]);
      const L = Math.max(30, Math.min(80, 1.5 * sc));
      const th = C[headingIndex()];
      const arrow = (ang, col, label) => {
        const ex = ox + L * Math.cos(ang), ey = oy - L * Math.sin(ang);
        ctx.strokeStyle = col; ctx.fillStyle = col; ctx.lineWidth = 2;
        ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ex, ey); ctx.stroke();
        ctx.beginPath();
        ctx.moveTo(ex, ey);
        ctx.lineTo(ex - 8 * Math.cos(ang - 0.4), ey + 8 * Math.sin(ang - 0.4));
        ctx.lineTo(ex - 8 * Math.cos(ang + 0.4), ey + 8 * Math.sin(ang + 0.4));
        ctx.closePath(); ctx.fill();
        ctx.font = "11px system-ui"; ctx.fillText(label, ex + 4, ey - 4);
      };
      arrow(th, "#b91c1c", "xC"); arrow(th + Math.PI / 2, "#15803d", "yC");
      ctx.fillStyle = "#111"; ctx.beginPath(); ctx.arc(ox, oy, 3.5, 0, 2 * Math.PI); ctx.fill();
    }
    // estimated robot poses (hollow) and robots (filled, pointing along their heading)
    const drawn = [];
    const rs = Math.max(9, Math.min(18, 0.5 * sc));
    for (let i = 0; i < S.init.n; i++) {
      const col = COLORS[i % COLORS.length];
      if (S.state.R_true && S.state.R_hat) {
        const [ex, ey] = toScreen(px(S.state.R_hat, i), py(S.state.R_hat, i));
        ctx.strokeStyle = col; ctx.lineWidth = 1; ctx.setLineDash([2, 2]);
        ctx.beginPath(); ctx.arc(ex, ey, rs * 0.6, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
      }
      const [sx, sy] = toScreen(px(R, i), py(R, i));
      const th = pyaw(R, i);
      const c = Math.cos(th), s = Math.sin(th);
      const P = (fx, fy) => [sx + rs * (fx * c - fy * s), sy - rs * (fx * s + fy * c)];
      ctx.fillStyle = col; ctx.strokeStyle = "#0f172a"; ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.moveTo(...P(1.1, 0)); ctx.lineTo(...P(-0.7, 0.65)); ctx.lineTo(...P(-0.4, 0)); ctx.lineTo(...P(-0.7, -0.65));
      ctx.closePath(); ctx.fill(); ctx.stroke();
      ctx.fillStyle = "#0f172a"; ctx.font = "bold 11px system-ui";
      ctx.fillText(String(i + 1), sx + rs * 0.9, sy + rs * 1.2);
      drawn.push({ i, sx, sy, color: col });
    }
    // scale bar
    const barM = niceStep(120 / sc), barPx = barM * sc;
    ctx.fillStyle = "rgba(255,255,255,.8)"; ctx.fillRect(8, h - 30, barPx + 60, 24);
    ctx.strokeStyle = "#111"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(14, h - 12); ctx.lineTo(14 + barPx, h - 12);
    ctx.moveTo(14, h - 17); ctx.lineTo(14, h - 7); ctx.moveTo(14 + barPx, h - 17); ctx.lineTo(14 + barPx, h - 7);
    ctx.stroke();
    ctx.fillStyle = "#111"; ctx.font = "12px system-ui";
    ctx.fillText(`${barM} m`, 20 + barPx, h - 9);
    // north arrow
    ctx.font = "bold 12px system-ui"; ctx.fillText("N ↑", w - 36, h - 12);
    S.drawn = { robots: drawn, t: S.state.t, scale: sc, bar_m: barM };
  }
  // pan (drag) and zoom (wheel, about the cursor)
  let drag = null;
  map.addEventListener("pointerdown", (ev) => { drag = [ev.clientX, ev.clientY]; map.setPointerCapture(ev.pointerId); });
  map.addEventListener("pointermove", (ev) => {
    if (!drag || !S.view) return;
    S.view.cx -= (ev.clientX - drag[0]) / S.view.scale; S.view.cy += (ev.clientY - drag[1]) / S.view.scale;
    drag = [ev.clientX, ev.clientY]; $("follow").checked = false;
  });
  map.addEventListener("pointerup", () => { drag = null; });
  map.addEventListener("wheel", (ev) => {
    if (!S.view) return;
    ev.preventDefault();
    const r = map.getBoundingClientRect();
    const [wx, wy] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
    const f = Math.exp(-ev.deltaY * 0.0015);
    S.view.scale = Math.min(500, Math.max(0.5, S.view.scale * f));
    const [nx, ny] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
    S.view.cx += wx - nx; S.view.cy += wy - ny;
  }, { passive: false });
  $("fit").addEventListener("click", fitView);

  // ------------------------------------------------------------------ 3-D: side view
  // 3-D clusters get a side view beside the top-down map: a vertical plane seen from the
  // south (east to the right), from the east (north to the right) or from the cluster's right
  // side (its heading to the right); up on screen is up (+z). Same drawing as the map: trails,
  // the desired shape dashed, the true shape solid, robots in their colours, the cluster frame
  // (x_C red, z_C blue) showing its pitch and roll. Exposed as S.side for tests.
  const side = $("side");
  function sideShown() { return !!(S.init && S.init.spatial); }
  function sideSetup(m) {
    $("sidewrap").hidden = !m.spatial;
    document.body.classList.toggle("spatial", !!m.spatial);
    for (const el of document.querySelectorAll(".only3d"))  // help rows of the axes it has
      el.hidden = !m.spatial || (!!el.dataset.axis && !(m.pilot_axes || []).includes(el.dataset.axis));
    S.sideView = null;
  }
  function sideAzimuth() {  // direction of the screen's right, rad counter-clockwise from east
    const from = $("side-from").value;
    if (from === "east") return Math.PI / 2;
    if (from === "cluster") {
      const C = S.state && (S.state.C_true || S.state.C_hat);
      return C ? C[headingIndex()] : 0;
    }
    return 0;  // from the south
  }
  function frameAxes(C) {  // x_C and z_C of R_c = Rz(yaw) Ry(pitch) Rx(roll), world ENU
    const v = S.init.vars, g = (n) => (v.includes(n) ? C[v.indexOf(n)] : 0);
    const y = g("yawc"), p = g("pitchc"), r = g("rollc");
    const cy = Math.cos(y), sy = Math.sin(y), cp = Math.cos(p), sp = Math.sin(p);
    const cr = Math.cos(r), sr = Math.sin(r);
    return { x: [cy * cp, sy * cp, -sp],
             z: [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr] };
  }
  function drawSide() {
    if (!sideShown()) { S.side = null; return; }
    const w = side.clientWidth, h = side.clientHeight, dpr = window.devicePixelRatio || 1;
    if (side.width !== Math.round(w * dpr) || side.height !== Math.round(h * dpr)) {
      side.width = Math.round(w * dpr); side.height = Math.round(h * dpr);
    }
    const ctx = side.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    const st = S.state, R = st && (st.R_true || st.R_hat);
    if (!R || !w || !h) { S.side = null; return; }
    const a = sideAzimuth(), ca = Math.cos(a), sa = Math.sin(a);
    const hz = (x, y) => x * ca + y * sa;  // horizontal coordinate on screen, m
    const n = S.init.n, pts = [];
    for (let i = 0; i < n; i++) pts.push([hz(px(R, i), py(R, i)), pz(R, i)]);
    if (st.R_des) for (let i = 0; i < n; i++) pts.push([hz(px(st.R_des, i), py(st.R_des, i)), pz(st.R_des, i)]);
    let h0 = Infinity, h1 = -Infinity, z0 = Infinity, z1 = -Infinity;
    for (const [u, z] of pts) { h0 = Math.min(h0, u); h1 = Math.max(h1, u); z0 = Math.min(z0, z); z1 = Math.max(z1, z); }
    // Refit only when the robots leave the middle of the view or shrink well inside it, so the
    // picture does not breathe with every tick.
    const want = Math.min(w / (Math.max(h1 - h0, 4) * 1.6 + 2), h / (Math.max(z1 - z0, 4) * 1.6 + 2));
    let V = S.sideView;
    const inside = V && [[h0, z0], [h1, z1]].every(([u, z]) =>
      Math.abs(u - V.ch) * V.scale < 0.42 * w && Math.abs(z - V.cz) * V.scale < 0.42 * h);
    if (!V || !inside || V.scale < 0.6 * want || V.azimuth !== a && $("side-from").value !== "cluster")
      V = S.sideView = { ch: (h0 + h1) / 2, cz: (z0 + z1) / 2, scale: want, azimuth: a };
    const toS = (u, z) => [w / 2 + (u - V.ch) * V.scale, h / 2 - (z - V.cz) * V.scale];
    S.sideToScreen = (x, y, z) => toS(hz(x, y), z);
    // grid, the ground (z = 0) and the piloting floor (limits.min_altitude)
    const step = niceStep(60 / V.scale);
    ctx.lineWidth = 1;
    const uL = V.ch - w / 2 / V.scale, uR = V.ch + w / 2 / V.scale;
    const zB = V.cz - h / 2 / V.scale, zT = V.cz + h / 2 / V.scale;
    for (let u = Math.floor(uL / step) * step; u <= uR; u += step) {
      const [sx] = toS(u, 0); ctx.strokeStyle = "#f1f3f6";
      ctx.beginPath(); ctx.moveTo(sx, 0); ctx.lineTo(sx, h); ctx.stroke();
    }
    for (let z = Math.floor(zB / step) * step; z <= zT; z += step) {
      const [, sy] = toS(0, z); ctx.strokeStyle = "#f1f3f6";
      ctx.beginPath(); ctx.moveTo(0, sy); ctx.lineTo(w, sy); ctx.stroke();
      ctx.fillStyle = "#94a3b8"; ctx.font = "10px system-ui"; ctx.fillText(`${+z.toFixed(6)} m`, 3, sy - 2);
    }
    const floor = S.init.limits && S.init.limits.min_altitude;
    if (floor != null && floor >= zB && floor <= zT) {
      const [, sy] = toS(0, floor);
      ctx.fillStyle = "rgba(120,113,108,.15)"; ctx.fillRect(0, sy, w, h - sy);
      ctx.strokeStyle = "#78716c"; ctx.lineWidth = 1.5; ctx.setLineDash([6, 3]);
      ctx.beginPath(); ctx.moveTo(0, sy); ctx.lineTo(w, sy); ctx.stroke(); ctx.setLineDash([]);
      ctx.fillStyle = "#57534e"; ctx.fillText(`floor ${floor} m`, w - 70, sy - 3);
    }
    // trails
    S.trails.forEach((tr, i) => {
      if (tr.length < 2) return;
      ctx.strokeStyle = COLORS[i % COLORS.length] + "66"; ctx.lineWidth = 1.5; ctx.beginPath();
      tr.forEach(([x, y, z], j) => { const [sx, sy] = toS(hz(x, y), z); if (j) ctx.lineTo(sx, sy); else ctx.moveTo(sx, sy); });
      ctx.stroke();
    });
    const shape = (Rv, style, dash, width) => {
      ctx.strokeStyle = style; ctx.setLineDash(dash); ctx.lineWidth = width; ctx.beginPath();
      for (const [i, j] of S.init.edges) {
        const [ax, ay] = toS(hz(px(Rv, i), py(Rv, i)), pz(Rv, i));
        const [bx, by] = toS(hz(px(Rv, j), py(Rv, j)), pz(Rv, j));
        ctx.moveTo(ax, ay); ctx.lineTo(bx, by);
      }
      ctx.stroke(); ctx.setLineDash([]);
    };
    if (st.R_des) shape(st.R_des, "#f59e0b", [8, 5], 2);
    if (st.R_true && st.R_hat) shape(st.R_hat, "#94a3b8", [2, 3], 1);
    shape(R, "#334155", [], 2.5);
    // the cluster frame: x_C (red) and z_C (blue) from the centre
    const C = st.C_true || st.C_hat;
    if (C) {
      const v = S.init.vars, c = [C[v.indexOf("xc")], C[v.indexOf("yc")], C[v.indexOf("zc")]];
      const [ox, oy] = toS(hz(c[0], c[1]), c[2]);
      const ax = frameAxes(C), L = Math.max(24, Math.min(60, 1.5 * V.scale)) / V.scale;
      for (const [vec, col, label] of [[ax.x, "#b91c1c", "xC"], [ax.z, "#1d4ed8", "zC"]]) {
        const [ex, ey] = toS(hz(c[0] + L * vec[0], c[1] + L * vec[1]), c[2] + L * vec[2]);
        ctx.strokeStyle = col; ctx.fillStyle = col; ctx.lineWidth = 2;
        ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ex, ey); ctx.stroke();
        ctx.font = "11px system-ui"; ctx.fillText(label, ex + 3, ey - 3);
      }
      ctx.fillStyle = "#111"; ctx.beginPath(); ctx.arc(ox, oy, 3.5, 0, 2 * Math.PI); ctx.fill();
    }
    const drawn = [], rs = Math.max(7, Math.min(14, 0.4 * V.scale));
    for (let i = 0; i < n; i++) {
      const col = COLORS[i % COLORS.length];
      const [sx, sy] = toS(hz(px(R, i), py(R, i)), pz(R, i));
      ctx.fillStyle = col; ctx.strokeStyle = "#0f172a"; ctx.lineWidth = 1;
      ctx.beginPath(); ctx.arc(sx, sy, rs, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      ctx.fillStyle = "#0f172a"; ctx.font = "bold 11px system-ui";
      ctx.fillText(String(i + 1), sx + rs * 0.9, sy - rs * 0.9);
      drawn.push({ i, sx, sy, z: pz(R, i), color: col });
    }
    const zi = S.init.vars.indexOf("zc");
    ctx.fillStyle = "#111"; ctx.font = "12px system-ui";
    ctx.fillText(`up ↑ · right → ${{ south: "east", east: "north", cluster: "cluster heading" }[$("side-from").value]}` +
      (C && zi >= 0 ? ` · zc ${C[zi].toFixed(2)} m` : ""), 8, h - 8);
    S.side = { robots: drawn, t: st.t, scale: V.scale, azimuth: a, from: $("side-from").value,
               zc: C && zi >= 0 ? C[zi] : null };
  }
  $("side-from").addEventListener("change", () => { S.sideView = null; });

  // ------------------------------------------------------------------ piloting input
  const KEYS = { KeyW: "up", ArrowUp: "up", KeyS: "down", ArrowDown: "down", KeyA: "left",
                 ArrowLeft: "left", KeyD: "right", ArrowRight: "right", KeyQ: "ccw", KeyE: "cw",
                 KeyR: "grow", KeyF: "shrink", Space: "deadman",
                 // 3-D clusters: climb/descend (zc), pitch (pitchc) and roll (rollc)
                 KeyT: "climb", PageUp: "climb", KeyG: "descend", PageDown: "descend",
                 KeyI: "pitchdown", KeyK: "pitchup", KeyL: "rollright", KeyJ: "rollleft" };
  const inField = (ev) => ev.target && (ev.target.tagName === "INPUT" || ev.target.tagName === "TEXTAREA");
  window.addEventListener("keydown", (ev) => {
    if (ev.code === "Escape") { ev.preventDefault(); estop(); return; }
    if (inField(ev)) return;
    const k = KEYS[ev.code];
    if (k) { ev.preventDefault(); S.keys.add(k); }
  });
  window.addEventListener("keyup", (ev) => {
    const k = KEYS[ev.code];
    if (k) { S.keys.delete(k); if (!inField(ev)) ev.preventDefault(); }
  });
  window.addEventListener("blur", () => S.keys.clear());  // a key released elsewhere must not stick

  function keyboardInput() {
    const k = S.keys, a = (p, n) => (k.has(p) ? 1 : 0) - (k.has(n) ? 1 : 0);
    return { vx: a("right", "left"), vy: a("up", "down"), wz: a("ccw", "cw"),
             grow: a("grow", "shrink"), vz: a("climb", "descend"), pitch: a("pitchdown", "pitchup"),
             roll: a("rollright", "rollleft"), deadman: k.has("deadman"), source: "keyboard" };
  }
  function deadzone(x, y) {
    const r = Math.hypot(x, y), dz = 0.12;
    if (r < dz) return [0, 0];
    const f = Math.min(1, (r - dz) / (1 - dz)) / r;
    return [x * f, y * f];
  }
  const clamp1 = (v) => Math.max(-1, Math.min(1, Number.isFinite(v) ? v : 0));
  function currentPad() {
    const pads = navigator.getGamepads ? Array.from(navigator.getGamepads() || []) : [];
    return pads.find((p) => p && p.connected) || null;
  }
  function gamepadInput(pad) {
    // W3C standard mapping: axes 0/1 left stick, 2/3 right stick (down/right positive);
    // buttons 4/5 shoulders (deadman), 6/7 triggers (resize: RT grows, LT shrinks);
    // 3-D clusters also: right stick up/down climbs/descends (zc), D-pad (buttons 12-15)
    // up/down pitches the cluster nose down/up (pitchc +/-), right/left rolls it (rollc +/-).
    // docs/pilot-safety.md has the table.
    const ax = (i) => (pad.axes && pad.axes.length > i ? pad.axes[i] : 0);
    const bt = (i) => (pad.buttons && pad.buttons.length > i ? pad.buttons[i] : { pressed: false, value: 0 });
    const val = (b) => (typeof b === "number" ? b : (b.value ?? (b.pressed ? 1 : 0)));
    const prs = (b) => (typeof b === "number" ? b > 0.5 : !!b.pressed);
    const [lx, ly] = deadzone(ax(0), ax(1));
    const [rx, ry] = deadzone(ax(2), ax(3));
    const dpad = (plus, minus) => (prs(bt(plus)) ? 1 : 0) - (prs(bt(minus)) ? 1 : 0);
    return { vx: clamp1(lx), vy: clamp1(-ly), wz: clamp1(-rx), grow: clamp1(val(bt(7)) - val(bt(6))),
             vz: clamp1(-ry), pitch: dpad(12, 13), roll: dpad(15, 14),
             deadman: prs(bt(4)) || prs(bt(5)), source: "gamepad" };
  }
  const AXES = ["vx", "vy", "wz", "grow", "vz", "pitch", "roll"];
  function forCluster(inp) {
    // Axes this cluster cannot be piloted along (vz, pitch, roll of a planar cluster, roll of
    // a line) are sent as 0: the station refuses anything else.
    const have = (S.init && S.init.pilot_axes) || ["vx", "vy", "wz", "grow"];
    const out = { ...inp };
    for (const a of AXES) if (!have.includes(a)) out[a] = 0;
    return out;
  }
  function stopped(inp) {
    const out = { ...inp };
    for (const a of AXES) out[a] = 0;
    return out;
  }
  // The mappings as pure functions, for the page's tests (a synthetic gamepad state in, the
  // pilot message's axes out).
  S.mapping = { gamepadInput, keyboardInput, forCluster, axes: AXES };
  function pollGamepad() {
    const pad = currentPad();
    const was = S.pad.connected;
    // A pad that (re)connects counts its deadman only once it has been seen released (the
    // station enforces the same): one that comes back with LB held stays held.
    if (pad && !was) { S.pad = { connected: true, id: pad.id || "", mustRelease: true }; send({ type: "gamepad", connected: true, id: S.pad.id.slice(0, 200) }); note("gamepad connected: " + S.pad.id); }
    if (!pad && was) { S.pad = { connected: false, id: "", mustRelease: false }; send({ type: "gamepad", connected: false }); note("gamepad disconnected: release and press the deadman to drive again", "err"); }
    $("gamepad-state").textContent = pad ? `gamepad: ${pad.id || "connected"} (standard mapping: ${pad.mapping === "standard" ? "yes" : "assumed"})` : "gamepad: none";
    return pad;
  }
  window.addEventListener("gamepaddisconnected", () => pollGamepad());
  window.addEventListener("gamepadconnected", () => pollGamepad());

  function inputTick() {
    const pad = pollGamepad();
    if (S.mode !== "pilot") { S.lastInput = null; return; }
    if (!S.inControl) {  // a viewer's keys and sticks move nothing: nothing is sent
      S.lastInput = null;
      $("pilot-state").textContent = "viewer: your input moves nothing (take control to drive)";
      if (S.keys.has("deadman") && !S.viewerTold) { note("this page is a viewer: take control to drive", "err"); S.viewerTold = true; }
      if (!S.keys.has("deadman")) S.viewerTold = false;
      return;
    }
    const kb = keyboardInput();
    let inp = kb;
    if (pad) {
      const gp = gamepadInput(pad);
      if (S.pad.mustRelease && !gp.deadman) S.pad.mustRelease = false;
      if (S.pad.mustRelease) Object.assign(gp, stopped(gp));  // held since it came back
      if (gp.deadman || !kb.deadman) inp = gp;
    }
    if (!inp.deadman) inp = stopped(inp);
    inp = forCluster(inp);
    S.lastInput = inp;
    send({ type: "pilot", ...inp });
    $("pilot-state").textContent = `input: ${inp.source} · deadman: ${inp.deadman ? "HELD" : "released"}` +
      (inp.source === "gamepad" && S.pad.mustRelease ? " · release it, then press again" : "") +
      (inp.deadman ? ` · v=(${inp.vx.toFixed(2)}, ${inp.vy.toFixed(2)}) w=${inp.wz.toFixed(2)} s=${inp.grow.toFixed(2)}` : "") +
      (inp.deadman && S.init && S.init.spatial ? ` · climb=${inp.vz.toFixed(2)} pitch=${inp.pitch.toFixed(2)} roll=${inp.roll.toFixed(2)}` : "");
  }
  setInterval(inputTick, 50);
  setInterval(() => {
    send({ type: "heartbeat", seq: S.seq++, t: performance.now(), visible: document.visibilityState === "visible" });
    linkUi();
  }, 100);

  // ------------------------------------------------------------------ safety hooks
  function estop() { send({ type: "estop" }); }
  $("estop").addEventListener("click", estop);
  $("reset").addEventListener("click", () => send({ type: "reset" }));
  $("banner-reset").addEventListener("click", () => send({ type: "reset" }));
  $("take-control").addEventListener("click", askTakeControl);
  $("take-yes").addEventListener("click", () => confirmTakeControl(true));
  $("take-no").addEventListener("click", () => confirmTakeControl(false));
  document.addEventListener("visibilitychange", () => {
    send({ type: "visibility", visible: document.visibilityState === "visible" });
    if (document.visibilityState !== "visible") S.keys.clear();
  });
  window.addEventListener("pagehide", () => {
    send({ type: "visibility", visible: false });
    S.closing = true;
    if (S.ws) S.ws.close();
  });

  // ------------------------------------------------------------------ buttons
  // Buttons give the focus back to the page, so Space (the deadman) never "clicks" them.
  for (const b of document.querySelectorAll("button"))
    b.addEventListener("click", () => b.blur());
  for (const b of document.querySelectorAll(".modes button"))
    b.addEventListener("click", () => send({ type: "mode", mode: b.dataset.mode }));
  $("sp-apply").addEventListener("click", applySetpoints);
  $("sp-load").addEventListener("click", () => loadSetpoints(false));
  $("traj-start").addEventListener("click", () => send({ type: "trajectory", action: "start" }));
  $("traj-pause").addEventListener("click", () => send({ type: "trajectory", action: "pause" }));
  $("traj-resume").addEventListener("click", () => send({ type: "trajectory", action: "resume" }));

  // Redraw only when something changed (a new tick, a pan or zoom, a resize): the page stays
  // light on the operator's machine, and its timers (heartbeat, input) keep their rate.
  let drawnKey = "";
  function frame() {
    const v = S.view;
    const key = `${S.state ? S.state.tick : -1}|${v ? [v.cx, v.cy, v.scale].join() : ""}|` +
      `${map.clientWidth}x${map.clientHeight}|${$("follow").checked}|` +
      `${side.clientWidth}x${side.clientHeight}|${$("side-from").value}`;
    if (key !== drawnKey) {
      drawnKey = key;
      drawMap();
      drawSide();
      if (!S.state || S.state.tick % 2 === 0 || !S.plotted) { drawPlots(); S.plotted = true; }
    }
    requestAnimationFrame(frame);
  }
  requestAnimationFrame(frame);
  connect();
})();
