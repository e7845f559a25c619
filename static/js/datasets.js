// The dashboard's list of exported datasets, with a download link (an uncompressed .tar of the
// export folder, streamed with the user's session) for leads and admins.
//
// Data goes into the DOM through textContent / attributes only (never innerHTML).

import { api } from "./api.js";
import { $, ROLE_RANK } from "./dom.js";

function cell(text, className) {
  const td = document.createElement("td");
  if (className) td.className = className;
  td.textContent = text;
  return td;
}

function createdText(value) {
  if (!value) return "";
  const text = /(?:[zZ]|[+-]\d\d:?\d\d)$/.test(value) ? value : `${value}Z`;
  const date = new Date(text);
  return Number.isNaN(date.getTime()) ? "" : date.toLocaleString();
}

function downloadCell(dataset, canDownload) {
  const td = document.createElement("td");
  if (!canDownload) {
    const note = document.createElement("span");
    note.className = "muted small";
    note.textContent = "Leads download";
    td.append(note);
    return td;
  }
  const link = document.createElement("a");
  link.className = "button button-small download-link";
  link.href = `/api/datasets/${encodeURIComponent(dataset.id)}/download`;
  link.setAttribute("download", `${dataset.name}.tar`);
  link.setAttribute("aria-label", `Download ${dataset.name} as a .tar archive`);
  link.dataset.action = "download";
  link.textContent = "Download .tar";
  td.append(link);
  return td;
}

function render(list, canDownload) {
  const rows = list.map((d) => {
    const tr = document.createElement("tr");
    tr.dataset.datasetId = String(d.id);
    const name = cell(d.name, "cell-name");
    name.title = d.path;
    tr.append(
      name,
      cell(Number(d.frame_count).toLocaleString(), "num"),
      cell(Number(d.label_count).toLocaleString(), "num"),
      cell(createdText(d.created_at)),
      downloadCell(d, canDownload),
    );
    return tr;
  });
  $("datasets-table").tBodies[0].replaceChildren(...rows);
  $("datasets-table").hidden = list.length === 0;
  $("datasets-empty").hidden = list.length !== 0;
}

async function load(canDownload) {
  const error = $("datasets-error");
  try {
    const page = await api("/api/datasets", { redirectOn401: false });
    error.hidden = true;
    render(page.data, canDownload);
  } catch (err) {
    if (err.status === 401) return; // the dashboard sends the visitor to the login page
    error.textContent = `Could not load the datasets: ${err.detail || err.message}`;
    error.hidden = false;
  }
}

async function start() {
  let user;
  try {
    user = await api("/api/auth/me", { redirectOn401: false });
  } catch {
    return; // not signed in, or the server is away: dashboard.js reports it
  }
  const canDownload = (ROLE_RANK[user.role] ?? -1) >= ROLE_RANK.lead;
  $("datasets-refresh").addEventListener("click", () => load(canDownload));
  await load(canDownload);
}

start();
