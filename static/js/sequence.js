// The Sequence page: its stages and next step, a top-down SVG plot of the map and clusters, the
// clusters by status, clustering runs, jobs, exports, detection and track runs, and the
// "Seed review from tree map" button (the map.seed_review job). textContent only for server text.

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { outcome, when } from "./format.js";
import { kindLabel } from "./job-form.js";
import { Launcher, loadKinds } from "./launcher.js";
import { atLeast, startPage } from "./nav.js";
import { nextStep, presetParams, stageList } from "./stages.js";

const SVG = "http://www.w3.org/2000/svg";
const POLL_MS = 3000;
const MEANING = {
  proposed: "found by clustering; waits for an annotator's decision",
  candidate: "smaller than the minimum cluster size; hidden from review until promoted",
  accepted: "a tree: goes into the labels",
  deleted: "not a tree: left out of the labels",
};
const sequenceId = Number(window.location.pathname.split("/")[2]);
const state = { user: null, launcher: null, sequence: null, status: null, trackRuns: [], timer: null };

function svg(tag, attrs = {}) {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  return node;
}

// --- stages and actions ---------------------------------------------------------------------------

function launch(kind) {
  state.launcher.open(kind, sequenceId, { params: presetParams(kind, state.status) });
}

function renderStatus(status) {
  state.status = status;
  $("seq-stages").replaceChildren(stageList(status));
  $("seq-next").replaceChildren(
    nextStep(status, {
      canLaunch: atLeast(state.user, "lead"),
      canReview: atLeast(state.user, "annotator"),
      launch,
    }),
  );
  const review = $("review-link");
  review.hidden = !(status.cluster_set_id !== null && atLeast(state.user, "annotator"));
  review.href = `/sequences/${sequenceId}/review`;
  const counts = status.review;
  const rows = ["proposed", "candidate", "accepted", "deleted"].map((name) => {
    const tr = el("tr");
    tr.dataset.status = name;
    tr.append(el("td", name), el("td", counts[name] ?? 0, "num"), el("td", MEANING[name], "muted"));
    return tr;
  });
  $("status-table").tBodies[0].replaceChildren(...rows);
}

async function setUpActions() {
  $("seq-actions").hidden = false;
  const kinds = await loadKinds();
  const onSequence = [...kinds.values()].filter(
    (k) => ((k.params_schema || {}).properties || {}).sequence_id && atLeast(state.user, k.required_role),
  );
  $("other-kind").replaceChildren(...onSequence.map((k) => new Option(kindLabel(k), k.name)));
  $("other-launch").addEventListener("click", () => launch($("other-kind").value));
  $("seed-review").addEventListener("click", () => launch("map.seed_review"));
}

function renderSeedButton() {
  const button = $("seed-review");
  const has = state.trackRuns.length > 0;
  button.disabled = !has;
  $("seed-help").textContent = has
    ? `proposes the ${state.trackRuns[state.trackRuns.length - 1].tree_count} trees of the latest tree map as a new run to review`
    : "needs a tree map first (a map.track job on a detection run)";
}

// --- the top-down plot --------------------------------------------------------------------------

function drawMap(preview, trees) {
  const plot = $("map-plot");
  plot.replaceChildren();
  const b = preview.bounds;
  plot.dataset.points = preview.points.length;
  plot.dataset.clusters = preview.clusters.length;
  if (!b) {
    const t = svg("text", { x: 50, y: 50, "text-anchor": "middle", "font-size": 4, fill: "#5d6a63" });
    t.textContent = "no map yet: fuse the sequence first";
    plot.append(t);
    $("map-note").textContent = "";
    return;
  }
  const pad = 1;
  const [x0, y0, x1, y1] = [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad];
  const w = Math.max(x1 - x0, 1);
  const h = Math.max(y1 - y0, 1);
  plot.setAttribute("viewBox", `${x0} ${-y1} ${w} ${h}`); // y up: draw at -y
  const r = Math.max(w, h) / 400;
  const dots = preview.points.map(([x, y]) => `M${x} ${-y}h0`).join("");
  plot.append(svg("path", { d: dots, stroke: "#9aa59f", "stroke-width": 2 * r, "stroke-linecap": "round", class: "map-points" }));
  for (const c of preview.clusters) {
    const rect = svg("rect", {
      x: c.x - c.dx / 2, y: -c.y - c.dy / 2, width: Math.max(c.dx, r), height: Math.max(c.dy, r),
      transform: `rotate(${(-c.yaw * 180) / Math.PI} ${c.x} ${-c.y})`,
      class: `cluster cluster-${c.status}`, "stroke-width": 2.5 * r,
    });
    rect.dataset.clusterId = c.id;
    const title = svg("title");
    const diameter = typeof c.diameter_m === "number" ? `, diameter ${c.diameter_m.toFixed(2)} m` : "";
    title.textContent = `cluster ${c.id}: ${c.status}${diameter}`;
    rect.append(title);
    plot.append(rect);
  }
  for (const t of trees) {
    const circle = svg("circle", { cx: t.x, cy: -t.y, r: Math.max(t.diameter_m / 2, r * 2), class: "tree", "stroke-width": 2 * r });
    plot.append(circle);
  }
  // a 1 m scale bar
  plot.append(svg("line", { x1: x0 + 0.5, y1: -y0 - 0.5, x2: x0 + 1.5, y2: -y0 - 0.5, stroke: "#1b2420", "stroke-width": 3 * r }));
  const label = svg("text", { x: x0 + 1.7, y: -y0 - 0.4, "font-size": 6 * r * 2, fill: "#1b2420" });
  label.textContent = "1 m";
  plot.append(label);
  $("map-note").textContent = `${preview.points.length.toLocaleString()} of ${preview.point_count.toLocaleString()} points · ${preview.clusters.length} clusters`;
}

// --- tables ---------------------------------------------------------------------------------------

function fill(table, empty, rows) {
  $(table).tBodies[0].replaceChildren(...rows);
  $(table).hidden = rows.length === 0;
  $(empty).hidden = rows.length !== 0;
}

function renderRuns(runs) {
  const latest = runs.length ? runs[runs.length - 1].id : null;
  fill("runs-table", "runs-empty", [...runs].reverse().map((r) => {
    const tr = el("tr");
    tr.append(el("td", r.id === latest ? `${r.id} (latest)` : r.id), el("td", r.algorithm), el("td", r.cluster_count, "num"), el("td", when(r.created_at)));
    return tr;
  }));
}

function renderJobs(jobs) {
  fill("jobs-table", "jobs-empty", jobs.map((job) => {
    const o = outcome(job);
    const link = el("a", `#${job.id}`);
    link.href = `/jobs/${job.id}`;
    const tr = el("tr");
    tr.dataset.jobId = job.id;
    tr.dataset.status = job.status;
    const first = el("td");
    first.append(link);
    const status = el("td");
    status.append(el("span", o.label, `badge badge-${o.label}`));
    tr.append(first, el("td", job.kind), status, el("td", o.summary || job.message || job.error || ""), el("td", when(job.created_at)));
    return tr;
  }));
}

function renderExports(datasets) {
  const canDownload = atLeast(state.user, "lead");
  fill("exports-table", "exports-empty", datasets.map((d) => {
    const name = el("a", d.name);
    name.href = `/datasets#dataset-${d.id}`;
    const cell = el("td");
    cell.append(name);
    const action = el("td");
    if (canDownload) {
      const a = el("a", "Download .tar", "button button-small");
      a.href = `/api/datasets/${d.id}/download`;
      action.append(a);
    }
    const tr = el("tr");
    tr.append(cell, el("td", d.frame_count, "num"), el("td", d.label_count, "num"), el("td", when(d.created_at)), action);
    return tr;
  }));
}

function renderDetections(detections, tracks) {
  const rows = [
    ...detections.map((r) => ({ id: `detection ${r.id}`, who: r.detector, frames: r.frames.length, n: `${r.detection_count} detections`, at: r.created_at })),
    ...tracks.map((r) => ({ id: `track ${r.id}`, who: r.detector, frames: "", n: `${r.tree_count} trees`, at: r.created_at })),
  ].sort((a, b) => String(b.at).localeCompare(String(a.at)));
  fill("detections-table", "detections-empty", rows.map((r) => {
    const tr = el("tr");
    tr.append(el("td", r.id), el("td", r.who), el("td", r.frames, "num"), el("td", r.n, "num"), el("td", when(r.at)));
    return tr;
  }));
}

// --- loading ------------------------------------------------------------------------------------

async function load() {
  clearTimeout(state.timer);
  try {
    const [sequence, status, preview, runs, jobs, datasets, detections, tracks] = await Promise.all([
      api(`/api/sequences/${sequenceId}`),
      api(`/api/sequences/${sequenceId}/status`),
      api(`/api/sequences/${sequenceId}/map-preview`),
      api(`/api/sequences/${sequenceId}/cluster-sets`),
      api(`/api/jobs?sequence_id=${sequenceId}&limit=50`),
      api("/api/datasets"),
      api(`/api/sequences/${sequenceId}/detection-runs`),
      api(`/api/sequences/${sequenceId}/track-runs`),
    ]);
    state.sequence = sequence;
    document.title = `${sequence.name} · Arborist`;
    $("seq-title").textContent = `Sequence ${sequence.name}`;
    $("seq-summary").textContent = [
      `#${sequence.id}`, `${sequence.frame_count.toLocaleString()} frames`,
      sequence.source_format || null, sequence.description || null,
    ].filter(Boolean).join(" · ");
    if (state.launcher) state.launcher.setSequences([sequence]);
    renderStatus(status);
    state.trackRuns = tracks.data || [];
    let trees = [];
    if (state.trackRuns.length) {
      try {
        trees = (await api(`/api/track-runs/${state.trackRuns[state.trackRuns.length - 1].id}/tree-map`)).trees || [];
      } catch {
        trees = []; // a tree map that cannot be read is left out of the plot; its job says why
      }
    }
    drawMap(preview, trees);
    renderRuns(runs.data || []);
    renderJobs(jobs.data || []);
    renderExports((datasets.data || []).filter((d) => (d.sequence_ids || []).includes(sequenceId)));
    renderDetections(detections.data || [], state.trackRuns);
    if (state.launcher) renderSeedButton();
    show($("page-error"), "");
    const busy = (jobs.data || []).some((j) => j.status === "queued" || j.status === "running");
    state.timer = setTimeout(load, busy ? POLL_MS : 5 * POLL_MS);
  } catch (err) {
    if (err.status === 401) return;
    if (err.status === 404) {
      $("seq-title").textContent = "Sequence not found";
      show($("page-error"), `There is no sequence #${sequenceId}. See the list of sequences.`);
      return;
    }
    show($("page-error"), `Could not load the sequence: ${err.detail || err.message}`);
    state.timer = setTimeout(load, 5 * POLL_MS);
  }
}

async function start() {
  state.user = await startPage("sequences");
  if (atLeast(state.user, "lead")) {
    state.launcher = new Launcher($("main"), { onLaunched: () => setTimeout(load, 1000) });
    await setUpActions();
  }
  await load();
}

start().catch(() => {});
