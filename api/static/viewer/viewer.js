// OpenEgo clip viewer: plain script, same-origin fetches only, the key in sessionStorage.
"use strict";
(function () {
  const KEY_STORE = "openego.api_key";
  const $ = (id) => document.getElementById(id);
  const state = { cursor: null, query: null, clip: null, view: null, frameSeq: 0, searchSeq: 0, playing: false, playToken: 0, blobUrls: [] };

  function key() { return sessionStorage.getItem(KEY_STORE) || ""; }

  class LoginError extends Error {}

  async function api(path, asBlob) {
    const r = await fetch(path, { headers: { "X-API-Key": key() }, cache: "no-store" });
    if (r.status === 401) throw new LoginError("This API key was not accepted (missing, unknown or revoked). Enter a valid key.");
    if (!r.ok) {
      let detail = r.statusText;
      try { const b = await r.json(); detail = typeof b.detail === "string" ? b.detail : JSON.stringify(b.detail); } catch (e) { /* not JSON */ }
      throw new Error(`${r.status}: ${detail}`);
    }
    return asBlob ? r : r.json();
  }

  function showLogin(message) {
    $("app").hidden = true;
    $("who").textContent = "";
    const m = $("login-msg");
    m.textContent = message;
    m.hidden = !message;
  }

  function fail(err) {
    if (err instanceof LoginError) { sessionStorage.removeItem(KEY_STORE); showLogin(err.message); return; }
    $("frame-note").textContent = String(err.message || err);
  }

  function el(tag, cls, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }

  async function start() {
    if (!key()) { showLogin(""); return; }
    try {
      const s = await api("/v1/sources");
      $("login-msg").hidden = true;
      $("app").hidden = false;
      $("who").textContent = `key ${s.key_id}${s.commercial ? " (commercial)" : ""}`;
      const sel = $("f-source");
      while (sel.options.length > 1) sel.remove(1);
      for (const src of s.sources) {
        if (!src.access) continue;  // only sources this key may see are offered
        const o = el("option", "", src.source);
        o.value = src.source;
        sel.appendChild(o);
      }
      await search();
    } catch (err) { fail(err); }
  }

  function query() {
    const q = new URLSearchParams();
    const add = (name, id) => { const v = $(id).value.trim(); if (v) q.set(name, v); };
    add("task", "f-task"); add("actor", "f-actor"); add("text", "f-text"); add("source", "f-source");
    q.set("limit", "25");
    return q;
  }

  async function search(more) {
    try {
      if (!more) { state.searchSeq++; state.query = query(); state.cursor = null; $("clips").replaceChildren(); }
      const seq = state.searchSeq;
      const q = new URLSearchParams(state.query);
      if (more && state.cursor) q.set("cursor", state.cursor);
      const page = await api("/v1/clips?" + q.toString());
      if (seq !== state.searchSeq) return;  // a newer search started meanwhile: its answer wins
      for (const c of page.items) {
        const li = el("li");
        li.dataset.clipId = c.clip_id;
        li.dataset.source = c.source;
        li.appendChild(el("div", "label", c.label));
        li.appendChild(el("div", "src",
          `${c.source} · ${c.task || "no task"} · ${c.actor} · ${c.t_start.toFixed(2)}–${c.t_end.toFixed(2)} s` +
          (c.score != null ? ` · score ${c.score.toFixed(2)}` : "")));
        li.addEventListener("click", () => openClip(c.clip_id));
        $("clips").appendChild(li);
      }
      state.cursor = page.next_cursor;
      $("more").hidden = !page.next_cursor;
      $("withheld").textContent = page.withheld.length ? `${page.withheld.length} source(s) withheld for this key` : "";
      if (!$("clips").children.length) $("clips").appendChild(el("li", "empty", "no clips match"));
    } catch (err) { fail(err); }
  }

  async function openClip(clipId) {
    try {
      stopPlaying();
      const v = await api(`/v1/clips/${encodeURIComponent(clipId)}/view`);
      state.clip = clipId;
      state.view = v;
      for (const li of $("clips").children) li.classList.toggle("selected", li.dataset.clipId === clipId);
      $("detail").hidden = false;
      $("clip-title").textContent = v.clip.label;
      const cam = v.recording.camera || "no camera model";
      $("clip-meta").textContent = `${v.clip.recording_id} · ${v.clip.actor} · ${v.clip.t_start.toFixed(2)}–` +
        `${v.clip.t_end.toFixed(2)} s · ${v.frames.count} frames · camera: ${cam} · ` +
        (v.recording.has_video ? "video" : "no video: skeleton on a blank canvas");
      const slider = $("frame-slider");
      slider.max = String(Math.max(0, v.frames.count - 1));
      slider.value = "0";
      drawTimeline(v);
      $("joints-url").textContent = v.links.joints_parquet;
      await Promise.all([showFrame(0), showTrajectories(v)]);
    } catch (err) { fail(err); }
  }

  function drawTimeline(v) {
    const box = $("timeline");
    box.replaceChildren();
    const body = $("timeline-table").tBodies[0];
    body.replaceChildren();
    const end = Math.max(v.recording.duration_s || 0, ...v.timeline.map((p) => p.t_end), 1e-6);
    for (const p of v.timeline) {
      const seg = el("div", "prim" + (p.current ? " current" : ""), p.label);
      seg.dataset.clipId = p.clip_id;
      seg.title = `${p.label} (${p.actor}, ${p.t_start.toFixed(2)}–${p.t_end.toFixed(2)} s)`;
      seg.style.left = (100 * p.t_start / end) + "%";
      seg.style.width = Math.max(0.5, 100 * (p.t_end - p.t_start) / end) + "%";
      seg.addEventListener("click", () => openClip(p.clip_id));
      box.appendChild(seg);
      const tr = el("tr", p.current ? "current" : "");
      tr.dataset.clipId = p.clip_id;
      tr.appendChild(el("td", "", `${p.t_start.toFixed(2)}–${p.t_end.toFixed(2)}`));
      tr.appendChild(el("td", "", p.actor));
      tr.appendChild(el("td", "", p.label));
      const sc = Object.entries(p.scores || {});
      tr.appendChild(el("td", "", sc.length ? sc.map(([k, x]) => `${k} ${x.toFixed(3)}`).join(", ") : "–"));
      body.appendChild(tr);
    }
  }

  async function showFrame(k) {
    const v = state.view;
    if (!v || v.frames.count === 0) { $("frame-note").textContent = "this clip has no frames"; return; }
    const seq = ++state.frameSeq;
    const overlay = $("overlay").checked ? "1" : "0";
    const r = await api(`/v1/clips/${encodeURIComponent(state.clip)}/frames/${k}.png?overlay=${overlay}`, true);
    const img = await createImageBitmap(await r.blob());
    if (seq !== state.frameSeq) return;  // a later frame was asked for meanwhile
    const c = $("frame");
    c.width = img.width;
    c.height = img.height;
    c.getContext("2d").drawImage(img, 0, 0);
    c.dataset.frame = String(k);
    const bg = r.headers.get("X-OpenEgo-Background") || "";
    const notes = r.headers.get("X-OpenEgo-Notes") || "";
    $("frame-pos").textContent = `frame ${k + 1}/${v.frames.count} · t=${v.frames.t_s[k].toFixed(3)} s`;
    $("frame-note").textContent = [bg === "video" ? "video frame" : bg, notes].filter(Boolean).join(" · ");
  }

  function stopPlaying() {
    state.playing = false;
    state.playToken++;
    $("play").textContent = "Play";
  }

  async function play() {
    if (state.playing) { stopPlaying(); return; }
    const v = state.view;
    if (!v || !v.frames.count) return;
    const token = ++state.playToken;
    const stepMs = 1000 / Math.max(1, v.recording.fps || 10);
    state.playing = true;
    $("play").textContent = "Pause";
    try {
      while (token === state.playToken) {  // one frame at a time, at most at the recording's rate
        const t0 = performance.now();
        const k = (Number($("frame-slider").value) + 1) % v.frames.count;
        $("frame-slider").value = String(k);
        await showFrame(k);
        await new Promise((done) => setTimeout(done, Math.max(0, stepMs - (performance.now() - t0))));
      }
    } catch (err) {
      if (token === state.playToken) stopPlaying();
      fail(err);
    }
  }

  async function showTrajectories(v) {
    const r = await api(v.links.trajectories, true);
    const url = URL.createObjectURL(await r.blob());
    state.blobUrls.push(url);
    while (state.blobUrls.length > 4) URL.revokeObjectURL(state.blobUrls.shift());
    $("traj").src = url;
  }

  async function download(link, ext) {
    try {
      const r = await api(link, true);
      const url = URL.createObjectURL(await r.blob());
      const a = el("a");
      a.href = url;
      a.download = `${state.clip}.${ext}`;
      document.body.appendChild(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
    } catch (err) { fail(err); }
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("login").addEventListener("submit", (e) => {
      e.preventDefault();
      sessionStorage.setItem(KEY_STORE, $("key").value.trim());
      $("key").value = "";
      start();
    });
    $("forget-key").addEventListener("click", () => { sessionStorage.removeItem(KEY_STORE); showLogin(""); });
    $("filters").addEventListener("submit", (e) => { e.preventDefault(); search(false); });
    $("more").addEventListener("click", () => search(true));
    $("play").addEventListener("click", play);
    $("frame-slider").addEventListener("input", (e) => showFrame(Number(e.target.value)).catch(fail));
    $("overlay").addEventListener("change", () => showFrame(Number($("frame-slider").value)).catch(fail));
    $("dl-parquet").addEventListener("click", () => download(state.view.links.joints_parquet, "parquet"));
    $("dl-arrow").addEventListener("click", () => download(state.view.links.joints_arrow, "arrow"));
    start();
  });
})();
