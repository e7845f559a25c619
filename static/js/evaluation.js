// The Evaluations page: reports (the paper's Figs 4 and 5 and the tree map as the report's PNGs,
// tables from report.json) and launching an evaluation. textContent only for server text.

import { api } from "./api.js";
import { startPage } from "./nav.js";
import { $, ROLE_RANK, el, num, show } from "./dom.js";

const PLOTS = [
  ["counts_per_range.png", "Matched, false positive and missed trees per range bin (Fig. 4)"],
  ["errors_per_range.png", "x, y and diameter errors per range bin (Fig. 5)"],
  ["tree_map.png", "Tree maps drawn top-down over the true trees"],
];
const state = { sequences: new Map(), selected: null };

function pct(value) {
  return typeof value === "number" && Number.isFinite(value) ? `${(100 * value).toFixed(1)} %` : "—";
}

function renderReport(evaluation) {
  const panel = $("report");
  panel.hidden = false;
  panel.dataset.evaluationId = evaluation.id;
  const report = evaluation.summary || {};
  $("report-title").textContent = `Report ${evaluation.id}: ${report.title || ""}`;
  $("report-summary").textContent =
    `${report.frames ?? "?"} frames · truth: ${evaluation.truth_source} · ` +
    `${report.truth_trees ?? "?"} true trees · detectors: ${evaluation.detectors.join(", ")}`;
  const plots = $("report-plots");
  plots.replaceChildren();
  for (const [name, caption] of PLOTS) {
    if (!evaluation.files.includes(name)) continue;
    const figure = el("figure");
    const img = el("img");
    img.src = `/api/evaluations/${evaluation.id}/files/${name}`;
    img.alt = caption;
    img.dataset.file = name;
    figure.append(img, el("figcaption", caption));
    plots.append(figure);
  }
  const totals = $("totals-table").querySelector("tbody");
  const bins = $("bins-table").querySelector("tbody");
  totals.replaceChildren();
  bins.replaceChildren();
  for (const m of report.methods || []) {
    const t = m.totals || {};
    let mapText = "—";
    if (m.tree_map && m.tree_map.all_trees) {
      mapText = Object.entries(m.tree_map.all_trees)
        .filter(([, v]) => typeof v === "number")
        .map(([k, v]) => `${k} ${Number.isInteger(v) ? v : v.toFixed(3)}`)
        .join(", ");
    }
    const tr = el("tr");
    tr.append(el("td", m.name), el("td", m.kind), el("td", t.matched, "num"),
      el("td", t.false_positives, "num"), el("td", t.missed, "num"), el("td", mapText));
    totals.append(tr);
    for (const b of m.bins || []) {
      if (!b.matched && !b.false_positives && !b.missed) continue;
      const row = el("tr");
      row.append(el("td", m.name), el("td", `${b.lo_m}–${b.hi_m}`),
        el("td", b.matched, "num"), el("td", b.false_positives, "num"), el("td", b.missed, "num"),
        el("td", pct(b.recall), "num"), el("td", pct(b.precision), "num"),
        el("td", num(b.median_position_error_m), "num"), el("td", num(b.median_diameter_error_m), "num"));
      bins.append(row);
    }
  }
  const files = $("report-files");
  files.replaceChildren(el("span", "Files: "));
  for (const name of evaluation.files) {
    const a = el("a", name);
    a.href = `/api/evaluations/${evaluation.id}/files/${name}`;
    files.append(a, document.createTextNode(" "));
  }
}

async function select(id) {
  state.selected = id;
  history.replaceState(null, "", `/evaluations/${id}`);
  renderReport(await api(`/api/evaluations/${id}`));
}

async function loadList() {
  const page = await api("/api/evaluations");
  const body = $("evals-table").querySelector("tbody");
  body.replaceChildren();
  for (const e of page.data) {
    const tr = el("tr");
    const cell = el("td");
    const link = el("a", `#${e.id}${e.track ? " (with tracker)" : ""}`);
    link.href = `/evaluations/${e.id}`;
    link.addEventListener("click", (event) => {
      event.preventDefault();
      select(e.id);
    });
    cell.append(link);
    const seq = state.sequences.get(e.sequence_id);
    tr.append(cell, el("td", seq ? seq.name : e.sequence_id), el("td", e.detectors.join(", ")),
      el("td", e.truth_source), el("td", new Date(e.created_at).toLocaleString()));
    body.append(tr);
  }
  $("evals-empty").hidden = page.data.length > 0;
  return page.data;
}

async function setUpLaunch() {
  $("launch-panel").hidden = false;
  for (const s of state.sequences.values()) {
    const option = el("option", s.name);
    option.value = s.id;
    $("eval-sequence").append(option);
  }
  const models = await api("/api/models");
  for (const m of models.data.filter((x) => x.status === "ready")) {
    const option = el("option", `${m.name} (${m.kind})`);
    option.value = m.name;
    $("eval-models").append(option);
  }
  $("eval-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    show($("eval-error"), "");
    show($("eval-ok"), "");
    const body = {
      sequence_id: Number($("eval-sequence").value),
      models: [...$("eval-models").selectedOptions].map((o) => o.value),
      track: $("eval-track").checked,
    };
    try {
      const job = await api("/api/evaluations", { method: "POST", body });
      show($("eval-ok"), `Evaluation queued as job ${job.id}; reload when it has finished.`);
    } catch (err) {
      show($("eval-error"), err.detail || err.message);
    }
  });
}

async function start() {
  let user;
  try {
    user = await startPage("evaluations");
  } catch {
    return; // not signed in (api() goes to the login page) or unreachable (the banner says so)
  }
  try {
    const sequences = await api("/api/sequences");
    for (const s of sequences.data) state.sequences.set(s.id, s);
    if ((ROLE_RANK[user.role] ?? -1) >= ROLE_RANK.lead) await setUpLaunch();
    const list = await loadList();
    const match = /^\/evaluations\/(\d+)$/.exec(window.location.pathname)
      || /^#evaluation-(\d+)$/.exec(window.location.hash);
    if (match) await select(Number(match[1]));
    else if (list.length) await select(list[0].id);
  } catch (err) {
    show($("page-error"), `Could not load the evaluations: ${err.detail || err.message}`);
  }
}

start();
