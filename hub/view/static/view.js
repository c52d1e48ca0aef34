// inhand live view: draws what `inhand-hub view` streams over Server-Sent Events (/events).
// Plain JS, no library, nothing fetched from elsewhere: the page works offline on a lab LAN.
"use strict";

(function () {
  const sensors = new Map(); // name -> {card, canvas, ctx, stats, badge, ref, frame, drawn}
  const $ = (id) => document.getElementById(id);
  let gain = 3;

  function fmt(v, digits) {
    return v === null || v === undefined ? "–" : Number(v).toFixed(digits);
  }

  function el(tag, cls, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }

  // ------------------------------------------------------------------ sensors
  function sensorCard(name) {
    let s = sensors.get(name);
    if (s) return s;
    const none = $("no-sensors");
    if (none) none.remove();
    const card = el("div", "card");
    card.dataset.sensor = name;
    card.dataset.status = "waiting";
    card.dataset.drawn = "0";
    const title = el("h3");
    const label = el("span", "name", name);
    const badge = el("span", "badge waiting", "waiting");
    title.append(label, badge);
    const stats = el("div", "stats", "no frames yet");
    const canvas = el("canvas");
    canvas.width = 480;
    canvas.height = 360;
    card.append(title, stats, canvas);
    // keep the cards in name order
    const after = [...sensors.keys()].sort().find((n) => n > name);
    const box = $("sensors");
    if (after) box.insertBefore(card, sensors.get(after).card); else box.append(card);
    s = { name, card, canvas, ctx: canvas.getContext("2d"), stats, badge, ref: null, frame: null, drawn: 0 };
    sensors.set(name, s);
    return s;
  }

  function colour(mag, max) {
    const t = Math.min(1, mag / max);
    const hue = 210 - 210 * t; // blue at rest to red at the largest deflection
    return `hsl(${hue}, 90%, ${55 + 10 * t}%)`;
  }

  function drawSensor(s) {
    const f = s.frame;
    const ctx = s.ctx;
    const W = s.canvas.width, H = s.canvas.height;
    ctx.clearRect(0, 0, W, H);
    if (!f) return;
    const k = Math.min(W / f.width, H / f.height);
    const ox = (W - f.width * k) / 2, oy = (H - f.height * k) / 2;
    const p = f.pins;
    const n = p.length / 2;
    const ref = s.ref && s.ref.pins.length === p.length ? s.ref.pins : null;
    if (!ref) {
      ctx.fillStyle = "#8894a0";
      for (let i = 0; i < n; i++) {
        ctx.fillRect(ox + p[2 * i] * k - 1.5, oy + p[2 * i + 1] * k - 1.5, 3, 3);
      }
      ctx.fillStyle = "#d29922";
      ctx.font = "12px system-ui";
      ctx.fillText("no reference pins yet: dots only", 8, 16);
    } else {
      let max = 0;
      const mags = new Float32Array(n);
      for (let i = 0; i < n; i++) {
        const dx = p[2 * i] - ref[2 * i], dy = p[2 * i + 1] - ref[2 * i + 1];
        mags[i] = Math.hypot(dx, dy);
        if (mags[i] > max) max = mags[i];
      }
      const scale = Math.max(max, 2); // px: below this, noise stays blue
      ctx.lineWidth = 1.5;
      for (let i = 0; i < n; i++) {
        const rx = ox + ref[2 * i] * k, ry = oy + ref[2 * i + 1] * k;
        const dx = (p[2 * i] - ref[2 * i]) * k * gain, dy = (p[2 * i + 1] - ref[2 * i + 1]) * k * gain;
        const seen = f.seen[i] === 1;
        ctx.strokeStyle = ctx.fillStyle = seen ? colour(mags[i], scale) : "#555d66";
        ctx.beginPath();
        ctx.arc(rx, ry, 1.6, 0, 2 * Math.PI);
        ctx.fill();
        const len = Math.hypot(dx, dy);
        if (len > 1) {
          const ex = rx + dx, ey = ry + dy;
          ctx.beginPath();
          ctx.moveTo(rx, ry);
          ctx.lineTo(ex, ey);
          const a = Math.atan2(dy, dx), h = Math.min(5, len / 2);
          ctx.lineTo(ex - h * Math.cos(a - 0.5), ey - h * Math.sin(a - 0.5));
          ctx.moveTo(ex, ey);
          ctx.lineTo(ex - h * Math.cos(a + 0.5), ey - h * Math.sin(a + 0.5));
          ctx.stroke();
        }
      }
      ctx.fillStyle = "#8894a0";
      ctx.font = "12px system-ui";
      ctx.fillText(`max deflection ${max.toFixed(1)} px · arrows ×${gain}`, 8, H - 8);
    }
    if (s.card.dataset.status === "stopped") {
      ctx.fillStyle = "rgba(16, 20, 24, 0.6)";
      ctx.fillRect(0, 0, W, H);
      ctx.fillStyle = "#f85149";
      ctx.font = "bold 20px system-ui";
      ctx.fillText("stopped", W / 2 - 36, H / 2);
    }
    s.drawn += 1;
    s.card.dataset.drawn = String(s.drawn);
  }

  function onFrame(f) {
    const s = sensorCard(f.sensor);
    s.frame = f;
    drawSensor(s);
  }

  function onReference(r) {
    const s = sensorCard(r.sensor);
    s.ref = r;
    drawSensor(s);
  }

  function onSensors(msg) {
    $("rig").textContent = msg.rig;
    document.title = `inhand view: ${msg.rig}`;
    for (const row of msg.sensors) {
      const s = sensorCard(row.sensor);
      const was = s.card.dataset.status;
      s.card.dataset.status = row.status;
      s.badge.textContent = row.status;
      s.badge.className = `badge ${row.status}`;
      s.stats.replaceChildren();
      const add = (label, value) => {
        s.stats.append(`${label} `, el("b", "", value), "  ");
      };
      add("rate", `${fmt(row.rate_hz, 1)} Hz`);
      add("latency", `${fmt(row.latency_p50_ms, 1)} / ${fmt(row.latency_p99_ms, 1)} ms`);
      add("pins", `${row.seen}/${row.pins}`);
      add("drops", String(row.drops));
      add("bad", String(row.bad));
      s.stats.append(el("br"));
      const h = row.health;
      if (h) {
        add("camera", h.camera);
        add("edge fps", fmt(h.fps, 1));
        add("detect", `${fmt(h.proc_ms_mean, 1)} ms`);
        add("up", `${fmt(h.uptime_s, 0)} s`);
        if (h.message) s.stats.append(el("span", "", h.message));
      } else {
        s.stats.append(el("span", "", row.health_error ? `health: ${row.health_error}` : "health: asking…"));
      }
      if (!row.reference && row.reference_error) s.stats.append(el("div", "", `reference: ${row.reference_error}`));
      if (was !== row.status) drawSensor(s);
    }
    $("footer").textContent =
      `${msg.viewers} viewer(s) · strangers ${msg.strangers} · bad messages ${Object.values(msg.problems).reduce((a, b) => a + b, 0)}`;
  }

  // ------------------------------------------------------------------ hub
  function axes(ctx, W, H) {
    ctx.clearRect(0, 0, W, H);
    ctx.strokeStyle = "#2c343d";
    ctx.lineWidth = 1;
    ctx.strokeRect(0.5, 0.5, W - 1, H - 1);
  }

  function note(ctx, text) {
    ctx.fillStyle = "#8894a0";
    ctx.font = "12px system-ui";
    ctx.fillText(text, 8, 18);
  }

  function drawPosterior(st) {
    const c = $("posterior"), ctx = c.getContext("2d"), W = c.width, H = c.height;
    axes(ctx, W, H);
    const p = st ? st.posterior : [];
    if (!p.length) { note(ctx, "no posterior: no manipulation running"); return; }
    let max = 0;
    let arg = 0;
    p.forEach((v, i) => { if (v > max) { max = v; arg = i; } });
    const bw = (W - 8) / p.length;
    p.forEach((v, i) => {
      const h = max > 0 ? (H - 24) * v / max : 0;
      ctx.fillStyle = i === arg ? "#58a6ff" : "#3a5a80";
      ctx.fillRect(4 + i * bw, H - 4 - h, Math.max(1, bw - 1), h);
    });
    note(ctx, `classes 0…${p.length - 1} · peak ${arg} (p=${max.toFixed(2)})`);
  }

  function line(ctx, pts, colour) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 2;
    ctx.beginPath();
    let started = false;
    for (const [x, y] of pts) {
      if (y === null || y === undefined) { started = false; continue; }
      if (started) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      started = true;
    }
    ctx.stroke();
  }

  function drawTrack(st) {
    const c = $("track"), ctx = c.getContext("2d"), W = c.width, H = c.height;
    axes(ctx, W, H);
    const t = st ? st.track : [];
    if (!t.length) { note(ctx, "no moves yet"); return; }
    const vals = t.flatMap((q) => [q.target, q.estimate]).filter((v) => v !== null);
    let lo = Math.min(...vals), hi = Math.max(...vals);
    if (hi - lo < 1e-6) { lo -= 1; hi += 1; }
    const x = (i) => 6 + (W - 12) * (t.length > 1 ? i / (t.length - 1) : 0.5);
    const y = (v) => (v === null ? null : H - 8 - (H - 30) * (v - lo) / (hi - lo));
    line(ctx, t.map((q, i) => [x(i), y(q.target)]), "#f0883e");
    line(ctx, t.map((q, i) => [x(i), y(q.estimate)]), "#58a6ff");
    const last = t[t.length - 1];
    note(ctx, `${t.length} moves · target ${fmt(last.target, 2)} · estimate ${fmt(last.estimate, 2)} ${st.units}` +
      ` · range ${lo.toFixed(1)}…${hi.toFixed(1)}`);
  }

  function drawServos(sv) {
    const body = $("servos").tBodies[0];
    body.replaceChildren();
    const badge = $("servo-fresh");
    const c = $("servo-track"), ctx = c.getContext("2d"), W = c.width, H = c.height;
    axes(ctx, W, H);
    if (!sv) { badge.textContent = "none yet"; note(ctx, "no servo reading from the hub yet"); return; }
    // not fresh: nothing was read since the previous message (a job holds the hand between moves)
    badge.textContent = sv.fresh ? "live" : "last reading";
    badge.className = `badge ${sv.fresh ? "live" : "held"}`;
    for (const s of sv.servos) {
      const tr = el("tr");
      tr.append(el("td", "", s.role), el("td", "", fmt(s.position, 0)), el("td", "", fmt(s.norm, 3)),
        el("td", "", `${(100 * s.load).toFixed(1)} %`), el("td", "", s.ok ? "" : (s.error || "unread")));
      body.append(tr);
    }
    const t = sv.track;
    if (t.length < 2) { note(ctx, "normalised positions over time"); return; }
    const colours = ["#58a6ff", "#f0883e", "#3fb950", "#d2a8ff"];
    const t0 = t[0].t, t1 = t[t.length - 1].t;
    sv.servos.forEach((s, j) => {
      line(ctx, t.map((q) => [6 + (W - 12) * (q.t - t0) / Math.max(1e-6, t1 - t0), H - 6 - (H - 26) * q.norm[j]]),
        colours[j % colours.length]);
    });
    note(ctx, `positions 0…1 over the last ${(t1 - t0).toFixed(0)} s: ` + sv.servos.map((s) => s.role).join(", "));
  }

  function onHub(h) {
    $("rig").textContent = h.rig;
    const alive = $("hub-alive");
    const a = h.alive === true ? "up" : h.alive === false ? "gone" : "waiting";
    alive.textContent = h.alive === true ? "daemon up" : h.alive === false ? "daemon gone" : "no daemon heard";
    alive.className = `badge ${a}`;
    const st = h.state, job = h.job;
    const kv = $("hub-state");
    kv.replaceChildren();
    const add = (k, v) => kv.append(el("span", "", k), el("b", "", v));
    if (st) {
      add("state", st.state);
      add("epoch", String(st.epoch));
      add("estimate", `${fmt(st.estimate, 2)} ${st.units}`);
      add("target", `${fmt(st.target, 2)} ${st.units}`);
    } else {
      add("state", "no hub state heard (is inhand-hub run up?)");
    }
    if (job) {
      kv.append(el("br"));
      add("job", job.job_id);
      add("kind", job.kind);
      add("", job.state);
      add("done", `${job.done}/${job.total}`);
    }
    const progress = job ? job.progress : st ? st.progress : 0;
    $("progress-bar").style.width = `${(100 * progress).toFixed(1)}%`;
    $("job-message").textContent = (job && job.message) || (st && st.message) || "";
    drawPosterior(st);
    drawTrack(st);
    drawServos(h.servos);
  }

  // ------------------------------------------------------------------ the stream
  function handler(fn) {
    return (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { console.warn("view: unreadable event", e); return; }
      fn(msg);
    };
  }

  function connect() {
    const link = $("link");
    const es = new EventSource("/events");
    es.addEventListener("open", () => { link.textContent = "connected"; link.className = "badge live"; });
    es.addEventListener("error", () => {
      // EventSource reconnects by itself (the server asks for 2 s)
      link.textContent = "disconnected: reconnecting";
      link.className = "badge stopped";
    });
    es.addEventListener("frame", handler(onFrame));
    es.addEventListener("reference", handler(onReference));
    es.addEventListener("sensors", handler(onSensors));
    es.addEventListener("hub", handler(onHub));
  }

  $("gain").addEventListener("change", (ev) => {
    gain = Number(ev.target.value) || 1;
    for (const s of sensors.values()) drawSensor(s);
  });
  onHub({ rig: "", alive: null, state: null, job: null, servos: null });
  connect();
})();
