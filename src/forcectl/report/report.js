// forcectl report: drives meshcat's viewer and the Plotly figures from one time line.
(function () {
  "use strict";
  var R = JSON.parse(document.getElementById("forcectl-data").textContent);
  var S = R.scene;

  function bytes(b64) {
    var s = atob(b64), u = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u;
  }
  function f32(b64) { return new Float32Array(bytes(b64).buffer); }
  function arr(v) { return (v && v.bdata !== undefined) ? f32(v.bdata) : v; }

  // ------------------------------------------------------------------ 3D view (meshcat)
  var pane = document.getElementById("scene-pane");
  var viewer = new MeshCat.Viewer(pane);
  var baseSize = viewer.set_3d_pane_size.bind(viewer);
  viewer.set_3d_pane_size = function () { baseSize(pane.clientWidth, pane.clientHeight); };
  viewer.set_3d_pane_size();
  S.commands.forEach(function (c) { viewer.handle_command_bytearray(bytes(c)); });
  // world (z up) -> the camera's parent frame (meshcat's "rotated", y up): (x, y, z) -> (x, z, -y)
  function rot(p) { return [p[0], p[2], -p[1]]; }
  var cp = rot(S.camera.position), ct = rot(S.camera.target);
  viewer.camera.position.set(cp[0], cp[1], cp[2]);
  viewer.controls.target.set(ct[0], ct[1], ct[2]);
  viewer.controls.update();

  var T = S.t, N = T.length;
  var objects = S.objects.map(function (o) { return { path: o.path, m: f32(o.data) }; });
  var arrows = S.arrows.map(function (a) {
    return { shaft: a.shaft, head: a.head, hl: a.head_length, tip: f32(a.tip), v: f32(a.vector) };
  });

  function setT(path, m) { viewer.handle_command({ type: "set_transform", path: path, matrix: m }); }
  function placeArrow(a, k) {
    var tx = a.tip[3 * k], ty = a.tip[3 * k + 1], tz = a.tip[3 * k + 2];
    var vx = a.v[3 * k], vy = a.v[3 * k + 1], vz = a.v[3 * k + 2];
    var L = Math.sqrt(vx * vx + vy * vy + vz * vz);
    if (!(L > 1e-5) || !isFinite(tx)) {  // nothing to draw: collapse both parts
      var z = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1];
      setT(a.shaft, z); setT(a.head, z); return;
    }
    var dx = vx / L, dy = vy / L, dz = vz / L;
    // a unit vector e not parallel to d; X = e x d normalised, Z = X x d  (columns X, d, Z)
    var ex = Math.abs(dz) < 0.9 ? 0 : 1, ey = 0, ez = Math.abs(dz) < 0.9 ? 1 : 0;
    var Xx = ey * dz - ez * dy, Xy = ez * dx - ex * dz, Xz = ex * dy - ey * dx;
    var n = Math.sqrt(Xx * Xx + Xy * Xy + Xz * Xz); Xx /= n; Xy /= n; Xz /= n;
    var Zx = Xy * dz - Xz * dy, Zy = Xz * dx - Xx * dz, Zz = Xx * dy - Xy * dx;
    var hl = Math.min(a.hl, 0.5 * L), ls = L - hl;
    // the arrow starts at the contact point (the force the robot applies there)
    var ox = tx, oy = ty, oz = tz;
    setT(a.shaft, [Xx, Xy, Xz, 0, dx * ls, dy * ls, dz * ls, 0, Zx, Zy, Zz, 0,
                   ox + dx * ls / 2, oy + dy * ls / 2, oz + dz * ls / 2, 1]);
    setT(a.head, [Xx, Xy, Xz, 0, dx * hl, dy * hl, dz * hl, 0, Zx, Zy, Zz, 0,
                  ox + dx * (ls + hl / 2), oy + dy * (ls + hl / 2), oz + dz * (ls + hl / 2), 1]);
  }

  var current = -1;
  function setFrame(k) {
    k = Math.max(0, Math.min(N - 1, k | 0));
    current = k;
    objects.forEach(function (o) {
      var m = o.m, b = 12 * k;
      setT(o.path, [m[b], m[b + 4], m[b + 8], 0, m[b + 1], m[b + 5], m[b + 9], 0,
                    m[b + 2], m[b + 6], m[b + 10], 0, m[b + 3], m[b + 7], m[b + 11], 1]);
    });
    arrows.forEach(function (a) { placeArrow(a, k); });
    viewer.set_dirty();
    slider.value = k;
    tlabel.textContent = "t = " + T[k].toFixed(3) + " s";
    readout(k);
    cursor(T[k]);
  }

  // ------------------------------------------------------------------ readout
  var values = {};
  Object.keys(R.values).forEach(function (name) {
    var v = R.values[name];
    values[name] = { lambda: arr(v.lambda), lambda_d: arr(v.lambda_d), ex: arr(v.ex), t_end: v.t_end };
  });
  var ro = document.getElementById("readout");
  function readout(k) {
    var rows = ["<tr><th></th><th>λ [N]</th><th>λ_d [N]</th><th>‖x−x_d‖ [m]</th></tr>"];
    Object.keys(values).forEach(function (name) {
      var v = values[name], ended = T[k] > v.t_end + 1e-9;
      rows.push("<tr><th>" + name + "</th><td>" + v.lambda[k].toFixed(2) + "</td><td>" + v.lambda_d[k].toFixed(2) +
                "</td><td>" + v.ex[k].toExponential(2) + (ended ? " (run ended)" : "") + "</td></tr>");
    });
    ro.innerHTML = "<table class='kv'>" + rows.join("") + "</table>";
  }

  // ------------------------------------------------------------------ plots
  var plots = [];
  R.figures.forEach(function (f) {
    var div = document.getElementById("plot-" + f.id);
    var fig = f.figure;
    Plotly.newPlot(div, fig.data, fig.layout, { responsive: true, displaylogo: false });
    var idx = [];
    (fig.layout.shapes || []).forEach(function (s, i) { if (s.name === "cursor") idx.push(i); });
    plots.push({ div: div, cursor: idx });
    div.on("plotly_click", function (ev) {
      if (ev && ev.points && ev.points.length) seek(+ev.points[0].x);
    });
  });
  var lastCursor = 0, pendingCursor = null;
  function cursor(t) {
    var now = performance.now();
    if (playing && now - lastCursor < 100) { pendingCursor = t; return; }  // ~10 Hz while playing
    lastCursor = now; pendingCursor = null;
    plots.forEach(function (p) {
      var u = {};
      p.cursor.forEach(function (i) { u["shapes[" + i + "].x0"] = t; u["shapes[" + i + "].x1"] = t; });
      Plotly.relayout(p.div, u);
    });
  }

  // ------------------------------------------------------------------ time line
  var slider = document.getElementById("slider"), tlabel = document.getElementById("tlabel");
  var playBtn = document.getElementById("play"), speed = document.getElementById("speed");
  function indexOf(t) {
    var lo = 0, hi = N - 1;
    if (t <= T[0]) return 0;
    if (t >= T[hi]) return hi;
    while (hi - lo > 1) { var mid = (lo + hi) >> 1; if (T[mid] <= t) lo = mid; else hi = mid; }
    return (t - T[lo] < T[hi] - t) ? lo : hi;
  }
  function seek(t) { setFrame(indexOf(t)); }
  slider.addEventListener("input", function () { setFrame(+slider.value); });
  var playing = false, tPlay = 0, wall = 0;
  function tick(now) {
    if (!playing) return;
    tPlay += (now - wall) / 1000 * (+speed.value); wall = now;
    if (tPlay >= T[N - 1]) { tPlay = T[N - 1]; setFrame(N - 1); pause(); return; }
    setFrame(indexOf(tPlay));
    requestAnimationFrame(tick);
  }
  function play() {
    if (current >= N - 1) current = 0;
    playing = true; tPlay = T[Math.max(current, 0)]; wall = performance.now();
    playBtn.textContent = "❚❚ pause"; requestAnimationFrame(tick);
  }
  function pause() {
    playing = false; playBtn.textContent = "▶ play";
    if (pendingCursor !== null) cursor(pendingCursor);
  }
  playBtn.addEventListener("click", function () { if (playing) pause(); else play(); });
  document.querySelectorAll("a.ev").forEach(function (a) {
    a.addEventListener("click", function (e) { e.preventDefault(); seek(+a.getAttribute("data-t")); });
  });

  setFrame(0);
  window.forcectlReport = { setFrame: setFrame, seek: seek, frames: N, times: T, play: play, pause: pause,
                            viewer: viewer, ready: true };
})();
