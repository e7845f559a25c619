// The Models page: the model registry, training launch, live loss / validation curves (inline SVG)
// and "detect on a sequence". Server text goes into the DOM through textContent only.

import { api } from "./api.js";
import { startPage } from "./nav.js";
import { $, ROLE_RANK, el, num, show } from "./dom.js";

const POLL_MS = 2000;
const ACTIVE = new Set(["queued", "training"]);
const SVG = "http://www.w3.org/2000/svg";

const state = { canLead: false, models: [], selected: null, timer: null };

function bytes(n) {
  if (!n) return "—";
  return n >= 1e6 ? `${(n / 1e6).toFixed(1)} MB` : `${(n / 1e3).toFixed(0)} kB`;
}

function duration(seconds) {
  if (!seconds) return "—";
  if (seconds < 120) return `${Math.round(seconds)} s`;
  const minutes = Math.floor(seconds / 60);
  return minutes < 120 ? `${minutes} min` : `${Math.floor(minutes / 60)} h ${minutes % 60} min`;
}

/** Recall and precision over every range bin of one epoch's validation, and the median
 *  diameter error of the closest bin that has one (the trainer's bins are 1 m up to 15 m). */
function epochScores(entry) {
  let matched = 0;
  let missed = 0;
  let fps = 0;
  const diam = [];
  for (const b of entry.bins || []) {
    matched += b.matched;
    missed += b.missed;
    fps += b.false_positives;
    if (typeof b.median_diameter_error_m === "number") diam.push(b.median_diameter_error_m);
  }
  return {
    recall: matched + missed ? matched / (matched + missed) : null,
    precision: matched + fps ? matched / (matched + fps) : null,
    diameter: diam.length ? diam.sort((a, b) => a - b)[Math.floor(diam.length / 2)] : null,
  };
}

function bestRecall(model) {
  const history = (model.metrics && model.metrics.history) || [];
  const best = [...history].reverse().find((h) => h.best) || history[history.length - 1];
  return best ? epochScores(best).recall : null;
}

// --- the table ----------------------------------------------------------------------------------

function renderModels() {
  const body = $("models-table").querySelector("tbody");
  body.replaceChildren();
  for (const m of state.models) {
    const tr = el("tr");
    tr.dataset.modelId = m.id;
    const nameCell = el("td");
    const link = el("a", m.name);
    link.href = `#model-${m.id}`;
    link.addEventListener("click", (event) => {
      event.preventDefault();
      select(m.id);
    });
    nameCell.append(link);
    tr.append(nameCell, el("td", m.kind));
    const status = el("td");
    status.append(el("span", m.status, `status status-${m.status}`));
    tr.append(status);
    const recall = bestRecall(m);
    tr.append(
      el("td", m.epochs_done, "num"),
      el("td", recall === null ? "—" : `${(100 * recall).toFixed(1)} %`, "num"),
      el("td", bytes(m.checkpoint_bytes), "num"),
      el("td", duration(m.train_seconds), "num"),
      el("td", m.device || "—"),
    );
    if (state.selected === m.id) tr.classList.add("selected");
    body.append(tr);
  }
  $("models-empty").hidden = state.models.length > 0;
}

// --- the curves ---------------------------------------------------------------------------------

function line(svg, points, color, label) {
  if (!points.length) return;
  const path = document.createElementNS(SVG, "polyline");
  path.setAttribute("points", points.map(([x, y]) => `${x.toFixed(1)},${y.toFixed(1)}`).join(" "));
  path.setAttribute("fill", "none");
  path.setAttribute("stroke", color);
  path.setAttribute("stroke-width", "2");
  path.dataset.series = label;
  svg.append(path);
  for (const [x, y] of points) {
    const dot = document.createElementNS(SVG, "circle");
    dot.setAttribute("cx", x.toFixed(1));
    dot.setAttribute("cy", y.toFixed(1));
    dot.setAttribute("r", "2.5");
    dot.setAttribute("fill", color);
    svg.append(dot);
  }
}

function text(svg, x, y, value, anchor = "start") {
  const t = document.createElementNS(SVG, "text");
  t.setAttribute("x", x);
  t.setAttribute("y", y);
  t.setAttribute("font-size", "11");
  t.setAttribute("text-anchor", anchor);
  t.setAttribute("fill", "#444");
  t.textContent = value;
  svg.append(t);
}

function drawCurves(history) {
  const svg = $("curves");
  svg.replaceChildren();
  const W = 640;
  const H = 240;
  const left = 48;
  const right = 40;
  const top = 12;
  const bottom = 28;
  const frame = document.createElementNS(SVG, "rect");
  frame.setAttribute("x", left);
  frame.setAttribute("y", top);
  frame.setAttribute("width", W - left - right);
  frame.setAttribute("height", H - top - bottom);
  frame.setAttribute("fill", "#fbfdfb");
  frame.setAttribute("stroke", "#cfd8d0");
  svg.append(frame);
  svg.dataset.epochs = history.length;
  if (!history.length) {
    text(svg, W / 2, H / 2, "no finished epoch yet", "middle");
    return;
  }
  const epochs = history.map((h) => h.epoch);
  const train = history.map((h) => (h.train_losses || {}).total);
  const val = history.map((h) => (h.val_losses || {}).total);
  const recall = history.map((h) => epochScores(h).recall);
  const losses = [...train, ...val].filter((v) => typeof v === "number" && Number.isFinite(v));
  const maxLoss = Math.max(...losses, 1e-9);
  const e0 = Math.min(...epochs);
  const e1 = Math.max(...epochs);
  const sx = (e) => left + ((e - e0) / Math.max(e1 - e0, 1)) * (W - left - right);
  const sy = (v, max) => top + (1 - v / max) * (H - top - bottom);
  const series = (values, max) =>
    values.flatMap((v, i) => (typeof v === "number" && Number.isFinite(v) ? [[sx(epochs[i]), sy(v, max)]] : []));
  line(svg, series(train, maxLoss), "#2e7d32", "train_loss");
  line(svg, series(val, maxLoss), "#1565c0", "val_loss");
  line(svg, series(recall, 1), "#ef6c00", "val_recall");
  text(svg, left - 6, top + 10, maxLoss.toPrecision(3), "end");
  text(svg, left - 6, H - bottom, "0", "end");
  text(svg, W - right + 6, top + 10, "100 %");
  text(svg, W - right + 6, H - bottom, "0 %");
  text(svg, left, H - 8, `epoch ${e0}`);
  text(svg, W - right, H - 8, `epoch ${e1}`, "end");
}

// --- the selected model -------------------------------------------------------------------------

function renderDetail(model) {
  const panel = $("detail");
  panel.hidden = false;
  panel.dataset.modelId = model.id;
  panel.dataset.status = model.status;
  $("detail-title").textContent = `Model ${model.name}`;
  const parts = [`${model.kind}`, model.status, `${model.epochs_done} epochs`];
  if (model.metrics && model.metrics.stop_reason) parts.push(`stopped: ${model.metrics.stop_reason}`);
  if (model.error) parts.push(`error: ${model.error}`);
  $("detail-summary").textContent = parts.join(" · ");
  const history = (model.metrics && model.metrics.history) || [];
  drawCurves(history);
  const body = $("epochs-table").querySelector("tbody");
  body.replaceChildren();
  for (const h of history) {
    const s = epochScores(h);
    const tr = el("tr");
    if (h.best) tr.classList.add("best");
    tr.append(
      el("td", h.epoch, "num"),
      el("td", num((h.train_losses || {}).total), "num"),
      el("td", num((h.val_losses || {}).total), "num"),
      el("td", s.recall === null ? "—" : `${(100 * s.recall).toFixed(1)} %`, "num"),
      el("td", s.precision === null ? "—" : `${(100 * s.precision).toFixed(1)} %`, "num"),
      el("td", num(s.diameter), "num"),
      el("td", num(h.seconds, 1), "num"),
    );
    body.append(tr);
  }
  const download = $("detail-download");
  download.hidden = !(state.canLead && model.checkpoint_path);
  download.href = `/api/models/${model.id}/checkpoint`;
  $("detect-form").hidden = !(state.canLead && model.status === "ready");
  $("detail-config").textContent = JSON.stringify(
    { config: model.config, datasets: model.dataset_paths, device: model.device }, null, 2,
  );
}

async function select(id) {
  state.selected = id;
  history.replaceState(null, "", `#model-${id}`);
  const model = await api(`/api/models/${id}`);
  renderDetail(model);
  renderModels();
}

// --- polling and forms --------------------------------------------------------------------------

async function refresh() {
  clearTimeout(state.timer);
  try {
    const page = await api("/api/models");
    state.models = page.data;
    show($("page-error"), "");
    renderModels();
    const current = state.models.find((m) => m.id === state.selected);
    if (current) renderDetail(current);
  } catch (err) {
    if (err.status === 401) return;
    show($("page-error"), `Could not load the models: ${err.detail || err.message}`);
  }
  const busy = state.models.some((m) => ACTIVE.has(m.status));
  state.timer = setTimeout(refresh, busy ? POLL_MS : 4 * POLL_MS);
}

async function setUpTraining() {
  $("train-panel").hidden = false;
  const datasets = await api("/api/datasets");
  const select = $("train-datasets");
  for (const d of datasets.data) {
    const option = el("option", `${d.name} (${d.frame_count} frames, ${d.label_count} labels)`);
    option.value = d.name;
    select.append(option);
  }
  $("train-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    show($("train-error"), "");
    show($("train-ok"), "");
    const body = {
      name: $("train-name").value.trim(),
      kind: $("train-kind").value,
      exports: [...select.selectedOptions].map((o) => o.value),
      device: $("train-device").value,
    };
    if ($("train-epochs").value) body.epochs = Number($("train-epochs").value);
    if ($("train-minutes").value) body.max_minutes = Number($("train-minutes").value);
    $("train-submit").disabled = true;
    try {
      const launched = await api("/api/models/train", { method: "POST", body });
      show($("train-ok"), `Training ${launched.model.name} queued as job ${launched.job.id}.`);
      state.selected = launched.model.id;
      await refresh();
    } catch (err) {
      show($("train-error"), err.detail || err.message);
    } finally {
      $("train-submit").disabled = false;
    }
  });
}

async function setUpDetect() {
  const sequences = await api("/api/sequences");
  const select = $("detect-sequence");
  for (const s of sequences.data) {
    const option = el("option", `${s.name} (${s.frame_count} frames)`);
    option.value = s.id;
    select.append(option);
  }
  $("detect-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    show($("detect-error"), "");
    show($("detect-ok"), "");
    const body = { sequence_id: Number(select.value) };
    if ($("detect-frames").value.trim()) body.frames = $("detect-frames").value.trim();
    try {
      const job = await api(`/api/models/${state.selected}/detect`, { method: "POST", body });
      show($("detect-ok"), `Detection queued as job ${job.id}; its run appears in the review view.`);
    } catch (err) {
      show($("detect-error"), err.detail || err.message);
    }
  });
}

async function start() {
  let user;
  try {
    user = await startPage("models");
  } catch {
    return; // not signed in (api() goes to the login page) or unreachable (the banner says so)
  }
  state.canLead = (ROLE_RANK[user.role] ?? -1) >= ROLE_RANK.lead;
  const match = /^#model-(\d+)$/.exec(window.location.hash);
  if (match) state.selected = Number(match[1]);
  if (state.canLead) {
    await setUpTraining();
    await setUpDetect();
  }
  await refresh();
}

start();
