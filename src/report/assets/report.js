// retask report: the run list (filter, sort) and the transfer view (sequences, scenes, the
// primitive plan stepped through with the executor's state). No dependencies, no network.
// The data is JSON in <script type="application/json"> elements: `report-data` for the page,
// `t-<i>` for transfer i (parsed only when it is opened, so large runs open fast), `s-<k>` for
// data several transfers share.
"use strict";
(function () {
  const $ = (sel, root) => (root || document).querySelector(sel);
  const esc = (s) => String(s == null ? "" : s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
  const json = (id) => { const el = document.getElementById(id); return el ? JSON.parse(el.textContent) : null; };
  const DATA = json("report-data");
  const cache = new Map();
  // What transfers share (scenes without marks) is stored once, in `s-<k>`; a transfer names
  // it as {"shared": k} and keeps its own marks beside the reference.
  const sharedCache = new Map();
  const shared = (ref) => { if (!sharedCache.has(ref.shared)) sharedCache.set(ref.shared, json("s-" + ref.shared)); return sharedCache.get(ref.shared); };
  const scene = (ref) => (ref && ref.shared != null ? { objects: shared(ref).map((o) => Object.assign({}, o, (ref.marks || {})[o.id])) } : ref);
  // The world before the first step, written as what differs from the target scene (see
  // `world_delta` in src/report/page.rs).
  const worldOf = (delta, sceneObjects) => {
    const objects = {};
    for (const o of sceneObjects) {
      if (o.id in objects) continue;
      objects[o.id] = { name: o.name, origin: "scene", place: o.carrier && o.relation ? { [o.relation]: o.carrier } : "free" };
      if (o.state != null) objects[o.id].states = [o.state];
    }
    Object.assign(objects, delta.objects || {});
    for (const id of delta.drop || []) delete objects[id];
    for (const [id, b] of Object.entries(delta.open || {})) if (objects[id]) objects[id].open = b;
    for (const [id, b] of Object.entries(delta.on || {})) if (objects[id]) objects[id].on = b;
    return { objects, agent: delta.agent };
  };
  const resolve = (t) => {
    if (!t) return t;
    t.source_scene = scene(t.source_scene);
    t.target_scene = scene(t.target_scene);
    if (t.plan && t.plan.initial && t.plan.initial.from_scene) t.plan.initial = worldOf(t.plan.initial, t.target_scene.objects);
    return t;
  };
  const transfer = (i) => { if (!cache.has(i)) cache.set(i, resolve(json("t-" + i))); return cache.get(i); };
  const ICON = { ok: "✓", bad: "✕", warn: "↺", subst: "⇄", add: "+", drop: "−" };
  const badge = (cls, icon, text) => `<span class="badge ${cls}"><span aria-hidden="true">${icon}</span> ${esc(text)}</span>`;

  // ---------------------------------------------------------------- run list
  const list = { rows: [], sortKey: "index", sortDir: 1, built: false };

  function buildList() {
    if (list.built || !DATA.rows) return;
    list.built = true;
    const tbody = $("#pairs tbody");
    const html = [];
    DATA.rows.forEach((r, i) => {
      const success = r.success == null ? badge("neutral", "?", "not judged")
        : r.success ? badge("ok", ICON.ok, "success") : badge("bad", ICON.bad, "failure");
      const incl = r.inclusion == null ? "" : r.inclusion.toFixed(2);
      html.push(`<tr data-i="${i}"><td class="num">${i + 1}</td><td class="pair"><a href="#t/${i}">${esc(r.pair)}</a></td>` +
        `<td>${esc(r.variant)}</td><td class="num">${incl}</td><td>${success}</td>` +
        `<td>${esc((r.failed || []).join(", "))}</td><td>${esc((r.errors || []).join(", "))}</td>` +
        `<td class="num">${r.source_steps} → ${r.target_steps}</td></tr>`);
    });
    tbody.innerHTML = html.join("");
    list.rows = Array.from(tbody.rows);
    for (const id of ["f-variant", "f-range", "f-success", "f-criterion", "f-error", "f-text"]) {
      const el = document.getElementById(id);
      if (el) el.addEventListener("input", applyFilters);
    }
    document.querySelectorAll("#pairs th[data-key] button").forEach((b) => b.addEventListener("click", () => sortBy(b.parentElement.dataset.key)));
    applyFilters();
  }

  function applyFilters() {
    const v = $("#f-variant").value, range = $("#f-range").value, s = $("#f-success").value;
    const crit = $("#f-criterion").value, err = $("#f-error").value, text = $("#f-text").value.trim().toLowerCase();
    let shown = 0;
    for (const tr of list.rows) {
      const r = DATA.rows[+tr.dataset.i];
      const keep = (!v || r.variant === v) && (!range || r.range === range) &&
        (!s || (s === "success" ? r.success === true : r.success === false)) &&
        (!crit || (r.failed || []).includes(crit)) && (!err || (r.errors || []).includes(err)) &&
        (!text || r.pair.toLowerCase().includes(text));
      tr.hidden = !keep;
      if (keep) shown++;
    }
    $("#list-count").textContent = `Showing ${shown} of ${list.rows.length} transfers`;
  }

  function sortBy(key) {
    list.sortDir = list.sortKey === key ? -list.sortDir : 1;
    list.sortKey = key;
    const val = (tr) => {
      const i = +tr.dataset.i, r = DATA.rows[i];
      switch (key) {
        case "index": return i;
        case "success": return r.success == null ? -1 : r.success ? 1 : 0;
        case "failed": return (r.failed || []).join(",");
        case "errors": return (r.errors || []).join(",");
        case "steps": return r.target_steps;
        default: return r[key] == null ? "" : r[key];
      }
    };
    const sorted = list.rows.slice().sort((a, b) => {
      const x = val(a), y = val(b);
      return (x < y ? -1 : x > y ? 1 : +a.dataset.i - +b.dataset.i) * list.sortDir;
    });
    const tbody = $("#pairs tbody");
    const frag = document.createDocumentFragment();
    sorted.forEach((tr) => frag.appendChild(tr));
    tbody.appendChild(frag);
    document.querySelectorAll("#pairs th[data-key]").forEach((th) => {
      th.setAttribute("aria-sort", th.dataset.key === key ? (list.sortDir > 0 ? "ascending" : "descending") : "none");
    });
  }

  // ---------------------------------------------------------------- world replay
  // Mirrors `WorldState::apply` in src/transfer/executor/state.rs (the browser test checks that
  // the replayed final state equals the executor's own replay).
  const clone = (w) => JSON.parse(JSON.stringify(w));
  const carrierOf = (place) => (place && typeof place === "object" ? place.in || place.on || null : null);
  function carries(world, outer, inner) {
    let cur = inner, n = 0;
    while (world.objects[cur] && n++ <= Object.keys(world.objects).length) {
      const c = carrierOf(world.objects[cur].place);
      if (!c) return false;
      if (c === outer) return true;
      cur = c;
    }
    return false;
  }
  function release(world, id) {
    for (const h of ["right", "left"]) if (world.agent.hands[h] === id) delete world.agent.hands[h];
  }
  function apply(world, ch) {
    const o = world.objects;
    switch (ch.change) {
      case "moved": world.agent.at = ch.to; world.agent.near = ch.near; break;
      case "took": {
        if (!o[ch.object]) return;
        release(world, ch.object);
        const prev = world.agent.hands[ch.hand];
        if (prev && o[prev]) o[prev].place = "free";
        world.agent.hands[ch.hand] = ch.object;
        o[ch.object].place = { held: ch.hand };
        break;
      }
      case "put":
        if (!o[ch.object] || !o[ch.target] || ch.object === ch.target || carries(world, ch.object, ch.target)) return;
        release(world, ch.object);
        o[ch.object].place = ch.relation === "in" ? { in: ch.target } : { on: ch.target };
        break;
      case "opened": case "closed": if (o[ch.object]) o[ch.object].open = ch.change === "opened"; break;
      case "switched_on": case "switched_off": if (o[ch.object]) o[ch.object].on = ch.change === "switched_on"; break;
      case "made": {
        if (o[ch.object]) return;
        let place = ch.place;
        const c = carrierOf(place);
        if ((c && !o[c]) || (place && typeof place === "object" && place.held)) place = "free";
        o[ch.object] = { name: ch.name, origin: { made: { step: ch.step } }, place: place };
        break;
      }
      case "became": if (o[ch.object]) { const s = o[ch.object].states || (o[ch.object].states = []); if (!s.includes(ch.state)) s.push(ch.state); } break;
    }
  }

  // Positions: the start, then for each step its start (when it makes products or has product
  // findings, or no primitives) and each of its primitives; with the world after each.
  function positions(plan) {
    const out = [];
    let world = clone(plan.initial);
    if (!world.agent.hands) world.agent.hands = {};
    out.push({ kind: "start", world: clone(world) });
    plan.steps.forEach((step, si) => {
      if ((step.made && step.made.length) || (step.findings && step.findings.length) || !step.primitives.length) {
        (step.made || []).forEach((c) => apply(world, c));
        out.push({ kind: "step", step: si, world: clone(world) });
      }
      step.primitives.forEach((p, pi) => {
        (p.changes || []).forEach((c) => apply(world, c));
        out.push({ kind: "primitive", step: si, primitive: pi, world: clone(world) });
      });
    });
    return out;
  }

  // ---------------------------------------------------------------- scene drawing
  // objects: id -> {name, place ("free" | {in|on|held: x}), open, on, states}; marks: id ->
  // {cls, label}. Places (fixed objects and anything that carries something) are boxes; the
  // rest nest inside them with their relation written out.
  function drawScene(objects, marks, opts) {
    opts = opts || {};
    const children = {};
    const roots = [];
    for (const [id, ob] of Object.entries(objects)) {
      const c = carrierOf(ob.place);
      if (c && objects[c]) (children[c] = children[c] || []).push(id);
      else if (!(ob.place && ob.place.held)) roots.push(id);
    }
    const label = (id) => {
      const ob = objects[id], m = marks[id];
      const cls = ["obj"];
      if (m) cls.push(m.cls);
      if (opts.here && id === opts.here) cls.push("agent-here");
      if (opts.focus && opts.focus.includes(id)) cls.push("focus");
      // The executor's open/closed and on/off are the current truth; the scene's initial
      // state word for the same thing ("closed", "off") is left out so it is not said twice
      // (and not contradicted once the door is opened).
      const st = [];
      if (ob.open === true) st.push("open"); else if (ob.open === false) st.push("closed");
      if (ob.on === true) st.push("on"); else if (ob.on === false) st.push("off");
      const said = (s) => st.includes(s) || (ob.open != null && (s === "open" || s === "closed")) ||
        (ob.on != null && (s === "on" || s === "off"));
      (ob.states || []).forEach((s) => { if (!said(s)) st.push(s); });
      return `<span class="${cls.join(" ")}" title="${esc(id)}" data-id="${esc(id)}">${esc(ob.name)}` +
        (m && m.label ? ` <span class="mark">${esc(m.label)}</span>` : "") + `</span>` +
        (opts.here && id === opts.here ? ` <span class="badge neutral">agent here</span>` : "") +
        (st.length ? `<span class="state" data-of="${esc(id)}">(${esc(st.join(", "))})</span>` : "");
    };
    const node = (id, depth) => {
      const ob = objects[id];
      const rel = ob.place && typeof ob.place === "object" ? (ob.place.in ? "in" : ob.place.on ? "on" : "") : "";
      const kids = (children[id] || []).filter(() => depth < 12).map((k) => node(k, depth + 1)).join("");
      return `<li>${rel ? `<span class="rel">${rel}</span>` : ""}${label(id)}${kids ? `<ul>${kids}</ul>` : ""}</li>`;
    };
    const isPlace = (id) => (opts.fixed && opts.fixed.includes(id)) || (children[id] && children[id].length);
    const places = roots.filter(isPlace), loose = roots.filter((id) => !isPlace(id));
    let html = places.map((id) => node(id, 0).replace("<li>", '<li class="place">')).join("");
    if (loose.length) html += `<li class="place"><span class="obj muted">standing free</span><ul>${loose.map((id) => node(id, 1)).join("")}</ul></li>`;
    return `<ul>${html}</ul>`;
  }

  // ---------------------------------------------------------------- transfer view
  let stepper = null;

  function outcomeBadge(p) {
    if (p.outcome === "failed") return badge("bad", ICON.bad, "failed" + (p.finding ? ": " + p.finding.kind.replace(/_/g, " ") : ""));
    if (p.outcome === "redundant") return badge("warn", ICON.warn, "additional step");
    return badge("ok", ICON.ok, "done");
  }

  function renderTransfer(i) {
    const t = transfer(i);
    const view = $("#transfer-view");
    if (!t) { view.innerHTML = `<p>No transfer ${i + 1} in this report.</p>`; return; }
    const run = DATA.kind === "run";
    const n = run ? DATA.rows.length : 1;
    const nav = run ? `<nav class="transfer-nav" aria-label="Transfers"><a href="#list" id="back">← All transfers</a>` +
      (i > 0 ? `<a href="#t/${i - 1}" id="prev-transfer">‹ Previous transfer</a>` : "") +
      (i + 1 < n ? `<a href="#t/${i + 1}" id="next-transfer">Next transfer ›</a>` : "") +
      `<span class="muted">${i + 1} of ${n}</span></nav>` : "";
    const v = t.verdict || {};
    const verdict = [];
    if (v.success != null) verdict.push(v.success ? badge("ok", ICON.ok, "success") : badge("bad", ICON.bad, "failure"));
    (v.criteria || []).forEach((c) => verdict.push(c.pass ? badge("ok", ICON.ok, c.name) : badge("bad", ICON.bad, c.name + (c.detail ? ": " + c.detail : ""))));
    if (!t.plan.steps.length) verdict.push(badge("neutral", "–", "no primitive plan"));
    else verdict.push(t.plan.executable ? badge("ok", ICON.ok, `executor: all ${t.plan.steps.length} steps executable`)
      : badge("bad", ICON.bad, `executor: ${t.plan.executable_steps} of ${t.plan.steps.length} steps executable`));
    if (t.error) verdict.push(badge("bad", ICON.bad, "transfer failed: " + t.error));
    if (t.refinements && t.refinements.length) verdict.push(badge("neutral", "↻", `${t.refinements.length} rewrite(s)`));

    let html = nav + `<h2 id="transfer-title" tabindex="-1">${esc(t.pair || "Transfer")} · ${esc(t.variant)}</h2>` +
      `<p class="muted">model ${esc(t.model)}${t.inclusion != null ? ` · inclusion ratio ${t.inclusion.toFixed(2)}` : ""}</p>` +
      `<div class="verdict" id="verdict">${verdict.join(" ")}</div>`;
    html += coreSection(t) + sequenceSection(t) + sceneSection(t) + planSection(t) + extraSection(t);
    view.innerHTML = html;
    const positionsList = positions(t.plan);
    stepper = { t, positions: positionsList, at: 0 };
    view.querySelectorAll("button[data-pos]").forEach((b) => b.addEventListener("click", () => goTo(+b.dataset.pos)));
    $("#step-first").addEventListener("click", () => goTo(0));
    $("#step-prev").addEventListener("click", () => goTo(stepper.at - 1));
    $("#step-next").addEventListener("click", () => goTo(stepper.at + 1));
    $("#step-last").addEventListener("click", () => goTo(stepper.positions.length - 1));
    const ff = $("#step-failure");
    if (ff) ff.addEventListener("click", () => goTo(firstFailurePos()));
    goTo(0);
  }

  function coreSection(t) {
    let html = `<section aria-labelledby="h-core"><h3 id="h-core">Core representation</h3>`;
    html += t.core_activity ? `<p>Core activity C: <strong>${esc(t.core_activity.verb)} ${esc(t.core_activity.noun)}</strong></p>`
      : `<p class="muted">This variant predicts no core activity.</p>`;
    if (t.properties && t.properties.length) {
      html += `<div class="scroll-x"><table id="properties"><thead><tr><th>of</th><th>key</th><th>P</th><th>P_cp</th><th>P_t</th><th>in the target</th></tr></thead><tbody>`;
      for (const p of t.properties) {
        const st = p.status === "kept" ? badge("ok", ICON.ok, "kept") : p.status === "substituted" ? badge("subst", ICON.subst, "substituted")
          : badge("bad", ICON.bad, "emptied");
        const pt = p.status === "substituted" ? `<del>${esc(p.p)}</del> → <ins>${esc(p.p_t)}</ins>` : esc(p.p_t);
        html += `<tr><td>${esc(p.group)}</td><td>${esc(p.key)}</td><td>${esc(p.p)}</td><td>${esc(p.p_cp)}</td><td>${pt}</td><td>${st}</td></tr>`;
      }
      html += `</tbody></table></div>`;
    }
    return html + `</section>`;
  }

  function sequenceSection(t) {
    let html = `<section aria-labelledby="h-seq"><h3 id="h-seq">Source S → target S_t</h3>` +
      `<div class="legend"><span>${badge("ok", "=", "kept")}</span><span>${badge("subst", "~", "modified")}</span><span>${badge("bad", ICON.drop, "dropped")}</span><span>${badge("warn", ICON.add, "added")}</span><span><del>source object</del> → <ins>target object</ins> substitution</span></div>` +
      `<div class="scroll-x"><table class="seq" id="sequences"><thead><tr><th class="num">#</th><th>source step</th><th>decision</th><th class="num">#</th><th>target step</th><th>changes</th></tr></thead><tbody>`;
    let k = 0;
    for (const s of t.steps) {
      const dec = { keep: badge("ok", "=", "kept"), modify: badge("subst", "~", "modified"), drop: badge("bad", ICON.drop, "dropped"), add: badge("warn", ICON.add, "added") }[s.decision];
      const changes = [];
      if (s.removed.length || s.added.length) {
        changes.push(`<span aria-hidden="true">${ICON.subst}</span> ` + (s.removed.length ? s.removed.map((x) => `<del>${esc(x)}</del>`).join(", ") : "—") + " → " +
          (s.added.length ? s.added.map((x) => `<ins>${esc(x)}</ins>`).join(", ") : "—"));
      }
      if (s.makes && s.makes.length) changes.push("makes " + s.makes.map(esc).join(", "));
      const num = s.decision === "drop" ? "" : ++k;
      html += `<tr class="${s.decision === "drop" ? "dropped" : ""}" data-decision="${s.decision}"><td class="num">${s.source == null ? "" : s.source + 1}</td>` +
        `<td class="src">${s.decision === "drop" ? `<del>${esc(s.source_text)}</del>` : esc(s.source_text || "")}</td><td class="dec">${dec}</td><td class="num">${num}</td>` +
        `<td>${esc(s.target_text || "")}${s.objects.length ? ` <span class="muted mono">[${s.objects.map(esc).join(", ")}]</span>` : ""}</td><td>${changes.join("<br>")}</td></tr>`;
    }
    return html + `</tbody></table></div></section>`;
  }

  function sceneObjects(scene) {
    const objects = {};
    for (const o of scene.objects) objects[o.id] = { name: o.name, place: o.carrier ? { [o.relation]: o.carrier } : "free", states: o.state ? [o.state] : [] };
    return objects;
  }
  function sceneMarks(scene) {
    const marks = {};
    const cls = { missing: ["missing", "✕ missing"], substituted: ["substituted", "⇄"], used: ["used", "● used"], substitute: ["substituted", "⇄"] };
    for (const o of scene.objects) if (o.mark) marks[o.id] = { cls: cls[o.mark][0], label: cls[o.mark][1] + (o.note ? " " + o.note : "") };
    return marks;
  }

  function sceneSection(t) {
    const fixed = (s) => s.objects.filter((o) => o.place).map((o) => o.id);
    return `<section aria-labelledby="h-scenes"><h3 id="h-scenes">Scene graphs</h3>` +
      `<div class="legend"><span class="scene"><span class="obj missing">name ✕ missing</span> source object the target lacks</span><span class="scene"><span class="obj substituted">name ⇄ → other</span> substituted</span><span class="scene"><span class="obj used">name ● used</span> used by S_t</span></div>` +
      `<div class="grid2"><div><h4>Source G</h4><div class="scene" id="scene-source">${drawScene(sceneObjects(t.source_scene), sceneMarks(t.source_scene), { fixed: fixed(t.source_scene) })}</div></div>` +
      `<div><h4>Target G_t</h4><div class="scene" id="scene-target">${drawScene(sceneObjects(t.target_scene), sceneMarks(t.target_scene), { fixed: fixed(t.target_scene) })}</div></div></div></section>`;
  }

  function planSection(t) {
    let html = `<section aria-labelledby="h-plan" id="plan"><h3 id="h-plan">Primitive plan, step by step</h3>` +
      `<p class="muted">Keys: ← → step back and forward, Home / End first and last, F first failure${DATA.kind === "run" ? ", Esc back to the list" : ""}. Click a primitive to jump to it.</p>` +
      `<div class="stepper" id="stepper" tabindex="0" aria-label="Plan stepper"><div class="controls" role="toolbar" aria-label="Step through the plan">` +
      `<button id="step-first" type="button">« First</button><button id="step-prev" type="button">◀ Previous</button>` +
      `<button id="step-next" type="button">Next ▶</button><button id="step-last" type="button">Last »</button>` +
      (t.plan.first_failure ? `<button id="step-failure" type="button">✕ First failure</button>` : "") +
      `<span class="pos" id="step-pos" aria-live="polite"></span></div>` +
      `<div class="current" id="step-current"></div><div class="stepper-body"><div class="plan-list" id="plan-list"><ol>`;
    let pos = 1;
    t.plan.steps.forEach((step) => {
      html += `<li class="step"><span class="desc">${esc(step.description)}</span>`;
      if ((step.made && step.made.length) || (step.findings && step.findings.length) || !step.primitives.length) {
        const label = (step.made || []).length ? "makes " + step.made.map((m) => m.name).join(", ") : "step start";
        html += ` <button class="prim" type="button" data-pos="${pos++}">${esc(label)}</button>` +
          ((step.findings || []).length ? ` ${badge("bad", ICON.bad, step.findings[0].kind.replace(/_/g, " "))}` : "");
      }
      html += `<ol>`;
      step.primitives.forEach((p) => {
        const mark = p.outcome === "failed" ? `<span class="badge bad"><span aria-hidden="true">${ICON.bad}</span> failed</span>` :
          p.outcome === "redundant" ? `<span class="badge warn"><span aria-hidden="true">${ICON.warn}</span> additional</span>` : "";
        html += `<li><button class="prim" type="button" data-pos="${pos++}">${esc(p.text)}</button> ${mark}</li>`;
      });
      html += `</ol></li>`;
    });
    html += `</ol>${t.plan.steps.length ? "" : `<p class="muted">No primitive plan: ${t.error ? "the transfer failed." : "this system makes none."}</p>`}</div><div class="world" id="world"></div></div></div></section>`;
    return html;
  }

  function extraSection(t) {
    let html = "";
    if (t.refinements && t.refinements.length) {
      html += `<section aria-labelledby="h-ref"><h3 id="h-ref">Rewrites after executor findings</h3><ol>`;
      for (const r of t.refinements) html += `<li>round ${r.round}: ${r.executable_steps} of ${r.steps} steps executable${r.first_failure ? " — first failure: " + esc(r.first_failure) : ""}</li>`;
      html += `</ol></section>`;
    }
    if (t.calls && t.calls.length) {
      html += `<section aria-labelledby="h-calls"><h3 id="h-calls">Model calls</h3><div class="scroll-x"><table><thead><tr><th>stage</th><th class="num">round</th><th class="num">prompt tokens</th><th class="num">reused</th><th class="num">decoded</th><th class="num">seconds</th></tr></thead><tbody>`;
      for (const c of t.calls) html += `<tr><td>${esc(c.stage)}</td><td class="num">${c.round}</td><td class="num">${c.prompt_tokens}</td><td class="num">${c.reused_prompt_tokens}</td><td class="num">${c.generated_tokens}</td><td class="num">${c.computed ? c.seconds.toFixed(2) : "shared"}</td></tr>`;
      html += `</tbody></table></div></section>`;
    }
    return html;
  }

  function firstFailurePos() {
    const f = stepper.t.plan.first_failure;
    if (!f) return stepper.at;
    const idx = stepper.positions.findIndex((p) => p.step === f.step && (f.primitive == null ? p.kind === "step" : p.primitive === f.primitive));
    return idx < 0 ? stepper.at : idx;
  }

  function goTo(k) {
    if (!stepper) return;
    const ps = stepper.positions;
    k = Math.max(0, Math.min(ps.length - 1, k));
    stepper.at = k;
    const p = ps[k], plan = stepper.t.plan;
    $("#step-first").disabled = $("#step-prev").disabled = k === 0;
    $("#step-next").disabled = $("#step-last").disabled = k === ps.length - 1;
    const total = ps.length - 1;
    let cur = "", focus = [];
    if (p.kind === "start") {
      $("#step-pos").textContent = `Before the first step (0 of ${total})`;
      cur = `<div class="muted">The target scene before the activity.${total ? " Press Next (→) to run the first primitive." : ""}</div>`;
    } else {
      const step = plan.steps[p.step];
      $("#step-pos").textContent = `Step ${p.step + 1} of ${plan.steps.length} · position ${k} of ${total}`;
      cur = `<div><strong>Step ${p.step + 1}:</strong> ${esc(step.description)}</div>`;
      if (p.kind === "step") {
        cur += `<div class="prim">${(step.made || []).length ? "makes " + esc(step.made.map((m) => m.name).join(", ")) : "step start"}</div>`;
        for (const f of step.findings || []) cur += `<div class="finding">${badge("bad", ICON.bad, f.kind.replace(/_/g, " "))} ${esc(f.message)}</div>`;
        focus = (step.made || []).map((m) => m.object);
      } else {
        const prim = step.primitives[p.primitive];
        cur += `<div><span class="prim" id="current-primitive">${esc(prim.text)}</span> ${outcomeBadge(prim)}</div>`;
        if (prim.finding) cur += `<div class="finding" id="current-finding">${esc(prim.finding.message)}</div>`;
        focus = prim.ids || [];
      }
    }
    $("#step-current").innerHTML = cur;
    document.querySelectorAll("#plan-list button.prim").forEach((b) => {
      const pos = +b.dataset.pos;
      if (pos === k) { b.setAttribute("aria-current", "step"); } else { b.removeAttribute("aria-current"); }
      b.classList.toggle("future", pos > k);
    });
    const active = $(`#plan-list button.prim[data-pos="${k}"]`);
    if (active) {
      const box = $("#plan-list"), top = active.offsetTop - box.offsetTop;
      if (top < box.scrollTop || top > box.scrollTop + box.clientHeight - 30) box.scrollTop = Math.max(0, top - box.clientHeight / 3);
    }
    renderWorld(p.world, focus);
  }

  function renderWorld(world, focus) {
    const hands = world.agent.hands || {};
    const nameOf = (id) => (id && world.objects[id] ? world.objects[id].name : id);
    const held = (h) => {
      const id = hands[h];
      if (!id) return `<span class="muted">empty</span>`;
      const inside = Object.entries(world.objects).filter(([, o]) => carrierOf(o.place) === id).map(([, o]) => o.name);
      return esc(nameOf(id)) + (inside.length ? ` <span class="muted">(with ${esc(inside.join(", "))})</span>` : "");
    };
    const marks = {};
    for (const [id, o] of Object.entries(world.objects)) if (o.origin && o.origin.made) marks[id] = { cls: "made", label: "★ made" };
    const fixed = stepper.t.plan.fixed || [];
    $("#world").innerHTML = `<dl class="agent"><dt>agent at</dt><dd id="agent-at">${world.agent.at ? esc(nameOf(world.agent.at)) : '<span class="muted">not moved yet</span>'}` +
      (world.agent.near && world.agent.near !== world.agent.at ? ` <span class="muted">(near ${esc(nameOf(world.agent.near))})</span>` : "") + `</dd>` +
      `<dt>right hand</dt><dd id="hand-right">${held("right")}</dd><dt>left hand</dt><dd id="hand-left">${held("left")}</dd></dl>` +
      `<div class="scene" id="scene-world">${drawScene(world.objects, marks, { fixed, here: world.agent.near, focus })}</div>`;
  }

  // ---------------------------------------------------------------- routing and keys
  function route() {
    const m = /^#t\/(\d+)$/.exec(location.hash);
    const runView = $("#run-view"), tv = $("#transfer-view");
    if (DATA.kind === "transfer") { runView.hidden = true; tv.hidden = false; if (!stepper) renderTransfer(0); return; }
    if (m) {
      runView.hidden = true; tv.hidden = false;
      renderTransfer(+m[1]);
      const h = $("#transfer-title");
      if (h) h.focus({ preventScroll: true });
      window.scrollTo(0, 0);
    } else {
      tv.hidden = true; runView.hidden = false; stepper = null;
      buildList();
      const back = list.lastOpened;
      if (back != null) { const a = $(`#pairs tr[data-i="${back}"] a`); if (a) a.focus(); }
    }
    if (m) list.lastOpened = +m[1];
  }

  document.addEventListener("keydown", (e) => {
    if (!stepper || $("#transfer-view").hidden || e.altKey || e.ctrlKey || e.metaKey) return;
    const tag = (e.target && e.target.tagName) || "";
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") return;
    if (e.key === "Escape" && DATA.kind === "run") { location.hash = "#list"; e.preventDefault(); return; }
    const keys = { ArrowRight: () => goTo(stepper.at + 1), ArrowLeft: () => goTo(stepper.at - 1), Home: () => goTo(0),
      End: () => goTo(stepper.positions.length - 1), f: () => goTo(firstFailurePos()), F: () => goTo(firstFailurePos()) };
    if (keys[e.key]) { keys[e.key](); e.preventDefault(); }
  });

  // For tests and people debugging a report: the stepper's state.
  window.retaskReport = {
    data: DATA,
    transfer,
    position: () => (stepper ? { at: stepper.at, count: stepper.positions.length, world: stepper.positions[stepper.at].world } : null),
    finalWorld: () => (stepper ? stepper.positions[stepper.positions.length - 1].world : null),
  };
  window.addEventListener("hashchange", route);
  route();
  document.body.dataset.ready = "1";
  if (window.performance && performance.mark) performance.mark("retask-rendered");
})();
