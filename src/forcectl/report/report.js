// forcectl report: drives meshcat's viewer and the Plotly figures from one time line.
//
// A time step costs one frame's transforms of the robot shown, a readout and moving the plots'
// cursor overlays (plain elements over the figures: no figure is redrawn). Slider input events are
// coalesced to at most one step per animation frame.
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
  function split(path) { return path.split("/").filter(function (s) { return s.length; }); }

  // ------------------------------------------------------------------ 3D view (meshcat)
  var pane = document.getElementById("scene-pane");
  var viewer = new MeshCat.Viewer(pane);
  var baseSize = viewer.set_3d_pane_size.bind(viewer);
  viewer.set_3d_pane_size = function () { baseSize(pane.clientWidth, pane.clientHeight); };
  viewer.set_3d_pane_size();
  S.commands.forEach(function (c) { viewer.handle_command_bytearray(bytes(c)); });
  // triangle lists come without normals: compute them once, so that the meshes are lit
  viewer.scene.traverse(function (o) {
    if (o.isMesh && o.geometry && o.geometry.getAttribute && !o.geometry.getAttribute("normal")) {
      o.geometry.computeVertexNormals();
    }
  });
  // meshcat's own 20 m grid is replaced by the floor drawn with the scene (z = 0, 0.1 m squares)
  viewer.set_property(["Grid"], "visible", false);
  // world (z up) -> the camera's parent frame (meshcat's "rotated", y up): (x, y, z) -> (x, z, -y)
  function rot(p) { return [p[0], p[2], -p[1]]; }
  var cp = rot(S.camera.position), ct = rot(S.camera.target);
  viewer.camera.position.set(cp[0], cp[1], cp[2]);
  viewer.controls.target.set(ct[0], ct[1], ct[2]);
  viewer.controls.update();

  var T = S.t, N = T.length;
  var M4 = new viewer.camera.matrix.constructor();  // THREE.Matrix4, reused
  function node(path) { return viewer.scene_tree.find(split(path)).object; }
  function setT(obj, m) { M4.fromArray(m); M4.decompose(obj.position, obj.quaternion, obj.scale); }
  var objects = S.objects.map(function (o) { return { obj: node(o.path), m: f32(o.data), track: o.track || 0 }; });
  var arrows = S.arrows.map(function (a) {
    return { shaft: node(a.shaft), head: node(a.head), hl: a.head_length, tip: f32(a.tip), v: f32(a.vector),
             track: a.track || 0 };
  });
  var buf = new Float64Array(16);
  function placeArrow(a, k) {
    var tx = a.tip[3 * k], ty = a.tip[3 * k + 1], tz = a.tip[3 * k + 2];
    var vx = a.v[3 * k], vy = a.v[3 * k + 1], vz = a.v[3 * k + 2];
    var L = Math.sqrt(vx * vx + vy * vy + vz * vz);
    if (!(L > 1e-5) || !isFinite(tx)) {  // nothing to draw: hide both parts
      a.shaft.visible = false; a.head.visible = false; return;
    }
    a.shaft.visible = true; a.head.visible = true;
    var dx = vx / L, dy = vy / L, dz = vz / L;
    // a unit vector e not parallel to d; X = e x d normalised, Z = X x d  (columns X, d, Z)
    var ex = Math.abs(dz) < 0.9 ? 0 : 1, ey = 0, ez = Math.abs(dz) < 0.9 ? 1 : 0;
    var Xx = ey * dz - ez * dy, Xy = ez * dx - ex * dz, Xz = ex * dy - ey * dx;
    var n = Math.sqrt(Xx * Xx + Xy * Xy + Xz * Xz); Xx /= n; Xy /= n; Xz /= n;
    var Zx = Xy * dz - Xz * dy, Zy = Xz * dx - Xx * dz, Zz = Xx * dy - Xy * dx;
    var hl = Math.min(a.hl, 0.5 * L), ls = L - hl;
    // the arrow starts at the contact point (the force the robot applies there)
    setT(a.shaft, [Xx, Xy, Xz, 0, dx * ls, dy * ls, dz * ls, 0, Zx, Zy, Zz, 0,
                   tx + dx * ls / 2, ty + dy * ls / 2, tz + dz * ls / 2, 1]);
    setT(a.head, [Xx, Xy, Xz, 0, dx * hl, dy * hl, dz * hl, 0, Zx, Zy, Zz, 0,
                  tx + dx * (ls + hl / 2), ty + dy * (ls + hl / 2), tz + dz * (ls + hl / 2), 1]);
  }

  // ------------------------------------------------------------------ which robot (compare)
  var shown = 0;
  var select = document.getElementById("robot-select");
  function showTrack(i) {
    shown = i;
    S.markers.forEach(function (mk, j) { node(mk.root).visible = (j === i); });
    if (current >= 0) setFrame(current);
  }
  if (select) select.addEventListener("change", function () { showTrack(+select.value); });

  var current = -1, steps = 0;
  function setFrame(k) {
    k = Math.max(0, Math.min(N - 1, k | 0));
    current = k;
    steps++;
    var b = 12 * k;
    for (var i = 0; i < objects.length; i++) {
      var o = objects[i];
      if (o.track !== shown) continue;
      var m = o.m;
      buf[0] = m[b]; buf[1] = m[b + 4]; buf[2] = m[b + 8]; buf[3] = 0;
      buf[4] = m[b + 1]; buf[5] = m[b + 5]; buf[6] = m[b + 9]; buf[7] = 0;
      buf[8] = m[b + 2]; buf[9] = m[b + 6]; buf[10] = m[b + 10]; buf[11] = 0;
      buf[12] = m[b + 3]; buf[13] = m[b + 7]; buf[14] = m[b + 11]; buf[15] = 1;
      setT(o.obj, buf);
    }
    arrows.forEach(function (a) { if (a.track === shown) placeArrow(a, k); });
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
    values[name] = { lambda: v.lambda.map(arr), lambda_d: v.lambda_d.map(arr), ex: arr(v.ex), t_end: v.t_end };
  });
  var names = Object.keys(values);
  var m = names.length ? values[names[0]].lambda.length : 0;
  function sub(j) { return m > 1 ? String(j + 1) : ""; }
  var ro = document.getElementById("readout");
  var head = "<tr><th></th>";
  for (var j = 0; j < m; j++) head += "<th>λ" + sub(j) + " [N]</th><th>λ_d" + sub(j) + " [N]</th>";
  head += "<th>‖x−x_d‖ [m]</th></tr>";
  function readout(k) {
    var rows = [head];
    names.forEach(function (name, i) {
      var v = values[name], ended = T[k] > v.t_end + 1e-9;
      var row = "<tr" + (names.length > 1 && i === shown ? " class='shown'" : "") + "><th>" + name + "</th>";
      for (var j = 0; j < v.lambda.length; j++) {
        row += "<td>" + v.lambda[j][k].toFixed(2) + "</td><td>" + v.lambda_d[j][k].toFixed(2) + "</td>";
      }
      rows.push(row + "<td>" + v.ex[k].toExponential(2) + (ended ? " (run ended)" : "") + "</td></tr>");
    });
    ro.innerHTML = "<table class='kv'>" + rows.join("") + "</table>";
  }

  // ------------------------------------------------------------------ plots, with cursor overlays
  var plots = [];
  function placeCursors(p, t) {
    var fl = p.div._fullLayout;
    if (!fl || !fl._subplots) return;
    var subs = fl._subplots.cartesian || [];
    while (p.lines.length < subs.length) {
      var el = document.createElement("div");
      el.className = "cursor";
      p.holder.appendChild(el);
      p.lines.push(el);
    }
    subs.forEach(function (id, i) {
      var mm = /^x(\d*)y(\d*)$/.exec(id), xa = fl["xaxis" + mm[1]], ya = fl["yaxis" + mm[2]], el = p.lines[i];
      var r = xa.range, lo = Math.min(r[0], r[1]), hi = Math.max(r[0], r[1]);
      if (!(t >= lo && t <= hi)) { el.style.display = "none"; return; }
      el.style.display = "block";
      el.style.left = (p.div.offsetLeft + xa._offset + xa.l2p(t)) + "px";
      el.style.top = (p.div.offsetTop + ya._offset) + "px";
      el.style.height = ya._length + "px";
    });
    p.t = t;
  }
  R.figures.forEach(function (f) {
    var div = document.getElementById("plot-" + f.id);
    var fig = f.figure;
    var holder = div.parentNode;
    holder.classList.add("has-cursor");
    Plotly.newPlot(div, fig.data, fig.layout, { responsive: true, displaylogo: false });
    var p = { div: div, holder: holder, lines: [], t: T[0] };
    plots.push(p);
    div.on("plotly_click", function (ev) {
      if (ev && ev.points && ev.points.length) seek(+ev.points[0].x);
    });
    div.on("plotly_afterplot", function () { placeCursors(p, p.t); });  // zoom, resize, legend clicks
  });
  function cursor(t) { plots.forEach(function (p) { placeCursors(p, t); }); }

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
  var pendingStep = null;
  slider.addEventListener("input", function () {
    var first = pendingStep === null;
    pendingStep = +slider.value;
    if (first) requestAnimationFrame(function () { var k = pendingStep; pendingStep = null; setFrame(k); });
  });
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
  function pause() { playing = false; playBtn.textContent = "▶ play"; }
  playBtn.addEventListener("click", function () { if (playing) pause(); else play(); });
  document.querySelectorAll("a.ev").forEach(function (a) {
    a.addEventListener("click", function (e) { e.preventDefault(); seek(+a.getAttribute("data-t")); });
  });

  showTrack(0);
  setFrame(0);
  window.forcectlReport = { setFrame: setFrame, seek: seek, frames: N, times: T, play: play, pause: pause,
                            viewer: viewer, showTrack: showTrack, markers: S.markers,
                            cursorX: function (id) {  // the cursor overlays' time, per figure (for tests)
                              var p = plots.filter(function (q) { return q.div.id === "plot-" + id; })[0];
                              return p ? p.t : null; },
                            ready: true };
  Object.defineProperty(window.forcectlReport, "steps", { get: function () { return steps; } });
})();
