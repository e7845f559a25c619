// The Job page: kind, status, progress and message (live while it runs), parameters, the log's
// tail, and the result with links to what the job produced.

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { ACTIVE, duration, jobSequenceId, outcome, parseDate, resultLinks, when } from "./format.js";
import { kindLabel } from "./job-form.js";
import { loadKinds } from "./launcher.js";
import { atLeast, startPage } from "./nav.js";

const POLL_MS = 1500;
const jobId = Number(window.location.pathname.split("/")[2]);
const state = { user: null, kinds: new Map(), users: new Map(), timer: null };

function flatten(value, prefix = "", out = []) {
  if (value && typeof value === "object" && !Array.isArray(value)) {
    const entries = Object.entries(value);
    if (!entries.length && prefix) out.push([prefix, "{}"]);
    for (const [k, v] of entries) flatten(v, prefix ? `${prefix}.${k}` : k, out);
  } else {
    out.push([prefix, Array.isArray(value) ? value.join(", ") : value === null ? "none" : String(value)]);
  }
  return out;
}

function fact(list, term, value, href = null) {
  const dd = el("dd");
  if (href) {
    const a = el("a", value);
    a.href = href;
    dd.append(a);
  } else {
    dd.textContent = value;
  }
  list.append(el("dt", term), dd);
}

function render(job) {
  const o = outcome(job);
  const kind = state.kinds.get(job.kind);
  document.title = `Job #${job.id} · Arborist`;
  $("job-title").textContent = `Job #${job.id}: ${kind ? kindLabel(kind) : job.kind}`;
  $("job-kind").textContent = `Job kind ${job.kind}`;
  const badge = $("job-badge");
  badge.textContent = o.label;
  badge.className = `badge badge-${o.label}`;
  document.body.dataset.jobStatus = job.status;
  const pct = Math.round(Math.min(Math.max(Number(job.progress) || 0, 0), 1) * 100);
  $("job-fill").style.width = `${pct}%`;
  $("job-bar").setAttribute("aria-valuenow", String(pct));
  $("job-bar").dataset.status = job.status;
  $("job-percent").textContent = `${pct} %`;
  const idle = { queued: "waiting for a worker", running: "started; no progress reported yet" };
  $("job-message").textContent = job.message || idle[job.status] || "";

  const facts = $("job-facts");
  facts.replaceChildren();
  const seq = jobSequenceId(job);
  if (seq) fact(facts, "Sequence", `#${seq}`, `/sequences/${seq}`);
  fact(facts, "Launched by", state.users.get(job.created_by_id) || (job.created_by_id ? `#${job.created_by_id}` : "command line"));
  fact(facts, "Created", when(job.created_at));
  if (job.started_at) fact(facts, "Started", when(job.started_at));
  if (job.finished_at) {
    const took = (parseDate(job.finished_at) - parseDate(job.started_at)) / 1000;
    fact(facts, "Finished", `${when(job.finished_at)}${job.started_at ? ` (took ${duration(took)})` : ""}`);
  }
  fact(facts, "Attempts", `${job.attempts} of ${job.max_attempts}`);
  if (job.worker_id) fact(facts, "Worker", job.worker_id);

  $("result-summary").textContent = o.summary || (job.status === "succeeded" ? "Done." : ACTIVE.has(job.status) ? "Not finished yet." : "");
  show($("result-warning"), o.warning ? `Warning: ${o.warning}` : "");
  const links = job.status === "succeeded" ? resultLinks(job) : seq ? [{ label: `Sequence #${seq}`, href: `/sequences/${seq}` }] : [];
  $("result-links").replaceChildren(...links.map((l) => {
    const a = el("a", l.label);
    a.href = l.href;
    const li = el("li");
    li.append(a);
    return li;
  }));
  const error = $("job-error");
  error.textContent = job.error || "";
  error.hidden = !job.error;
  $("result-json").textContent = JSON.stringify(job.result, null, 2);

  const params = flatten(job.params || {});
  $("params-table").tBodies[0].replaceChildren(...params.map(([k, v]) => {
    const tr = el("tr");
    tr.append(el("th", k), el("td", v));
    tr.firstChild.scope = "row";
    return tr;
  }));
  $("params-table").hidden = params.length === 0;
  $("params-empty").hidden = params.length !== 0;

  const cancel = $("job-cancel");
  cancel.hidden = !(atLeast(state.user, "lead") && ACTIVE.has(job.status) && !job.cancel_requested);
}

async function load() {
  clearTimeout(state.timer);
  try {
    const [job, log] = await Promise.all([api(`/api/jobs/${jobId}`), api(`/api/jobs/${jobId}/log`)]);
    render(job);
    const box = $("job-log");
    const atEnd = box.scrollTop + box.clientHeight >= box.scrollHeight - 4;
    box.textContent = log.lines.length ? `${log.truncated ? "…\n" : ""}${log.lines.join("\n")}` : "(nothing logged yet)";
    if (atEnd) box.scrollTop = box.scrollHeight;
    show($("page-error"), "");
    if (ACTIVE.has(job.status) && !document.hidden) state.timer = setTimeout(load, POLL_MS);
  } catch (err) {
    if (err.status === 401) return;
    if (err.status === 404) {
      $("job-title").textContent = "Job not found";
      show($("page-error"), `There is no job #${jobId}. See the list of jobs.`);
      return;
    }
    show($("page-error"), `Could not load the job: ${err.detail || err.message}`);
    state.timer = setTimeout(load, 4 * POLL_MS);
  }
}

async function cancel() {
  const button = $("job-cancel");
  button.disabled = true;
  try {
    await api(`/api/jobs/${jobId}/cancel`, { method: "POST" });
  } catch (err) {
    show($("page-error"), `Could not cancel: ${err.detail || err.message}`);
  }
  button.disabled = false;
  load();
}

async function start() {
  state.user = await startPage("jobs");
  const [kinds, users] = await Promise.all([loadKinds(), api("/api/users/names")]);
  state.kinds = kinds;
  state.users = new Map((users.data || []).map((u) => [u.id, u.username]));
  $("job-cancel").addEventListener("click", cancel);
  document.addEventListener("visibilitychange", () => {
    if (!document.hidden) load();
  });
  await load();
}

start().catch(() => {});
