// The Jobs page: every job, filtered by kind / status / user (kept in the URL), live while one runs.

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { ACTIVE, jobSequenceId, outcome, when } from "./format.js";
import { kindLabel } from "./job-form.js";
import { loadKinds } from "./launcher.js";
import { startPage } from "./nav.js";

const POLL_MS = 2000;
const state = { kinds: new Map(), users: new Map(), sequences: new Map(), timer: null };

function filters() {
  return { kind: $("filter-kind").value, status: $("filter-status").value, user: $("filter-user").value };
}

function query() {
  const f = filters();
  const q = new URLSearchParams({ limit: "200" });
  if (f.kind) q.set("kind", f.kind);
  if (f.status) q.set("status", f.status);
  if (f.user) q.set("created_by_id", f.user);
  return q;
}

function keepInUrl() {
  const f = filters();
  const q = new URLSearchParams(Object.entries(f).filter(([, v]) => v));
  history.replaceState(null, "", q.toString() ? `/jobs?${q}` : "/jobs");
}

function progressBar(job, o) {
  const pct = Math.round(Math.min(Math.max(Number(job.progress) || 0, 0), 1) * 100);
  const fill = el("div", null, "progress-fill");
  fill.style.width = `${pct}%`;
  const bar = el("div", null, "progress");
  bar.setAttribute("role", "progressbar");
  bar.setAttribute("aria-valuemin", "0");
  bar.setAttribute("aria-valuemax", "100");
  bar.setAttribute("aria-valuenow", String(pct));
  bar.setAttribute("aria-label", `Progress of job ${job.id}`);
  bar.dataset.status = job.status;
  if (o.attention) bar.dataset.attention = "warning";
  bar.append(fill);
  const wrap = el("div", null, "progress-wrap");
  wrap.append(bar, el("span", `${pct} %`, "progress-text"));
  return wrap;
}

function render(jobs) {
  const rows = jobs.map((job) => {
    const o = outcome(job);
    const tr = el("tr");
    tr.dataset.jobId = job.id;
    tr.dataset.kind = job.kind;
    tr.dataset.status = job.status;
    if (o.attention) tr.dataset.attention = "warning";
    const link = el("a", `#${job.id}`, "job-id");
    link.href = `/jobs/${job.id}`;
    const idCell = el("td");
    idCell.append(link);
    const kind = state.kinds.get(job.kind);
    const kindCell = el("td");
    kindCell.append(el("span", kind ? kindLabel(kind) : job.kind, "kind"), el("span", job.kind, "sub"));
    const seq = jobSequenceId(job);
    const seqCell = el("td");
    if (seq) {
      const a = el("a", state.sequences.get(seq) || `#${seq}`);
      a.href = `/sequences/${seq}`;
      seqCell.append(a);
    }
    const status = el("td");
    status.append(el("span", o.label, `badge badge-${o.label}`));
    const progress = el("td", null, "col-progress");
    progress.append(progressBar(job, o));
    const idle = { queued: "waiting for a worker", running: "started; no progress reported yet" };
    const message = el("td", null, "cell-message");
    if (o.summary) message.append(el("span", o.summary, "result-summary"));
    if (o.warning) message.append(el("span", `Warning: ${o.warning}`, "result-warning"));
    const text = job.error ? job.error.split("\n")[0] : job.message || idle[job.status] || "";
    if (text && text !== o.summary) message.append(el("span", text, job.error ? "message error-line" : "message"));
    tr.append(idCell, kindCell, seqCell, status, progress, message,
      el("td", state.users.get(job.created_by_id) || (job.created_by_id ? `#${job.created_by_id}` : "CLI")),
      el("td", when(job.created_at)));
    return tr;
  });
  $("jobs-table").tBodies[0].replaceChildren(...rows);
  $("jobs-table").hidden = rows.length === 0;
  $("jobs-empty").hidden = rows.length !== 0;
}

async function poll() {
  clearTimeout(state.timer);
  let busy = false;
  try {
    const page = await api(`/api/jobs?${query()}`);
    render(page.data || []);
    busy = (page.data || []).some((j) => ACTIVE.has(j.status));
    show($("page-error"), "");
  } catch (err) {
    if (err.status === 401) return;
    show($("page-error"), `Could not load the jobs: ${err.detail || err.message}`);
  }
  if (!document.hidden) state.timer = setTimeout(poll, busy ? POLL_MS : 4 * POLL_MS);
}

async function start() {
  await startPage("jobs");
  const [kinds, users, sequences] = await Promise.all([
    loadKinds(), api("/api/users/names"), api("/api/sequences"),
  ]);
  state.kinds = kinds;
  state.users = new Map((users.data || []).map((u) => [u.id, u.username]));
  state.sequences = new Map((sequences.data || []).map((s) => [s.id, s.name]));
  $("filter-kind").append(...[...kinds.values()].map((k) => new Option(`${kindLabel(k)} (${k.name})`, k.name)));
  $("filter-user").append(...(users.data || []).map((u) => new Option(u.username, String(u.id))));
  const wanted = new URLSearchParams(window.location.search);
  for (const name of ["kind", "status", "user"]) {
    const select = $(`filter-${name}`);
    const value = wanted.get(name);
    if (value && [...select.options].some((o) => o.value === value)) select.value = value;
    select.addEventListener("change", () => {
      keepInUrl();
      poll();
    });
  }
  document.addEventListener("visibilitychange", () => {
    if (!document.hidden) poll();
  });
  await poll();
}

start().catch(() => {});
