// mocap2joints view: draws frame k of the trial from the one embedded data block.
// Arrays are little-endian int16 (value = int * scale, -32768 = missing) or float32,
// base64-encoded; nothing is fetched.  See mocap2joints/evaluation/view.py.
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("m2j-data").textContent);

  function bytes(b64) {
    const bin = atob(b64);
    const u = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
    return u.buffer;
  }
  function i16(a) {
    const v = new Int16Array(bytes(a.data));
    const out = new Float32Array(v.length);
    for (let i = 0; i < v.length; i++) out[i] = v[i] === -32768 ? NaN : v[i] * a.scale;
    return out;
  }
  function f32(a) { return new Float32Array(bytes(a.data)); }

  const F = D.n_frames, M = D.markers.length, NDOF = D.dofs.length;
  const time = f32(D.time), frames = f32(D.frames);
  const meas = i16(D.measured), mmk = i16(D.model_markers), mpt = i16(D.model_points);
  const resid = i16(D.residual), ang = i16(D.angles), T = f32(D.T_lab_palm);
  const state = new Int8Array(bytes(D.state.data));
  const P = D.model_points.shape[1];
  const S = D.state_codes;
  const rejByFrame = {};
  D.rejected.k.forEach(function (k, i) {
    (rejByFrame[k] = rejByFrame[k] || []).push(i);
  });
  const swapByFrame = {};
  D.swaps.k.forEach(function (k, i) { swapByFrame[k] = [D.swaps.a[i], D.swaps.b[i]]; });
  const cmax = D.info.max_marker_mm || 10;
  const REJ_COLOR = "#7b3294", SWAP_COLOR = "#e7298a";

  // palm <-> lab (lab positions are relative to the trial's centre) ------------
  function toLab(k, x, y, z) {  // S_H point [mm] -> S_MC
    const o = 12 * k;
    return [T[o] * x + T[o + 1] * y + T[o + 2] * z + T[o + 9],
            T[o + 3] * x + T[o + 4] * y + T[o + 5] * z + T[o + 10],
            T[o + 6] * x + T[o + 7] * y + T[o + 8] * z + T[o + 11]];
  }
  function toPalm(k, x, y, z) {  // S_MC point -> S_H (R^T (p - t))
    const o = 12 * k;
    const a = x - T[o + 9], b = y - T[o + 10], c = z - T[o + 11];
    return [T[o] * a + T[o + 3] * b + T[o + 6] * c,
            T[o + 1] * a + T[o + 4] * b + T[o + 7] * c,
            T[o + 2] * a + T[o + 5] * b + T[o + 8] * c];
  }
  let mode = "palm";
  function meas3(k, m) {
    const o = 3 * (k * M + m);
    const p = [meas[o], meas[o + 1], meas[o + 2]];
    return mode === "lab" ? p : toPalm(k, p[0], p[1], p[2]);
  }
  function model3(arr, n, k, i) {
    const o = 3 * (k * n + i);
    return mode === "palm" ? [arr[o], arr[o + 1], arr[o + 2]] : toLab(k, arr[o], arr[o + 1], arr[o + 2]);
  }
  function nn(v) { return Number.isFinite(v) ? v : null; }

  const SYMBOL = {};
  SYMBOL[S.measured] = "circle"; SYMBOL[S.filled] = "diamond-open";
  SYMBOL[S.spike_filled] = "square-open"; SYMBOL[S.missing] = "circle";

  function traces3d(k) {
    const bx = [], by = [], bz = [];
    D.bones.forEach(function (b) {
      const p = model3(mpt, P, k, b[0]), q = model3(mpt, P, k, b[1]);
      bx.push(nn(p[0]), nn(q[0]), null); by.push(nn(p[1]), nn(q[1]), null); bz.push(nn(p[2]), nn(q[2]), null);
    });
    const mx = [], my = [], mz = [];
    const sx = [], sy = [], sz = [], sc = [], ss = [], st = [];
    for (let m = 0; m < M; m++) {
      const p = model3(mmk, M, k, m);
      mx.push(nn(p[0])); my.push(nn(p[1])); mz.push(nn(p[2]));
      const s = state[k * M + m];
      // a sample rejected by robust IK is drawn apart (its raw position, trace 4)
      const q = s === S.missing || s === S.rejected ? [NaN, NaN, NaN] : meas3(k, m);
      const r = resid[k * M + m];
      sx.push(nn(q[0])); sy.push(nn(q[1])); sz.push(nn(q[2]));
      sc.push(Number.isFinite(r) ? r : 0); ss.push(SYMBOL[s]);
      const what = s === S.filled ? "filled (gap)" : s === S.spike_filled ? "spike removed, filled"
        : s === S.missing ? "missing" : s === S.rejected ? "rejected by robust IK" : "measured";
      st.push(D.markers[m] + ": " + what + (Number.isFinite(r) ? ", residual " + r.toFixed(2) + " mm" : ""));
    }
    const rx = [], ry = [], rz = [], rt = [];
    (rejByFrame[k] || []).forEach(function (i) {
      const m = D.rejected.m[i], xyz = D.rejected.xyz[i];
      const q = mode === "lab" ? xyz : toPalm(k, xyz[0], xyz[1], xyz[2]);
      rx.push(nn(q[0])); ry.push(nn(q[1])); rz.push(nn(q[2]));
      rt.push(D.markers[m] + ": removed spike (raw sample)");
    });
    // robust IK: rejected samples (raw position) and the two markers of a repaired swap
    const jx = [], jy = [], jz = [], jt = [];
    for (let m = 0; m < M; m++) {
      if (state[k * M + m] !== S.rejected) continue;
      const q = meas3(k, m), r = resid[k * M + m];
      jx.push(nn(q[0])); jy.push(nn(q[1])); jz.push(nn(q[2]));
      jt.push(D.markers[m] + ": rejected by robust IK (raw sample); " +
              (Number.isFinite(r) ? "the IK used a filled value, residual " + r.toFixed(2) + " mm"
                : "missing for the IK"));
    }
    const wx = [], wy = [], wz = [], wt = [];
    const pr = swapByFrame[k];
    if (pr) {
      pr.forEach(function (m, i) {
        const q = state[k * M + m] === S.missing ? [NaN, NaN, NaN] : meas3(k, m);
        wx.push(nn(q[0])); wy.push(nn(q[1])); wz.push(nn(q[2]));
        wt.push(D.markers[m] + ": label swapped with " + D.markers[pr[1 - i]] +
                " in the file (repaired: drawn where the IK used it)");
      });
    }
    // an empty trace loses its legend entry: keep one undrawn (null) point instead
    [[rx, ry, rz, rt], [jx, jy, jz, jt], [wx, wy, wz, wt]].forEach(function (c) {
      if (!c[0].length) { c[0].push(null); c[1].push(null); c[2].push(null); c[3].push(""); }
    });
    return {x: [bx, mx, sx, rx, jx, wx], y: [by, my, sy, ry, jy, wy], z: [bz, mz, sz, rz, jz, wz],
            color: sc, symbol: ss, text: st, rtext: rt, jtext: jt, wtext: wt};
  }

  // ranges: one cube per mode over the whole trial, so the view does not jump ----
  function cube(which) {
    const saved = mode; mode = which;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    const step = Math.max(1, Math.floor(F / 2000));
    for (let k = 0; k < F; k += step) {
      for (let m = 0; m < M; m++) {
        [meas3(k, m), model3(mmk, M, k, m)].forEach(function (p) {
          for (let a = 0; a < 3; a++) if (Number.isFinite(p[a])) { lo[a] = Math.min(lo[a], p[a]); hi[a] = Math.max(hi[a], p[a]); }
        });
      }
    }
    mode = saved;
    if (!Number.isFinite(lo[0])) return [[-100, 100], [-100, 100], [-100, 100]];
    let half = 0;
    for (let a = 0; a < 3; a++) half = Math.max(half, (hi[a] - lo[a]) / 2);
    half = half * 1.08 + 5;
    return [0, 1, 2].map(function (a) { const c = (lo[a] + hi[a]) / 2; return [c - half, c + half]; });
  }
  const ranges = {palm: cube("palm"), lab: cube("lab")};

  function sceneLayout() {
    const r = ranges[mode];
    const name = mode === "palm" ? "S_H" : "S_MC";
    return {
      xaxis: {range: r[0], title: {text: "x [mm] (" + name + ")"}},
      yaxis: {range: r[1], title: {text: "y [mm]"}},
      zaxis: {range: r[2], title: {text: "z [mm]"}},
      aspectmode: "cube",
    };
  }

  // 3D figure ----------------------------------------------------------------
  const gd3 = document.getElementById("m2j-3d");
  const t0 = traces3d(0);
  const data3 = [
    {type: "scatter3d", mode: "lines", name: "model bones", x: t0.x[0], y: t0.y[0], z: t0.z[0],
     line: {color: "#555", width: 6}, connectgaps: false, hoverinfo: "skip"},
    {type: "scatter3d", mode: "markers", name: "model markers", x: t0.x[1], y: t0.y[1], z: t0.z[1],
     marker: {size: 3, color: "#1f4e9c"}, text: D.markers, hoverinfo: "text"},
    {type: "scatter3d", mode: "markers", name: "measured (colour: residual)",
     x: t0.x[2], y: t0.y[2], z: t0.z[2], text: t0.text, hoverinfo: "text",
     marker: {size: 5, color: t0.color, symbol: t0.symbol, cmin: 0, cmax: cmax,
              colorscale: [[0, "#1a9850"], [0.5, "#fee08b"], [1, "#d73027"]],
              colorbar: {title: {text: "residual [mm]"}, thickness: 12, len: 0.6}}},
    {type: "scatter3d", mode: "markers", name: "removed spike (raw)",
     x: t0.x[3], y: t0.y[3], z: t0.z[3], text: t0.rtext, hoverinfo: "text",
     marker: {size: 4, color: "#d62728", symbol: "x"}},
    {type: "scatter3d", mode: "markers", name: "rejected (robust IK, raw)",
     x: t0.x[4], y: t0.y[4], z: t0.z[4], text: t0.jtext, hoverinfo: "text",
     marker: {size: 7, color: REJ_COLOR, symbol: "cross"}},
    {type: "scatter3d", mode: "markers", name: "swapped (repaired labels)",
     x: t0.x[5], y: t0.y[5], z: t0.z[5], text: t0.wtext, hoverinfo: "text",
     marker: {size: 9, color: SWAP_COLOR, symbol: "circle-open", line: {width: 2, color: SWAP_COLOR}}},
  ];
  const layout3 = {
    margin: {l: 0, r: 0, t: 10, b: 0}, scene: sceneLayout(), uirevision: "keep",
    legend: {x: 0, y: 1, bgcolor: "rgba(255,255,255,0.7)"},
  };
  const config = {displaylogo: false, responsive: true};
  Plotly.newPlot(gd3, data3, layout3, config);

  // angle panel: one row per DoF, one shared time axis -------------------------
  const gd2 = document.getElementById("m2j-angles");
  let current = 0;
  const traces2 = [], annotations = [];
  const layout2 = {margin: {l: 132, r: 10, t: 24, b: 40}, showlegend: false, hovermode: "x",
                   xaxis: {title: {text: "time [s]"}, anchor: "y" + NDOF}};
  // rows: a strip of flags (what the pipeline did, when) on top, then one per DoF
  const FLAGS_H = 0.13, gapFrac = 0.012;
  const rowH = (1 - FLAGS_H - gapFrac * NDOF) / NDOF;
  // Long trials: each line keeps, per bin of frames, its minimum and maximum (in time
  // order), so no peak is lost while the panel draws ~2 points per pixel column; a bin
  // with a missing angle also breaks the line there.
  const BINS = 1200, binw = Math.max(1, Math.ceil(F / BINS));
  function envelope(i) {
    const x = [], y = [];
    for (let s = 0; s < F; s += binw) {
      const e = Math.min(F, s + binw);
      let lo = -1, hi = -1, gap = false;
      for (let k = s; k < e; k++) {
        const v = ang[k * NDOF + i];
        if (!Number.isFinite(v)) { gap = true; continue; }
        if (lo < 0 || v < ang[lo * NDOF + i]) lo = k;
        if (hi < 0 || v > ang[hi * NDOF + i]) hi = k;
      }
      if (lo >= 0) {
        const a = Math.min(lo, hi), b = Math.max(lo, hi);
        x.push(time[a]); y.push(ang[a * NDOF + i]);
        if (b !== a) { x.push(time[b]); y.push(ang[b * NDOF + i]); }
      }
      if (gap || lo < 0) { x.push(time[s]); y.push(null); }
    }
    return [x, y];
  }
  for (let i = 0; i < NDOF; i++) {
    const xy = binw === 1 ? [Array.from(time), Array.from({length: F}, function (_, k) { return nn(ang[k * NDOF + i]); })]
      : envelope(i);
    const ax = i === 0 ? "y" : "y" + (i + 1);
    traces2.push({type: "scatter", mode: "lines", x: xy[0], y: xy[1], xaxis: "x", yaxis: ax,
                  name: D.dofs[i], line: {width: 1.2, color: "#1f4e9c"},
                  hovertemplate: D.dofs[i] + " %{y:.1f}°<extra></extra>"});
    const top = 1 - FLAGS_H - gapFrac - i * (rowH + gapFrac);
    layout2["yaxis" + (i === 0 ? "" : i + 1)] = {domain: [top - rowH, top], tickfont: {size: 9},
                                                  nticks: 3, zeroline: false};
    annotations.push({text: D.dofs[i], xref: "paper", x: -0.01, xanchor: "right",
                      yref: (i === 0 ? "y" : "y" + (i + 1)) + " domain", y: 0.5,
                      xshift: -26, showarrow: false, font: {size: 12}});
  }
  const ev = D.events, fax = "y" + (NDOF + 1);
  const cats = ["at limit", "swapped (repaired)", "rejected (robust IK)", "missing", "filled", "spike"];
  layout2["yaxis" + (NDOF + 1)] = {domain: [1 - FLAGS_H, 1], type: "category",
                                   categoryarray: cats, range: [-0.6, cats.length - 0.4],
                                   tickfont: {size: 9}, fixedrange: true, showgrid: false};
  function segments(runs, cat, color, what) {
    const x = [], y = [];
    runs.forEach(function (r) { x.push(r[0], r[1], null); y.push(cat, cat, null); });
    return {type: "scatter", mode: "lines", x: x, y: y, xaxis: "x", yaxis: fax, name: what,
            line: {width: 5, color: color}, hoverinfo: "skip", connectgaps: false};
  }
  traces2.push(segments(ev.missing, "missing", "#999", "frames with a missing marker"));
  traces2.push(segments(ev.filled, "filled", "#f28e2b", "frames with a filled sample"));
  // robust IK and joint limits (null: the angle table has no such column; the row stays,
  // and the header says n/a)
  traces2.push(segments(ev.rejected || [], "rejected (robust IK)", REJ_COLOR,
                        "frames with a sample rejected by robust IK"));
  traces2.push(segments(ev.swapped || [], "swapped (repaired)", SWAP_COLOR,
                        "frames with a repaired label swap"));
  traces2.push(segments(ev.at_limit || [], "at limit", "#1b9e77", "frames with a DoF at a joint limit"));
  traces2.push({type: "scatter", mode: "markers", x: ev.spike_t, y: ev.spike_t.map(function () { return "spike"; }),
                xaxis: "x", yaxis: fax, name: "removed spike", marker: {symbol: "x", size: 7, color: "#d62728"},
                text: ev.spike_m.map(function (m) { return D.markers[m]; }),
                hovertemplate: "spike removed: %{text} at %{x:.3f} s<extra></extra>"});
  // (left of the strip's row names, which are wider than the angles' ticks)
  annotations.push({text: "flags", xref: "paper", x: 0, xanchor: "left", xshift: -130,
                    yref: fax + " domain", y: 0.5, showarrow: false, font: {size: 12}});
  annotations.push({text: "joint angles [deg]; shaded: not converged", xref: "paper", x: 0,
                    xanchor: "left", yref: "paper", y: 1.0, yanchor: "bottom", showarrow: false,
                    font: {size: 11}});
  const shapes = [];
  D.bands.forEach(function (b) {
    shapes.push({type: "rect", xref: "x", yref: "paper", x0: b[0], x1: b[1], y0: 0, y1: 1,
                 fillcolor: "rgba(214,39,40,0.15)", line: {width: 0}, layer: "below"});
  });
  layout2.annotations = annotations;
  layout2.shapes = shapes;
  Plotly.newPlot(gd2, traces2, layout2, config);

  // the current frame: a line over the panel, moved without redrawing the plot (a
  // redraw of every angle sample per frame would be slow on long trials)
  const cursor = document.createElement("div");
  cursor.id = "m2j-cursor";
  gd2.style.position = "relative";
  gd2.appendChild(cursor);
  function placeCursor(k) {
    const drags = gd2.querySelectorAll(".draglayer .nsewdrag");
    const range = (gd2.layout.xaxis || {}).range;
    if (!drags.length || !range) return;
    const box = gd2.getBoundingClientRect();
    let top = Infinity, bottom = -Infinity, left = 0, width = 0;
    drags.forEach(function (d) {
      const r = d.getBoundingClientRect();
      top = Math.min(top, r.top); bottom = Math.max(bottom, r.bottom); left = r.left; width = r.width;
    });
    const f = (time[k] - range[0]) / (range[1] - range[0]);
    cursor.style.display = f < 0 || f > 1 ? "none" : "block";
    cursor.style.transform = "translateX(" + (left - box.left + f * width - 1) + "px)";
    cursor.style.top = (top - box.top) + "px";
    cursor.style.height = (bottom - top) + "px";
    cursor.dataset.t = String(time[k]);
  }
  gd2.on("plotly_afterplot", function () { placeCursor(current); });
  window.addEventListener("resize", function () { placeCursor(current); });

  // header ------------------------------------------------------------------
  const info = D.info, sm = info.summary || {};
  document.getElementById("m2j-title").textContent = D.trial + " (subject " + D.subject + ")";
  function fmt(v, d) { return v === null || v === undefined || !Number.isFinite(v) ? "n/a" : v.toFixed(d); }
  const rr = sm.residual_rms_mm || {};
  function na(v, what) { return v === null || v === undefined ? "n/a" : v + " " + what; }
  const reasons = info.status_reasons || [];
  const statusText = (info.status || "n/a") + (reasons.length ? ": " + reasons.join("; ") : "") +
    " (from " + info.status_from + ")";
  const robustText = na(info.swaps, "swaps repaired") +
    (info.swap_pairs && info.swap_pairs.length ? " (" + info.swap_pairs.join(", ") + ")" : "") +
    ", " + na(info.swapped_frames, "swapped frames") + "; " +
    na(info.rejected_samples, "samples rejected") + " in " + na(info.rejected_frames, "frames") +
    "; " + na(info.at_limit_frames, "frames at a joint limit") +
    (info.per_marker_flags ? "" : " (per-marker flags not recorded in the table)");
  const facts = [
    ["status", statusText],
    ["frames", (sm.frames || info.trial_frames) + " at " + fmt(info.rate_hz, 1) + " Hz (" + fmt(info.duration_s, 1) + " s); shown: " + F + " at " + fmt(info.fps, 0) + " fps"],
    ["angles", info.angles + "; " + info.zero + "; palm: " + info.palm_method],
    ["converged", fmt(sm.converged_pct, 1) + " % of frames"],
    ["marker residual RMS", "p50 " + fmt(rr.p50, 2) + " mm, p95 " + fmt(rr.p95, 2) + " mm, max " + fmt(rr.max, 2) + " mm"],
    ["robust IK", robustText],
    ["flagged samples", info.samples_filled + " filled, " + info.spikes_removed + " removed as spikes; palm not registered in " + (sm.palm_flagged_frames === undefined ? "n/a" : sm.palm_flagged_frames) + " frames"],
    ["units", "positions mm, angles deg, residuals mm, time s"],
  ];
  const dl = document.createElement("dl");
  facts.forEach(function (f) {
    const dt = document.createElement("dt"); dt.textContent = f[0];
    const dd = document.createElement("dd"); dd.textContent = f[1];
    dl.appendChild(dt); dl.appendChild(dd);
  });
  document.getElementById("m2j-facts").appendChild(dl);
  document.getElementById("m2j-legend").textContent =
    "Measured markers: ● measured, ◇ filled gap, □ removed spike (filled), ✕ the removed raw sample, " +
    "purple ✚ a sample rejected by robust IK (raw position), pink ○ the two markers of a repaired label swap " +
    "(drawn where the IK used them); " +
    "colour = IK residual (red at " + cmax + " mm, the convergence limit). Blue dots and grey lines: " +
    "the model's markers and bones at the fitted angles (parts whose DoFs are undetermined are not drawn). " +
    "Lab frame positions are relative to the trial's median marker position.";

  // time --------------------------------------------------------------------
  const slider = document.getElementById("m2j-slider");
  const label = document.getElementById("m2j-frame-label");
  slider.max = String(Math.max(0, F - 1));
  let busy = false, pending = null;

  function draw(k) {
    if (busy) { pending = k; return; }
    busy = true;
    current = k;
    const t = traces3d(k);
    label.textContent = "t = " + time[k].toFixed(3) + " s (frame " + frames[k] + ")" +
      (D.converged[k] ? "" : " - not converged");
    const p3 = Plotly.restyle(gd3, {x: t.x, y: t.y, z: t.z,
                                    "marker.color": ["#1f4e9c", "#1f4e9c", t.color, "#d62728", REJ_COLOR, SWAP_COLOR],
                                    "marker.symbol": ["circle", "circle", t.symbol, "x", "cross", "circle-open"],
                                    text: [null, D.markers, t.text, t.rtext, t.jtext, t.wtext]},
                              [0, 1, 2, 3, 4, 5]);
    placeCursor(k);
    p3.then(function () {
      busy = false;
      document.body.dataset.frame = String(current);
      if (pending !== null) { const n = pending; pending = null; draw(n); }
    });
  }
  slider.addEventListener("input", function () { pause(); draw(parseInt(slider.value, 10)); });

  let timer = null;
  function play() {
    if (timer !== null) return;
    if (current >= F - 1) { current = 0; }
    // real time: the shown frame is the last one at or before the elapsed trial time
    // (frames that cannot be drawn in time are skipped, never slowed down)
    const startK = current, startT = performance.now(), t0 = time[startK];
    const fps = info.fps || 30;
    let k = startK;
    timer = setInterval(function () {
      const now = t0 + (performance.now() - startT) / 1000;
      while (k < F - 1 && time[k + 1] <= now) k++;
      if (k !== current && !busy) { slider.value = String(k); draw(k); }
      if (k >= F - 1 && !busy) pause();
    }, 1000 / Math.min(fps, 60));
  }
  function pause() { if (timer !== null) { clearInterval(timer); timer = null; } }
  document.getElementById("m2j-play").addEventListener("click", play);
  document.getElementById("m2j-pause").addEventListener("click", pause);
  gd2.on("plotly_click", function (ev) {
    if (!ev.points || !ev.points.length) return;
    const x = ev.points[0].x;
    let k = 0;
    while (k < F - 1 && time[k + 1] <= x) k++;
    pause(); slider.value = String(k); draw(k);
  });
  document.querySelectorAll("input[name=m2j-frame]").forEach(function (el) {
    el.addEventListener("change", function () {
      mode = el.value;
      const sc = sceneLayout(), upd = {};
      ["xaxis", "yaxis", "zaxis"].forEach(function (a) {
        upd["scene." + a + ".range"] = sc[a].range;
        upd["scene." + a + ".title.text"] = sc[a].title.text;
      });
      Plotly.relayout(gd3, upd).then(function () { draw(current); });
    });
  });
  draw(0);
  document.body.dataset.ready = "1";
})();
