// The Datasets page: every export with its size, frames, labels and manifest; leads download a
// .tar of the folder (GET /api/datasets/{id}/download) or delete it (with a confirmation).

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { bytes, when } from "./format.js";
import { atLeast, startPage } from "./nav.js";

const state = { user: null, sequences: new Map() };

async function remove(dataset, button) {
  if (!window.confirm(`Delete the dataset ${dataset.name} and its folder? This cannot be undone.`)) return;
  button.disabled = true;
  try {
    await api(`/api/datasets/${dataset.id}`, { method: "DELETE" });
    show($("action-error"), "");
    await load();
  } catch (err) {
    button.disabled = false;
    show($("action-error"), `Could not delete ${dataset.name}: ${err.detail || err.message}`);
  }
}

function row(dataset, details) {
  const lead = atLeast(state.user, "lead");
  const tr = el("tr");
  tr.id = `dataset-${dataset.id}`;
  tr.dataset.datasetId = dataset.id;
  const name = el("td", null, "cell-name");
  name.append(el("strong", dataset.name));
  if (dataset.description) name.append(el("span", dataset.description, "sub"));
  const manifest = el("details", null, "manifest");
  manifest.append(el("summary", "Manifest"), el("pre", JSON.stringify(details ? details.manifest : {}, null, 2), "config"));
  name.append(manifest);
  if (details && !details.present) name.append(el("span", details.problem, "sub error-line"));
  const seqs = el("td");
  for (const id of dataset.sequence_ids || []) {
    const a = el("a", state.sequences.get(id) || `#${id}`);
    a.href = `/sequences/${id}`;
    seqs.append(a, " ");
  }
  const actions = el("td", null, "cell-actions");
  if (lead && details && details.present) {
    const a = el("a", "Download .tar", "button button-small");
    a.href = `/api/datasets/${dataset.id}/download`;
    a.dataset.action = "download";
    actions.append(a);
  }
  if (lead) {
    const del = el("button", "Delete", "button button-danger button-small");
    del.type = "button";
    del.dataset.action = "delete";
    del.setAttribute("aria-label", `Delete dataset ${dataset.name}`);
    del.addEventListener("click", () => remove(dataset, del));
    actions.append(del);
  }
  tr.append(name, seqs, el("td", dataset.frame_count, "num"), el("td", dataset.label_count, "num"),
    el("td", details ? bytes(details.size_bytes) : "—", "num"), el("td", when(dataset.created_at)), actions);
  return tr;
}

async function load() {
  try {
    const [page, sequences] = await Promise.all([api("/api/datasets"), api("/api/sequences")]);
    state.sequences = new Map((sequences.data || []).map((s) => [s.id, s.name]));
    const list = page.data || [];
    const details = await Promise.all(list.map((d) => api(`/api/datasets/${d.id}/details`).catch(() => null)));
    $("datasets-table").tBodies[0].replaceChildren(...list.map((d, i) => row(d, details[i])));
    $("datasets-table").hidden = list.length === 0;
    $("datasets-empty").hidden = list.length !== 0;
    show($("page-error"), "");
    if (window.location.hash) document.querySelector(window.location.hash)?.classList.add("selected");
  } catch (err) {
    if (err.status === 401) return;
    show($("page-error"), `Could not load the datasets: ${err.detail || err.message}`);
  }
}

async function start() {
  state.user = await startPage("datasets");
  $("refresh").addEventListener("click", load);
  await load();
}

start().catch(() => {});
