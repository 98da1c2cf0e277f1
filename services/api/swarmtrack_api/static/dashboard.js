// swarmtrack live dashboard: plain JS and canvas, served by the API, reading only the API.
//
// Tracks come from the WebSocket /api/v1/stream (every frame); while it is down the page polls
// /api/v1/tracks. The preview, analytics, services and health are polled. Every drawn track's
// pixel position is written to its canvas as data-positions (JSON), and its class as data-classes,
// so that tests and users can see what the page shows; each camera drawn (its pose and view, from
// /api/v1/rigs: the selected rig's, or every rig's in the fused world view) as data-cameras.
//
// Tracks of every class are asked for (?class=all): drones are drawn prominent (status colours,
// on top), birds, airplanes and helicopters muted (a shape and colour per class, smaller, under
// the drones). The class picker hides the classes a user does not want; drones always show.
"use strict";

(() => {
  const TRAIL_SECONDS = 3.0;            // trail length, capture time
  const TRAIL_MAX_POINTS = 150;
  const BASE_HALF_EXTENT_M = 1.25;      // views always show the 2 m cube around the origin
  const CUBE_HALF_M = 1.0;
  const POLL_TRACKS_MS = 250;
  const POLL_PREVIEW_MS = 300;
  const POLL_ANALYTICS_MS = 1000;
  const POLL_SERVICES_MS = 2000;
  const POLL_RIGS_MS = 2000;
  const TABLE_MIN_INTERVAL_MS = 200;    // the table is text: 5 Hz is plenty
  const RATE_WINDOW_MS = 3000;
  const STATUS_COLOURS = { confirmed: "#34d399", tentative: "#fbbf24", lost: "#94a3b8" };
  const DRONE = "drone";
  // Non-drones: a class colour (paler than the status colours) and a shape of their own.
  const CLASS_STYLES = {
    drone: { shape: "circle", colour: null },
    bird: { shape: "triangle", colour: "#b4a5f5" },
    airplane: { shape: "diamond", colour: "#8ccbec" },
    helicopter: { shape: "square", colour: "#eba6cd" },
  };
  const OTHER_LABEL = "#7c8da1";
  const VIEW_BACKGROUND = "#0f151d";
  const CAMERA_COLOUR = "#5b8fc7";
  const MAIN_COUNTER = { camera: "frames.sent", detector: "frames.detected", triangulator: "points.published",
                         tracker: "tracks.published" };
  const PROBLEM = /(dropped|malformed|handler_errors|rejected|failed)/;

  const $ = (id) => document.getElementById(id);

  // ---- the API key: given once as ?key=, kept for this tab, sent with every request --------
  const KEY_STORE = "swarmtrack.apiKey";
  const query = new URLSearchParams(location.search);
  if (query.has("key")) {
    sessionStorage.setItem(KEY_STORE, query.get("key"));
    query.delete("key");
    const rest = query.toString();
    history.replaceState(null, "", location.pathname + (rest ? "?" + rest : "") + location.hash);
  }
  let apiKey = sessionStorage.getItem(KEY_STORE) || "";
  const forcePolling = query.get("transport") === "poll";

  class HttpError extends Error {
    constructor(status, path) { super(`${path}: HTTP ${status}`); this.status = status; }
  }

  async function api(path, { raw = false } = {}) {
    const response = await fetch(path, { headers: apiKey ? { "X-API-Key": apiKey } : {}, cache: "no-store" });
    if (response.status === 401) askForKey();
    if (!response.ok) throw new HttpError(response.status, path);
    return raw ? response : response.json();
  }

  function askForKey() {
    $("key-form").hidden = false;
  }

  $("key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    apiKey = $("key-input").value.trim();
    sessionStorage.setItem(KEY_STORE, apiKey);
    $("key-form").hidden = true;
    if (socket) socket.close();  // reconnects with the new key
  });

  // ---- state per rig -------------------------------------------------------------------------
  const rigs = new Map();  // rig id -> { update, trails: Map(id -> [{t, p}]), seqs: [[ms, seq]] }
  const poses = new Map();  // rig id -> its camera's pose and view (GET /api/v1/rigs), where it has a camera
  const hashState = new URLSearchParams(location.hash.slice(1));
  let selectedRig = hashState.get("rig") || null;
  // Classes the user hid (never drones), kept in the address as #...&hide=bird,airplane
  const hiddenClasses = new Set((hashState.get("hide") || "").split(",").filter((c) => c in CLASS_STYLES && c !== DRONE));
  let alertPairs = new Set();  // "a-b" of the selected rig's close approaches

  function writeHash() {
    const state = new URLSearchParams();
    if (selectedRig) state.set("rig", selectedRig);
    if (hiddenClasses.size) state.set("hide", [...hiddenClasses].join(","));
    history.replaceState(null, "", location.pathname + location.search + "#" + state.toString().replaceAll("%2C", ","));
  }

  const classOf = (track) => (track.class in CLASS_STYLES ? track.class : DRONE);
  const isDrone = (track) => classOf(track) === DRONE;
  const shown = (track) => !hiddenClasses.has(classOf(track));
  // Drones first, then the others; each by id.
  const byProminence = (p, q) => (isDrone(q) - isDrone(p)) || p.id - q.id;

  function rigState(id) {
    let rig = rigs.get(id);
    if (!rig) {
      rig = { update: null, trails: new Map(), seqs: [], drones: new Set() };
      rigs.set(id, rig);
      addRigOption(id);
    }
    return rig;
  }

  function ingest(update) {
    const rig = rigState(update.rig_id);
    const previous = rig.update;
    if (previous && update.seq === previous.seq && update.updated_at === previous.updated_at) return;
    if (previous && update.updated_at < previous.updated_at) rig.trails.clear();  // a restarted camera
    rig.update = update;
    const now = performance.now();
    rig.seqs.push([now, update.seq]);
    while (rig.seqs.length > 2 && rig.seqs[0][0] < now - RATE_WINDOW_MS) rig.seqs.shift();
    const alive = new Set();
    rig.drones = new Set(update.data.filter(isDrone).map((t) => t.id));
    for (const track of update.data) {
      alive.add(track.id);
      let trail = rig.trails.get(track.id);
      if (!trail) rig.trails.set(track.id, (trail = []));
      trail.push({ t: update.updated_at, p: track.position });
      while (trail.length > TRAIL_MAX_POINTS || (trail.length && trail[0].t < update.updated_at - TRAIL_SECONDS)) {
        trail.shift();
      }
    }
    for (const id of [...rig.trails.keys()]) if (!alive.has(id)) rig.trails.delete(id);
    if (!selectedRig) selectRig(update.rig_id);
    scheduleRender();
  }

  function frameRate(rig) {
    if (rig.seqs.length < 2) return null;
    const [t0, s0] = rig.seqs[0];
    const [t1, s1] = rig.seqs[rig.seqs.length - 1];
    return t1 > t0 && s1 >= s0 ? ((s1 - s0) * 1000) / (t1 - t0) : null;
  }

  // ---- rig selection -------------------------------------------------------------------------
  function addRigOption(id) {
    const select = $("rig-select");
    if ([...select.options].some((o) => o.value === id)) return;
    const placeholder = [...select.options].find((o) => o.value === "");
    if (placeholder) placeholder.remove();
    const option = new Option(id, id);
    const after = [...select.options].find((o) => o.value > id);
    select.add(option, after || null);
    if (id === selectedRig) select.value = id;
  }

  function selectRig(id) {
    selectedRig = id;
    $("rig-select").value = id;
    writeHash();
    for (const view of views) view.extent = null;
    shownPreview = null;
    previewMeta = null;
    alertPairs = new Set();
    scheduleRender();
  }

  $("rig-select").addEventListener("change", (event) => selectRig(event.target.value));

  // ---- class picker (also the legend of the classes' shapes) --------------------------------
  for (const box of document.querySelectorAll("#class-picker input")) {
    box.checked = !hiddenClasses.has(box.value);
    box.addEventListener("change", () => {
      if (box.checked) hiddenClasses.delete(box.value); else hiddenClasses.add(box.value);
      writeHash();
      lastTableMs = 0;  // the list follows at once
      scheduleRender();
    });
  }

  // ---- track transport: WebSocket, polling while it is down --------------------------------
  let socket = null;
  let retryMs = 1000;
  let pollTimer = null;

  function setTransport(state, text) {
    const badge = $("transport");
    badge.dataset.state = state;
    badge.textContent = text;
  }

  function connectStream() {
    if (forcePolling) {
      setTransport("polling", "polling");
      startPolling();
      return;
    }
    const url = new URL("api/v1/stream?class=all", location.href);
    url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    if (apiKey) url.searchParams.set("key", apiKey);
    const ws = new WebSocket(url);
    socket = ws;
    ws.onopen = () => {
      retryMs = 1000;
      stopPolling();
      setTransport("live", "live · WebSocket");
    };
    ws.onmessage = (event) => ingest(JSON.parse(event.data));
    ws.onclose = () => {
      if (socket !== ws) return;
      socket = null;
      setTransport("polling", "polling · reconnecting");
      startPolling();
      setTimeout(connectStream, retryMs);
      retryMs = Math.min(retryMs * 2, 15000);
    };
  }

  function startPolling() {
    if (pollTimer === null) pollTimer = setInterval(pollTracks, POLL_TRACKS_MS);
  }

  function stopPolling() {
    clearInterval(pollTimer);
    pollTimer = null;
  }

  async function pollTracks() {
    const rigQuery = selectedRig ? `&rig=${encodeURIComponent(selectedRig)}` : "";
    const path = `api/v1/tracks?class=all${rigQuery}`;
    let body;
    try { body = await api(path); } catch { return; }
    const byRig = new Map();
    for (const track of body.data) {
      if (!byRig.has(track.rig_id)) byRig.set(track.rig_id, []);
      byRig.get(track.rig_id).push(track);
    }
    const quiet = selectedRig && !byRig.has(selectedRig) ? rigs.get(selectedRig) : null;
    if (quiet && quiet.update && quiet.update.data.length) {
      // The rig has no current tracks (went stale, or all tracks ended): show none.
      quiet.update = { ...quiet.update, data: [], count: 0 };
      quiet.trails.clear();
      scheduleRender();
    }
    for (const [rigId, tracks] of byRig) {
      ingest({ rig_id: rigId, seq: tracks[0].seq, updated_at: tracks[0].updated_at, data: tracks, count: tracks.length });
    }
  }

  // ---- drawing -------------------------------------------------------------------------------
  const views = [
    { canvas: $("view-top"), axes: [0, 1], names: ["x", "y"], extent: null },
    { canvas: $("view-side"), axes: [0, 2], names: ["x", "z"], extent: null },
  ];
  let renderQueued = false;
  let lastTableMs = 0;
  let tableTimer = null;

  function scheduleRender() {
    if (!renderQueued) {
      renderQueued = true;
      requestAnimationFrame(render);
    }
  }

  function render() {
    renderQueued = false;
    const rig = selectedRig ? rigs.get(selectedRig) : null;
    for (const view of views) drawView(view, rig);
    renderHeader(rig);
    const now = performance.now();
    if (now - lastTableMs >= TABLE_MIN_INTERVAL_MS) {
      lastTableMs = now;
      renderTable(rig);
    } else if (tableTimer === null) {
      tableTimer = setTimeout(() => { tableTimer = null; scheduleRender(); }, TABLE_MIN_INTERVAL_MS);
    }
    drawPreviewOverlay();
  }

  function sizeCanvas(canvas) {
    const dpr = window.devicePixelRatio || 1;
    const width = canvas.clientWidth;
    const height = canvas.clientHeight;
    if (canvas.width !== Math.round(width * dpr) || canvas.height !== Math.round(height * dpr)) {
      canvas.width = Math.round(width * dpr);
      canvas.height = Math.round(height * dpr);
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return { ctx, width, height };
  }

  // The world window of a view: the cube plus a margin, grown (never shrunk) to hold every drone
  // and its trail of the selected rig, so the picture does not jump with every frame.
  function growExtent(view, rig, shownPoses) {
    const [a, b] = view.axes;
    const extent = view.extent || { lo: [-BASE_HALF_EXTENT_M, -BASE_HALF_EXTENT_M], hi: [BASE_HALF_EXTENT_M, BASE_HALF_EXTENT_M] };
    for (const [, pose] of shownPoses) {  // every camera drawn stands inside the window
      const p = pose.position_world_m;
      extent.lo = [Math.min(extent.lo[0], p[a] - 0.3), Math.min(extent.lo[1], p[b] - 0.3)];
      extent.hi = [Math.max(extent.hi[0], p[a] + 0.3), Math.max(extent.hi[1], p[b] + 0.3)];
    }
    if (rig) {
      for (const [id, trail] of rig.trails) {
        if (!rig.drones.has(id)) continue;  // others (an airplane far out) sit at the edge instead
        for (const { p } of trail) {
          extent.lo = [Math.min(extent.lo[0], p[a] - 0.2), Math.min(extent.lo[1], p[b] - 0.2)];
          extent.hi = [Math.max(extent.hi[0], p[a] + 0.2), Math.max(extent.hi[1], p[b] + 0.2)];
        }
      }
    }
    view.extent = extent;
    return extent;
  }

  // A track's marker: a disc for a drone, a triangle, diamond or square for a bird, airplane or
  // helicopter. Hollow without a measurement behind it (lost; dashed: predicted).
  function drawMarker(ctx, cls, x, y, r, colour, hollow, dashed) {
    ctx.beginPath();
    const shape = CLASS_STYLES[cls].shape;
    if (shape === "triangle") {
      ctx.moveTo(x, y - 1.25 * r); ctx.lineTo(x + 1.1 * r, y + 0.75 * r); ctx.lineTo(x - 1.1 * r, y + 0.75 * r);
      ctx.closePath();
    } else if (shape === "diamond") {
      ctx.moveTo(x, y - 1.3 * r); ctx.lineTo(x + 1.3 * r, y); ctx.lineTo(x, y + 1.3 * r); ctx.lineTo(x - 1.3 * r, y);
      ctx.closePath();
    } else if (shape === "square") {
      ctx.rect(x - r, y - r, 2 * r, 2 * r);
    } else {
      ctx.arc(x, y, r, 0, 2 * Math.PI);
    }
    if (hollow) {
      ctx.fillStyle = VIEW_BACKGROUND;
      ctx.fill();
      ctx.setLineDash(dashed ? [2, 2] : []);
      ctx.lineWidth = 2;
      ctx.strokeStyle = colour;
      ctx.stroke();
      ctx.setLineDash([]);
    } else {
      ctx.fillStyle = colour;
      ctx.fill();
    }
  }

  // The cameras a view shows: the selected rig's own, or, for a view no camera has (the fused
  // world), every rig's.
  function shownPoses() {
    if (selectedRig && poses.has(selectedRig)) return [[selectedRig, poses.get(selectedRig)]];
    return [...poses.entries()];
  }

  // A camera in a view: its centre, and its view frustum out to just past the cube (the edges
  // from the centre through the image corners, and the far rectangle), projected on the view.
  function drawCameras(ctx, view, px, py, cameras) {
    const [a, b] = view.axes;
    const drawn = {};
    ctx.lineWidth = 1;
    ctx.font = "10px system-ui, sans-serif";
    for (const [id, pose] of cameras) {
      const c = pose.position_world_m;
      const depth = Math.hypot(c[0], c[1], c[2]) + CUBE_HALF_M;
      const far = pose.view_corners_world_m.map((q) => [0, 1, 2].map((i) => c[i] + depth * (q[i] - c[i])));
      ctx.strokeStyle = CAMERA_COLOUR;
      ctx.globalAlpha = 0.55;
      ctx.beginPath();
      for (const q of far) { ctx.moveTo(px(c[a]), py(c[b])); ctx.lineTo(px(q[a]), py(q[b])); }
      far.forEach((q, i) => (i ? ctx.lineTo : ctx.moveTo).call(ctx, px(q[a]), py(q[b])));
      ctx.closePath();
      ctx.stroke();
      ctx.globalAlpha = 1;
      const x = px(c[a]), y = py(c[b]);
      ctx.fillStyle = CAMERA_COLOUR;
      ctx.fillRect(x - 4, y - 4, 8, 8);
      ctx.fillStyle = OTHER_LABEL;
      ctx.textAlign = "left";
      ctx.fillText(id, x + 7, y + 12);
      drawn[id] = [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
    }
    view.canvas.dataset.cameras = JSON.stringify(drawn);
  }

  function drawView(view, rig) {
    const { canvas, axes: [a, b], names } = view;
    const { ctx, width, height } = sizeCanvas(canvas);
    ctx.fillStyle = VIEW_BACKGROUND;
    ctx.fillRect(0, 0, width, height);
    const cameras = shownPoses();
    const { lo, hi } = growExtent(view, rig, cameras);
    const pad = 26;
    const scale = Math.min((width - 2 * pad) / (hi[0] - lo[0]), (height - 2 * pad) / (hi[1] - lo[1]));
    const mid = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2];
    const px = (u) => width / 2 + (u - mid[0]) * scale;
    const py = (v) => height / 2 - (v - mid[1]) * scale;  // world up is screen up

    // grid every 0.5 m, labelled every metre
    ctx.lineWidth = 1;
    ctx.font = "11px system-ui, sans-serif";
    ctx.textBaseline = "middle";
    const left = mid[0] - width / 2 / scale, right = mid[0] + width / 2 / scale;
    const bottom = mid[1] - height / 2 / scale, top = mid[1] + height / 2 / scale;
    for (let u = Math.ceil(left * 2) / 2; u <= right; u += 0.5) {
      ctx.strokeStyle = Math.abs(u) < 1e-9 ? "#2f3f52" : "#1a2430";
      ctx.beginPath(); ctx.moveTo(px(u), 0); ctx.lineTo(px(u), height); ctx.stroke();
      if (Number.isInteger(u)) { ctx.fillStyle = "#5b6b7e"; ctx.textAlign = "center"; ctx.fillText(u.toFixed(0), px(u), height - 9); }
    }
    for (let v = Math.ceil(bottom * 2) / 2; v <= top; v += 0.5) {
      ctx.strokeStyle = Math.abs(v) < 1e-9 ? "#2f3f52" : "#1a2430";
      ctx.beginPath(); ctx.moveTo(0, py(v)); ctx.lineTo(width, py(v)); ctx.stroke();
      if (Number.isInteger(v)) { ctx.fillStyle = "#5b6b7e"; ctx.textAlign = "left"; ctx.fillText(v.toFixed(0), 6, py(v)); }
    }
    // the observed 2 m cube
    ctx.setLineDash([5, 4]);
    ctx.strokeStyle = "#3b4d63";
    ctx.strokeRect(px(-CUBE_HALF_M), py(CUBE_HALF_M), 2 * CUBE_HALF_M * scale, 2 * CUBE_HALF_M * scale);
    ctx.setLineDash([]);
    ctx.fillStyle = "#7c8da1";
    ctx.textAlign = "right";
    ctx.fillText(names[0] + " →", width - 8, height - 9);
    ctx.textAlign = "left";
    ctx.fillText("↑ " + names[1], 6, 12);
    drawCameras(ctx, view, px, py, cameras);

    const positions = {};
    const classes = {};
    let trailPoints = 0;
    const update = rig && rig.update;
    // Others first, drones over them: no bird, airplane or helicopter hides where a drone is.
    const tracks = update ? update.data.filter(shown).sort(byProminence).reverse() : [];
    // An object off the window (an airplane far out) is drawn at its edge, where it lies.
    const edge = 8;
    const clampX = (x) => Math.min(width - edge, Math.max(edge, x));
    const clampY = (y) => Math.min(height - edge, Math.max(edge, y));
    // Lines first, markers and labels over them: no trail hides where a track is.
    for (const track of tracks) {
      const drone = isDrone(track);
      const colour = drone ? STATUS_COLOURS[track.status] || "#ffffff" : CLASS_STYLES[classOf(track)].colour;
      const trail = rig.trails.get(track.id) || [];
      trailPoints += trail.length;
      ctx.lineWidth = drone ? 2 : 1.25;
      ctx.strokeStyle = colour;
      for (let i = 1; i < trail.length; i++) {  // older segments fade out
        ctx.globalAlpha = (drone ? 0.6 : 0.3) * (i / trail.length) + 0.06;
        ctx.beginPath();
        ctx.moveTo(px(trail[i - 1].p[a]), py(trail[i - 1].p[b]));
        ctx.lineTo(px(trail[i].p[a]), py(trail[i].p[b]));
        ctx.stroke();
      }
      ctx.globalAlpha = drone ? 1 : 0.6;
      // heading: where the track will be in 0.25 s
      ctx.lineWidth = drone ? 1.5 : 1;
      ctx.beginPath();
      ctx.moveTo(px(track.position[a]), py(track.position[b]));
      ctx.lineTo(px(track.position[a] + 0.25 * track.velocity[a]), py(track.position[b] + 0.25 * track.velocity[b]));
      ctx.stroke();
      ctx.globalAlpha = 1;
    }
    for (const track of tracks) {
      const drone = isDrone(track);
      const x = clampX(px(track.position[a]));
      const y = clampY(py(track.position[b]));
      const colour = drone ? STATUS_COLOURS[track.status] || "#ffffff" : CLASS_STYLES[classOf(track)].colour;
      drawMarker(ctx, classOf(track), x, y, drone ? 5.5 : 4.5, colour, track.status === "lost" || track.predicted,
                 track.predicted);
      ctx.font = drone ? "600 11px system-ui, sans-serif" : "10px system-ui, sans-serif";
      ctx.fillStyle = drone ? "#e5edf5" : OTHER_LABEL;
      // up and right of the marker, or inward where that would leave the view
      const inward = x > width - 32;
      ctx.textAlign = inward ? "right" : "left";
      ctx.fillText(String(track.id), inward ? x - 8 : x + 8, y < 16 ? y + 12 : y - 8);
      positions[track.id] = [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
      classes[track.id] = classOf(track);
    }
    canvas.dataset.classes = JSON.stringify(classes);
    canvas.dataset.positions = JSON.stringify(positions);
    canvas.dataset.count = String(tracks.length);
    canvas.dataset.trailPoints = String(trailPoints);
    canvas.dataset.seq = update ? String(update.seq) : "";
  }

  // A view's tooltip: the track under the pointer (the nearest drawn within 10 px).
  for (const view of views) {
    view.canvas.addEventListener("mousemove", (event) => {
      const rig = selectedRig ? rigs.get(selectedRig) : null;
      const positions = JSON.parse(view.canvas.dataset.positions || "{}");
      let nearest = null;
      let best = 10;
      for (const [id, [x, y]] of Object.entries(positions)) {
        const d = Math.hypot(x - event.offsetX, y - event.offsetY);
        if (d < best) { best = d; nearest = Number(id); }
      }
      const track = rig && rig.update && nearest !== null ? rig.update.data.find((t) => t.id === nearest) : null;
      view.canvas.title = track ? describe(track) : "";
    });
  }

  // ---- header and table ------------------------------------------------------------------
  function renderHeader(rig) {
    const update = rig && rig.update;
    $("frame-seq").textContent = update ? String(update.seq) : "–";
    const fps = rig ? frameRate(rig) : null;
    $("frame-rate").textContent = fps === null ? "–" : fps.toFixed(1);
    const drones = update ? update.data.filter(isDrone) : [];
    const confirmed = drones.filter((t) => t.status === "confirmed").length;
    const others = update ? update.data.length - drones.length : 0;
    $("track-count").textContent = update ? `${drones.length} (${confirmed} confirmed)` : "–";
    $("other-count").textContent = String(others);
    $("other-badge").hidden = others === 0;
  }

  const fixed = (value, digits) => (value === null || value === undefined ? "–" : value.toFixed(digits));

  // One line about a track, for tooltips: "12 · bird (80 % of its vote) · confirmed · 1.20 m/s".
  function describe(track) {
    const share = track.class_score !== undefined ? ` (${Math.round(100 * track.class_score)} % of its vote)` : "";
    return `${track.id} · ${classOf(track)}${share} · ${track.status}${track.predicted ? ", predicted" : ""} · `
      + `${fixed(Math.hypot(...track.velocity), 2)} m/s`;
  }

  function cell(row, text, className) {
    const td = row.insertCell();
    td.textContent = text;
    if (className) td.className = className;
    return td;
  }

  function renderTable(rig) {
    const body = $("tracks-table").tBodies[0];
    const update = rig && rig.update;
    const tracks = update ? update.data.filter(shown).sort(byProminence) : [];
    const alerting = new Set();
    for (const pair of alertPairs) for (const id of pair.split("-")) alerting.add(Number(id));
    const rows = document.createDocumentFragment();
    for (const track of tracks) {
      const row = document.createElement("tr");
      row.dataset.trackId = String(track.id);
      row.dataset.status = track.status;
      row.dataset.class = classOf(track);
      row.title = describe(track);
      if (alerting.has(track.id)) row.classList.add("alerting");
      if (!isDrone(track)) row.classList.add("other");
      cell(row, String(track.id), "track-id").style.color = isDrone(track) ? STATUS_COLOURS[track.status] : "";
      const kind = row.insertCell();
      const shape = document.createElement("span");
      shape.className = `shape ${classOf(track)}`;
      kind.append(shape, classOf(track));
      if (track.class_score !== undefined && track.class_score < 1) {
        const share = document.createElement("span");
        share.className = "tag";
        share.textContent = `${Math.round(100 * track.class_score)}%`;
        share.title = "the class's share of the track's vote";
        kind.append(share);
      }
      const status = row.insertCell();
      const pill = document.createElement("span");
      pill.className = `pill ${track.status}`;
      pill.textContent = track.status;
      status.append(pill);
      if (track.predicted) {
        const tag = document.createElement("span");
        tag.className = "tag";
        tag.textContent = "predicted";
        status.append(tag);
      }
      track.position.forEach((v, axis) => { cell(row, fixed(v, 2), "num").dataset.axis = "xyz"[axis]; });
      cell(row, fixed(Math.hypot(...track.velocity), 2) + " m/s", "num");
      cell(row, String(track.age), "num");
      cell(row, String(track.hits), "num");
      rows.append(row);
    }
    body.replaceChildren(rows);
    $("tracks-empty").hidden = tracks.length > 0;
    $("tracks-caption").textContent = update ? `rig ${update.rig_id} · t = ${update.updated_at.toFixed(2)} s` : "";
  }

  // ---- camera preview ----------------------------------------------------------------------
  let shownPreview = null;  // { rig, seq } of the image on screen
  let previewMeta = null;   // the preview JSON of that image
  let previewUrl = null;

  async function refreshPreview() {
    if (!selectedRig) return;
    const rig = selectedRig;
    const wrap = $("preview-wrap");
    let meta;
    try {
      meta = await api(`api/v1/rigs/${encodeURIComponent(rig)}/preview`);
    } catch (error) {
      if (error.status === 404 && rig === selectedRig) {
        wrap.dataset.state = "empty";
        $("preview-caption").textContent = "";
      }
      return;
    }
    if (rig !== selectedRig) return;
    if (!shownPreview || shownPreview.rig !== rig || shownPreview.seq !== meta.seq) {
      // The JPEG of exactly this seq, so the overlay and the image are the same frame.
      const response = await api(`api/v1/rigs/${encodeURIComponent(rig)}/preview.jpg?seq=${meta.seq}`, { raw: true });
      const url = URL.createObjectURL(await response.blob());
      const img = $("preview-img");
      await new Promise((resolve, reject) => { img.onload = resolve; img.onerror = reject; img.src = url; });
      if (previewUrl) URL.revokeObjectURL(previewUrl);
      previewUrl = url;
      img.dataset.seq = String(meta.seq);
      shownPreview = { rig, seq: meta.seq };
    }
    previewMeta = meta;
    wrap.dataset.state = meta.age_s > 5 ? "stale" : "live";
    const tracks = meta.tracks === null ? "tracks pending" : `${meta.tracks.length} tracks`;
    const age = meta.age_s > 5 ? ` · ${meta.age_s.toFixed(0)} s old` : "";
    $("preview-caption").textContent = `frame ${meta.seq} · ${meta.detections.length} detections · ${tracks}${age}`;
    drawPreviewOverlay();
  }

  function drawPreviewOverlay() {
    const canvas = $("preview-overlay");
    const { ctx, width, height } = sizeCanvas(canvas);
    ctx.clearRect(0, 0, width, height);
    const meta = previewMeta;
    if (!meta) { canvas.dataset.trackIds = ""; return; }
    // object-fit: contain - the image is centred with bars on the long side
    const s = Math.min(width / meta.width, height / meta.height);
    const ox = (width - meta.width * s) / 2;
    const oy = (height - meta.height * s) / 2;
    const rect = (box) => [ox + box[0] * s, oy + box[1] * s, (box[2] - box[0]) * s, (box[3] - box[1]) * s];
    ctx.lineWidth = 1;
    ctx.strokeStyle = "rgba(255, 255, 255, 0.55)";
    ctx.setLineDash([3, 3]);
    for (const detection of meta.detections) ctx.strokeRect(...rect(detection.box));
    ctx.setLineDash([]);
    const drawn = [];
    ctx.font = "600 11px system-ui, sans-serif";
    ctx.textBaseline = "bottom";
    ctx.textAlign = "left";
    // Others first and thinner, drones over them.
    for (const track of (meta.tracks || []).filter(shown).sort(byProminence).reverse()) {
      if (!track.box) continue;
      const [x, y, w, h] = rect(track.box);
      const drone = isDrone(track);
      const colour = drone ? STATUS_COLOURS[track.status] || "#ffffff" : CLASS_STYLES[classOf(track)].colour;
      ctx.lineWidth = drone ? 2 : 1.25;
      ctx.strokeStyle = colour;
      ctx.strokeRect(x, y, w, h);
      const label = drone ? String(track.id) : `${track.id} ${classOf(track)}`;
      const labelWidth = ctx.measureText(label).width + 8;
      ctx.fillStyle = colour;
      ctx.fillRect(x - 1, y - 15, labelWidth, 15);
      ctx.fillStyle = "#0b1017";
      ctx.fillText(label, x + 3, y - 2);
      drawn.push(track.id);
    }
    canvas.dataset.trackIds = drawn.sort((p, q) => p - q).join(",");
  }

  // ---- analytics ---------------------------------------------------------------------------
  function figure(list, name, value, unit) {
    const box = document.createElement("div");
    const dt = document.createElement("dt");
    dt.textContent = name;
    const dd = document.createElement("dd");
    dd.textContent = value;
    if (unit) {
      const small = document.createElement("small");
      small.textContent = " " + unit;
      dd.append(small);
    }
    box.append(dt, dd);
    list.append(box);
  }

  const vec = (v, digits) => (v ? v.map((x) => x.toFixed(digits)).join(", ") : "–");

  async function refreshAnalytics() {
    if (!selectedRig) return;
    const body = await api(`api/v1/analytics?rig=${encodeURIComponent(selectedRig)}`);
    renderSwarm(body.data[0]);
  }

  function renderSwarm(swarm) {
    // What the figures count: the service's analytics_classes (drones unless configured).
    const counted = swarm ? swarm.classes : [DRONE];
    $("swarm-caption").textContent = counted.length === Object.keys(CLASS_STYLES).length
      ? "confirmed tracks of every class" : `confirmed ${counted.map((c) => c + "s").join(", ")}`;
    const figures = document.createDocumentFragment();
    figure(figures, "Tracks", swarm ? String(swarm.count) : "–");
    figure(figures, "Mean nearest neighbour", swarm ? fixed(swarm.mean_nearest_neighbour_m, 2) : "–", "m");
    figure(figures, "Centroid", swarm ? vec(swarm.centroid, 2) : "–", "m");
    figure(figures, "Extent", swarm ? vec(swarm.extent, 2) : "–", "m");
    figure(figures, "Density", swarm ? fixed(swarm.density_per_m3, 2) : "–", "/m³");
    figure(figures, "Polarisation", swarm ? fixed(swarm.polarisation, 2) : "–");
    $("swarm-figures").replaceChildren(figures);
    const alerts = $("alerts");
    const items = document.createDocumentFragment();
    alertPairs = new Set();
    for (const a of swarm ? swarm.close_approaches.slice(0, 8) : []) {
      alertPairs.add(`${a.track_a}-${a.track_b}`);
      const li = document.createElement("li");
      li.className = "alert";
      const pair = document.createElement("b");
      pair.textContent = `${a.track_a} ↔ ${a.track_b}`;
      li.append(pair, a.time_to_closest_s > 0
        ? ` in ${a.time_to_closest_s.toFixed(2)} s: ${a.closest_distance_m.toFixed(2)} m (now ${a.distance_now_m.toFixed(2)} m)`
        : ` ${a.distance_now_m.toFixed(2)} m apart, closest now`);
      items.append(li);
    }
    if (swarm && swarm.close_approaches_total > 8) {
      const li = document.createElement("li");
      li.className = "empty";
      li.textContent = `and ${swarm.close_approaches_total - 8} more`;
      items.append(li);
    }
    if (!items.childNodes.length) {
      const li = document.createElement("li");
      li.className = "empty";
      li.textContent = "None predicted.";
      items.append(li);
    }
    alerts.replaceChildren(items);
  }

  // ---- services and health -----------------------------------------------------------------
  function duration(seconds) {
    if (seconds < 60) return `${seconds.toFixed(0)} s`;
    if (seconds < 3600) return `${Math.floor(seconds / 60)} min`;
    return `${(seconds / 3600).toFixed(1)} h`;
  }

  function throughput(service) {
    const main = MAIN_COUNTER[service.service];
    const name = main in service.rates ? main
      : Object.keys(service.rates).sort((p, q) => service.rates[q] - service.rates[p])[0];
    return name === undefined ? "–" : `${service.rates[name].toFixed(1)}/s ${name}`;
  }

  function latency(service) {
    const parts = Object.entries(service.latency).map(([stage, l]) =>
      `${stage} ${fixed(l.p50_ms, 1)} / ${fixed(l.p95_ms, 1)} ms`);
    return parts.length ? parts.join(" · ") : "–";
  }

  async function refreshHealth() {
    const health = await api("health");  // never needs the key
    const badge = $("api-health");
    badge.dataset.state = health.status === "ok" ? "ok" : "degraded";
    $("api-health-text").textContent = `api ${health.status} · ${health.db_rows.toLocaleString()} rows`;
    badge.title = health.bus_connected ? "bus connected" : "bus disconnected";
  }

  async function refreshServices() {
    const services = await api("api/v1/services");
    const body = $("services-table").tBodies[0];
    const rows = document.createDocumentFragment();
    for (const service of services.data) {
      const row = document.createElement("tr");
      row.dataset.service = service.service;
      row.dataset.up = String(service.up);
      const dot = document.createElement("span");
      dot.className = `dot ${service.up ? "up" : "down"}`;
      dot.title = service.up ? "up" : `no report for ${service.report_age_s.toFixed(0)} s`;
      row.insertCell().append(dot);
      cell(row, service.service + (rigs.size > 1 ? ` (${service.rig_id})` : ""));
      cell(row, service.instance, "muted");
      cell(row, duration(service.uptime_s), "num");
      cell(row, throughput(service));
      cell(row, latency(service));
      const problems = Object.entries(service.counters).filter(([name, n]) => PROBLEM.test(name) && n > 0);
      cell(row, problems.length ? problems.map(([name, n]) => `${name} ${n}`).join(", ") : "none",
           problems.length ? "problem" : "ok");
      rows.append(row);
    }
    body.replaceChildren(rows);
    $("services-empty").hidden = services.count > 0;
    $("services-caption").textContent = services.count ? `${services.up} of ${services.count} up` : "";
  }

  async function refreshRigs() {
    const body = await api("api/v1/rigs");
    for (const rig of body.data) {
      rigState(rig.rig_id);
      if (rig.pose) poses.set(rig.rig_id, rig.pose);
    }
    scheduleRender();
    if (!selectedRig && body.data.length) selectRig(body.data[0].rig_id);
    else if (selectedRig) addRigOption(selectedRig);
  }

  // ---- start ---------------------------------------------------------------------------------
  function every(ms, task) {
    const run = async () => {
      try { await task(); } catch (error) { if (!(error instanceof HttpError)) console.warn(error); }
      setTimeout(run, ms);
    };
    run();
  }

  if (selectedRig) rigState(selectedRig);
  window.addEventListener("resize", scheduleRender);
  connectStream();
  every(POLL_RIGS_MS, refreshRigs);
  every(POLL_PREVIEW_MS, refreshPreview);
  every(POLL_ANALYTICS_MS, refreshAnalytics);
  every(POLL_SERVICES_MS, refreshServices);
  every(POLL_SERVICES_MS, refreshHealth);
  renderSwarm(null);
  scheduleRender();
})();
