// The dashboard: who is signed in, sequences, jobs with live progress, and the launch form.
//
// All data goes into the DOM through textContent / attributes (never innerHTML), so names,
// messages and error texts from the server are always shown literally.

import { api } from "./api.js";
import { JobForm, kindLabel, parseProblems } from "./job-form.js";
import { renderNav } from "./nav.js";
import { STAGE_LABELS } from "./stages.js";

const POLL_MS = 1500;
const SEQUENCES_MAX_AGE_MS = 15000;
const ACTIVE = new Set(["queued", "running"]);
const ROLE_RANK = { viewer: 0, annotator: 1, lead: 2, admin: 3 };

const $ = (id) => document.getElementById(id);

const state = {
  user: null,
  canLead: false,
  kinds: new Map(), // name -> kind
  form: null, // JobForm of the launch form (leads only)
  sequences: new Map(), // id -> sequence
  progress: new Map(), // sequence id -> review progress (GET /api/sequences/{id}/review/progress)
  rows: new Map(), // job id -> row refs
  jobSignature: null,
  sequencesLoadedAt: 0,
  pollTimer: null,
  polling: false,
  pollAgain: false,
  stopped: false,
};

// --- small DOM helpers ---------------------------------------------------------------------------

function el(tag, props = {}, children = []) {
  const node = document.createElement(tag);
  const { className, text, attrs, dataset } = props;
  if (className) node.className = className;
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (attrs) for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (dataset) for (const [k, v] of Object.entries(dataset)) node.dataset[k] = String(v);
  for (const child of children) if (child) node.append(child);
  return node;
}

function setText(node, text) {
  const value = text === null || text === undefined ? "" : String(text);
  if (node.textContent !== value) node.textContent = value;
}

function showMessage(node, message) {
  setText(node, message || "");
  node.hidden = !message;
}

function parseDate(value) {
  if (!value) return null;
  const text = /(?:[zZ]|[+-]\d\d:?\d\d)$/.test(value) ? value : `${value}Z`;
  const date = new Date(text);
  return Number.isNaN(date.getTime()) ? null : date;
}

const timeFormat = new Intl.DateTimeFormat(undefined, { hour: "2-digit", minute: "2-digit", second: "2-digit" });
const dateTimeFormat = new Intl.DateTimeFormat(undefined, {
  month: "short", day: "numeric", hour: "2-digit", minute: "2-digit",
});
const yearDateTimeFormat = new Intl.DateTimeFormat(undefined, { dateStyle: "medium", timeStyle: "short" });

function formatWhen(date) {
  const now = new Date();
  if (date.toDateString() === now.toDateString()) return timeFormat.format(date);
  if (date.getFullYear() === now.getFullYear()) return dateTimeFormat.format(date);
  return yearDateTimeFormat.format(date);
}

function formatDuration(seconds) {
  if (!Number.isFinite(seconds) || seconds < 0) return "";
  if (seconds < 10) return `${seconds.toFixed(1)} s`;
  if (seconds < 120) return `${Math.round(seconds)} s`;
  const minutes = Math.floor(seconds / 60);
  if (minutes < 120) return `${minutes} min ${Math.round(seconds % 60)} s`;
  return `${Math.floor(minutes / 60)} h ${minutes % 60} min`;
}

function updateTime(node, value) {
  const date = parseDate(value);
  if (!date) {
    setText(node, "—");
    node.removeAttribute("datetime");
    return;
  }
  const iso = date.toISOString();
  if (node.getAttribute("datetime") !== iso) {
    node.setAttribute("datetime", iso);
    node.title = date.toLocaleString();
  }
  setText(node, formatWhen(date));
}

// --- header and status ---------------------------------------------------------------------------

function setLive(mode, detail = "") {
  const node = $("live-status");
  node.dataset.state = mode;
  const labels = {
    connecting: "Connecting…",
    live: "Live",
    paused: "Paused (tab hidden)",
    error: "Reconnecting…",
  };
  setText(node, labels[mode] || mode);
  node.title = detail;
}

function showUser(user) {
  setText($("user-name"), user.username);
  const role = $("user-role");
  setText(role, user.role);
  role.dataset.role = user.role;
  $("user-box").hidden = false;
}

async function logout() {
  state.stopped = true;
  clearTimeout(state.pollTimer);
  const button = $("logout");
  button.disabled = true;
  setText(button, "Logging out…");
  try {
    await api("/api/auth/logout", { method: "POST", redirectOn401: false });
  } catch {
    // Already signed out or unreachable: the login page is the right place either way.
  }
  window.location.replace("/login");
}

// --- sequences -----------------------------------------------------------------------------------

function sequenceLabel(id) {
  const sequence = state.sequences.get(id);
  return sequence ? sequence.name : `#${id}`;
}

function renderSequences(list) {
  const tbody = $("sequences-table").tBodies[0];
  const rows = list.map((s) => {
    const nameCell = el("td", { className: "cell-name" }, [
      el("a", { className: "seq-name", text: s.name, attrs: { href: `/sequences/${s.id}` } }),
      s.description ? el("span", { className: "sub", text: s.description }) : null,
    ]);
    if (s.source) nameCell.title = `Source: ${s.source}`;
    const review = s.review_complete
      ? el("span", { className: "badge badge-succeeded", text: "Reviewed" })
      : el("span", { className: "badge badge-neutral", text: "Pending" });
    const counts = el("span", { className: "sub review-counts" });
    const link = el("a", {
      className: "button button-small review-link",
      text: "Review",
      attrs: { href: `/sequences/${s.id}/review`, "aria-label": `Review ${s.name} in 3-D` },
      dataset: { action: "review" },
    });
    const reviewCell = el("td", { className: "cell-review" }, [
      el("div", { className: "review-line" }, [review, link]),
      counts,
    ]);
    const created = el("time");
    updateTime(created, s.created_at);
    const tr = el("tr", { dataset: { sequenceId: s.id, status: s.status } }, [
      nameCell,
      el("td", { className: "num", text: Number(s.frame_count).toLocaleString() }),
      el("td", { className: "cell-stage" }, [el("span", { className: `badge badge-seq-${s.status}`, text: s.status })]),
      reviewCell,
      el("td", {}, [created]),
    ]);
    renderProgress(tr, state.progress.get(s.id));
    return tr;
  });
  tbody.replaceChildren(...rows);
  $("sequences-table").hidden = list.length === 0;
  $("sequences-empty").hidden = list.length !== 0;
  setText($("stat-sequences"), list.length);
  renderSequenceOptions(list);
}

/** Reviewed / remaining counts and the Review link (shown once the sequence has clusters). */
function renderProgress(tr, progress) {
  const counts = tr.querySelector(".review-counts");
  const link = tr.querySelector(".review-link");
  const clustered = Boolean(progress && progress.cluster_set_id !== null);
  link.hidden = !clustered;
  counts.hidden = !clustered;
  if (!clustered) return;
  tr.dataset.reviewed = String(progress.reviewed);
  tr.dataset.remaining = String(progress.remaining);
  setText(counts, progress.summary); // the one count: the review panel and the demo say the same
}

/** The status cell: the last stage done (not "ready" for everything) and the next step. */
function renderStage(tr, status) {
  const done = status.stages.filter((stage) => stage.done);
  const last = done.length ? done[done.length - 1].stage : null;
  const label = last ? STAGE_LABELS[last] || last : "Not ingested";
  const badge = el("span", { className: `badge badge-stage badge-stage-${last || "none"}`, text: label });
  const next = el("span", { className: "sub", text: status.next.kind ? `Next: ${status.next.label}` : status.next.label });
  next.title = status.next.explanation;
  tr.dataset.stage = last || "none";
  tr.querySelector(".cell-stage").replaceChildren(badge, next);
}

async function loadStages() {
  let page;
  try {
    page = await api("/api/sequences/status", { redirectOn401: false });
  } catch {
    return; // the list keeps the stored status until the next refresh
  }
  for (const status of page.data || []) {
    const tr = $("sequences-table").querySelector(`tr[data-sequence-id="${status.sequence_id}"]`);
    if (tr) renderStage(tr, status);
  }
}

async function loadProgress(list) {
  loadStages();
  const ready = list.filter((s) => s.status === "ready").slice(0, 100);
  await Promise.all(
    ready.map(async (s) => {
      try {
        const progress = await api(`/api/sequences/${s.id}/review/progress`, { redirectOn401: false });
        state.progress.set(s.id, progress);
      } catch {
        return; // a sequence without progress keeps its row as it is
      }
      const tr = $("sequences-table").querySelector(`tr[data-sequence-id="${s.id}"]`);
      if (tr) renderProgress(tr, state.progress.get(s.id));
    }),
  );
}

function renderSequenceOptions(list) {
  const select = $("launch-sequence");
  const current = select.value;
  const options = [new Option("— choose a sequence —", "")];
  for (const s of list) options.push(new Option(`${s.name} (#${s.id})`, String(s.id)));
  select.replaceChildren(...options);
  if ([...select.options].some((o) => o.value === current)) select.value = current;
}

async function loadSequences() {
  state.sequencesLoadedAt = Date.now();
  try {
    const page = await api("/api/sequences");
    const list = page.data || [];
    state.sequences = new Map(list.map((s) => [s.id, s]));
    renderSequences(list);
    showMessage($("sequences-error"), "");
    loadProgress(list);
  } catch (err) {
    if (err.status === 401) return;
    showMessage($("sequences-error"), `Could not load sequences: ${err.detail || err.message}`);
  }
}

// --- jobs ----------------------------------------------------------------------------------------

function buildJobRow(job) {
  const refs = {};
  refs.tr = el("tr", { dataset: { jobId: job.id } });

  refs.kind = el("span", { className: "kind" });
  refs.sequence = el("span", { className: "sub" });
  refs.badge = el("span", { className: "badge" });
  refs.flag = el("span", { className: "sub", text: "cancel requested" });
  refs.fill = el("div", { className: "progress-fill" });
  refs.bar = el("div", {
    className: "progress",
    attrs: {
      role: "progressbar",
      "aria-valuemin": 0,
      "aria-valuemax": 100,
      "aria-label": `Progress of job ${job.id}`,
    },
  }, [refs.fill]);
  refs.percent = el("span", { className: "progress-text" });
  refs.summary = el("span", { className: "result-summary" });
  refs.warning = el("span", { className: "result-warning" });
  refs.message = el("span", { className: "message" });
  refs.errorText = el("pre", { className: "error-text" });
  refs.details = el("details", { className: "job-error" }, [
    el("summary", { text: "Error details" }),
    refs.errorText,
  ]);
  refs.attempts = el("td", { className: "num" });
  refs.created = el("time");
  refs.duration = el("span", { className: "sub" });
  refs.actions = el("td", { className: "cell-actions" });

  refs.tr.append(
    el("td", { className: "job-id", text: `#${job.id}` }),
    el("td", {}, [refs.kind, refs.sequence]),
    el("td", {}, [refs.badge, refs.flag]),
    el("td", { className: "col-progress" }, [el("div", { className: "progress-wrap" }, [refs.bar, refs.percent])]),
    el("td", { className: "cell-message" }, [refs.summary, refs.warning, refs.message, refs.details]),
    refs.attempts,
    el("td", {}, [refs.created, refs.duration]),
    refs.actions,
  );
  return refs;
}

function jobDuration(job) {
  const started = parseDate(job.started_at);
  if (!started) return "";
  const finished = parseDate(job.finished_at);
  if (!finished && job.status !== "running") return "";
  const seconds = ((finished || new Date()).getTime() - started.getTime()) / 1000;
  const text = formatDuration(Math.max(0, seconds));
  if (!text) return "";
  return finished ? `took ${text}` : `running ${text}`;
}

/**
 * What a finished job's result says: its one-line `summary`, a `warning`, and whether it needs
 * attention (a warning, or a summary that starts with "0 ", e.g. "0 clusters found: ...").
 */
function resultOutcome(job) {
  const result = job.result && typeof job.result === "object" && !Array.isArray(job.result) ? job.result : {};
  const summary = typeof result.summary === "string" ? result.summary.trim() : "";
  let warning = "";
  if (typeof result.warning === "string") warning = result.warning.trim();
  else if (result.warning) warning = "the job reported a warning";
  const attention = job.status === "succeeded" && Boolean(warning || /^0\s/.test(summary));
  return { summary, warning: warning === summary ? "" : warning, attention };
}

function updateJobRow(refs, job) {
  const { tr } = refs;
  if (tr.dataset.status !== job.status) tr.dataset.status = job.status;
  const outcome = resultOutcome(job);
  if (outcome.attention) tr.dataset.attention = "warning";
  else delete tr.dataset.attention;

  setText(refs.kind, job.kind);
  setText(refs.sequence, job.sequence_id ? `sequence ${sequenceLabel(job.sequence_id)}` : "");
  refs.sequence.hidden = !job.sequence_id;

  // A succeeded job whose result needs attention is a warning (amber), not a green "succeeded".
  setText(refs.badge, outcome.attention ? "warning" : job.status);
  refs.badge.className = `badge badge-${outcome.attention ? "warning" : job.status}`;
  refs.badge.title = outcome.attention ? "Succeeded, but the result needs attention" : "";
  refs.flag.hidden = !(job.cancel_requested && ACTIVE.has(job.status));

  const pct = Math.round(Math.min(Math.max(Number(job.progress) || 0, 0), 1) * 100);
  if (refs.bar.getAttribute("aria-valuenow") !== String(pct)) {
    refs.bar.setAttribute("aria-valuenow", String(pct));
    refs.bar.setAttribute("aria-valuetext", `${pct} percent, ${job.status}`);
    refs.fill.style.width = `${pct}%`;
  }
  refs.bar.dataset.status = job.status;
  if (outcome.attention) refs.bar.dataset.attention = "warning";
  else delete refs.bar.dataset.attention;
  setText(refs.percent, `${pct} %`);

  setText(refs.summary, outcome.summary);
  refs.summary.hidden = !outcome.summary;
  setText(refs.warning, outcome.warning ? `Warning: ${outcome.warning}` : "");
  refs.warning.hidden = !outcome.warning;
  const idle = { queued: "waiting for a worker", running: "started; no progress reported yet" };
  setText(refs.message, job.message || idle[job.status] || "");
  refs.message.hidden = !refs.message.textContent || refs.message.textContent === outcome.summary;
  const error = job.error || "";
  setText(refs.errorText, error);
  refs.details.hidden = !error;

  setText(refs.attempts, `${job.attempts} / ${job.max_attempts}`);
  updateTime(refs.created, job.created_at);
  setText(refs.duration, jobDuration(job));
  refs.duration.hidden = !refs.duration.textContent;

  updateJobActions(refs, job);
}

function updateJobActions(refs, job) {
  const cancellable = state.canLead && ACTIVE.has(job.status) && !job.cancel_requested;
  let button = refs.actions.querySelector("button[data-action=cancel]");
  if (cancellable && !button) {
    button = el("button", {
      className: "button button-danger button-small",
      text: "Cancel",
      attrs: { type: "button", "aria-label": `Cancel job ${job.id}` },
      dataset: { action: "cancel" },
    });
    button.addEventListener("click", () => cancelJob(job.id, button));
    refs.actions.append(button);
  } else if (!cancellable && button) {
    button.remove();
  }
}

async function cancelJob(id, button) {
  button.disabled = true;
  setText(button, "Cancelling…");
  try {
    await api(`/api/jobs/${encodeURIComponent(id)}/cancel`, { method: "POST" });
    showMessage($("job-action-error"), "");
  } catch (err) {
    if (err.status === 401) return;
    showMessage($("job-action-error"), `Could not cancel job #${id}: ${err.detail || err.message}`);
    button.disabled = false;
    setText(button, "Cancel");
  }
  pollNow();
}

function renderJobs(jobs) {
  const tbody = $("jobs-table").tBodies[0];
  const sorted = [...jobs].sort((a, b) => b.id - a.id);
  const seen = new Set();

  sorted.forEach((job, index) => {
    seen.add(job.id);
    let refs = state.rows.get(job.id);
    if (!refs) {
      refs = buildJobRow(job);
      state.rows.set(job.id, refs);
    }
    updateJobRow(refs, job);
    // Move rows only when the order really changed, so focus and open <details> survive.
    const at = tbody.children[index];
    if (at !== refs.tr) tbody.insertBefore(refs.tr, at || null);
  });
  for (const [id, refs] of state.rows) {
    if (!seen.has(id)) {
      refs.tr.remove();
      state.rows.delete(id);
    }
  }

  $("jobs-table").hidden = sorted.length === 0;
  $("jobs-empty").hidden = sorted.length !== 0;
  const count = (s) => sorted.filter((j) => j.status === s).length;
  setText($("stat-running"), count("running"));
  setText($("stat-queued"), count("queued"));
  setText($("stat-failed"), count("failed"));

  // New jobs or status changes often mean sequences changed too (ingest, verify, ...).
  const signature = sorted.map((j) => `${j.id}:${j.status}`).join(",");
  const changed = state.jobSignature !== null && signature !== state.jobSignature;
  state.jobSignature = signature;
  if (changed || Date.now() - state.sequencesLoadedAt > SEQUENCES_MAX_AGE_MS) loadSequences();
}

async function pollJobs() {
  if (state.polling) {
    state.pollAgain = true; // refresh right after the request in flight
    return;
  }
  state.polling = true;
  clearTimeout(state.pollTimer);
  try {
    const page = await api("/api/jobs?limit=50");
    renderJobs(page.data || []);
    showMessage($("jobs-error"), "");
    setLive(document.hidden ? "paused" : "live");
  } catch (err) {
    if (err.status === 401) state.stopped = true; // api() is taking us to the login page
    if (state.stopped) return;
    setLive("error", err.detail || err.message);
    showMessage($("jobs-error"), `Could not refresh jobs: ${err.detail || err.message}`);
  } finally {
    state.polling = false;
    const again = state.pollAgain && !document.hidden;
    state.pollAgain = false;
    if (again && !state.stopped) pollJobs();
    else schedulePoll();
  }
}

function schedulePoll() {
  clearTimeout(state.pollTimer);
  if (state.stopped) return;
  if (document.hidden) {
    setLive("paused");
    return;
  }
  state.pollTimer = setTimeout(pollJobs, POLL_MS);
}

function pollNow() {
  clearTimeout(state.pollTimer);
  pollJobs();
}

// --- launch form ---------------------------------------------------------------------------------

function describeKind() {
  const kind = state.kinds.get($("launch-kind").value) || null;
  setText($("launch-kind-help"), kind ? `${kindLabel(kind)} (job kind ${kind.name}).` : "");
  state.form.setKind(kind);
  const schema = (kind && kind.params_schema) || {};
  const names = Object.keys(schema.properties || {});
  setText(
    $("launch-params-help"),
    kind ? (names.length ? `Top-level keys: ${names.join(", ")}.` : "This kind takes no parameters.") : "",
  );
}

async function loadKinds() {
  try {
    const page = await api("/api/jobs/kinds");
    const kinds = (page.data || []).filter(
      (k) => (ROLE_RANK[state.user.role] ?? -1) >= (ROLE_RANK[k.required_role] ?? 0),
    );
    state.kinds = new Map(kinds.map((k) => [k.name, k]));
    const select = $("launch-kind");
    const options = kinds.map((k) => {
      const option = new Option(kindLabel(k), k.name);
      option.title = k.name;
      return option;
    });
    select.replaceChildren(...options);
    $("launch-submit").disabled = kinds.length === 0;
    if (!kinds.length) showMessage($("launch-error"), "No job kinds are available to your role.");
    describeKind();
  } catch (err) {
    if (err.status === 401) return;
    showMessage($("launch-error"), `Could not load job kinds: ${err.detail || err.message}`);
  }
}

async function launchJob(event) {
  event.preventDefault();
  const submit = $("launch-submit");
  if (submit.disabled) return;
  showMessage($("launch-error"), "");
  showMessage($("launch-ok"), "");
  const form = state.form;
  form.clearErrors();
  const kind = $("launch-kind").value;
  if (!kind) {
    showMessage($("launch-error"), "Choose what to run.");
    return;
  }
  let params;
  try {
    params = form.params();
  } catch (err) {
    showMessage($("launch-error"), err.message);
    $("launch-advanced").open = true;
    $("launch-params").focus();
    return;
  }
  const body = { kind, params, sequence_id: form.sequenceId() };

  submit.disabled = true;
  setText(submit, "Launching…");
  try {
    const job = await api("/api/jobs", { method: "POST", body });
    showMessage($("launch-ok"), `Job #${job.id} (${kindLabel(state.kinds.get(job.kind) || job)}) queued.`);
    pollNow();
  } catch (err) {
    if (err.status === 401) return;
    if (err.status === 422) {
      const problems = parseProblems(err.detail, err.body);
      const unmatched = form.showErrors(problems);
      const marked = unmatched.length < problems.length;
      showMessage($("launch-error"), marked ? `Check the marked fields. ${err.detail}` : err.detail);
    } else {
      showMessage($("launch-error"), err.detail || err.message);
    }
  } finally {
    submit.disabled = false;
    setText(submit, "Launch");
  }
}

function setUpLaunchForm() {
  const form = $("launch-form");
  form.hidden = false;
  form.addEventListener("submit", launchJob);
  state.form = new JobForm({
    fields: $("launch-fields"),
    json: $("launch-params"),
    jsonError: $("launch-json-error"),
    sequence: $("launch-sequence"),
    sequenceField: $("launch-sequence-field"),
    sequenceError: $("launch-sequence-error"),
  });
  $("launch-kind").addEventListener("change", describeKind);
  // Ctrl/Cmd+Enter in the JSON box submits (plain Enter adds a line).
  $("launch-params").addEventListener("keydown", (event) => {
    if (event.key === "Enter" && (event.ctrlKey || event.metaKey)) form.requestSubmit();
  });
  loadKinds();
}

// --- start ---------------------------------------------------------------------------------------

async function start() {
  let user;
  try {
    user = await api("/api/auth/me");
  } catch (err) {
    if (err.status === 401) return;
    showMessage($("page-error"), `Could not reach Arborist: ${err.detail || err.message}. Retrying…`);
    setLive("error", err.detail || err.message);
    setTimeout(start, 3000);
    return;
  }
  showMessage($("page-error"), "");
  state.user = user;
  state.canLead = (ROLE_RANK[user.role] ?? -1) >= ROLE_RANK.lead;
  document.body.dataset.role = user.role;
  showUser(user);
  renderNav("dashboard", user);

  $("logout").addEventListener("click", logout);
  $("sequences-refresh").addEventListener("click", loadSequences);
  document.addEventListener("visibilitychange", () => {
    if (document.hidden) {
      clearTimeout(state.pollTimer);
      setLive("paused");
    } else {
      pollNow();
      if (Date.now() - state.sequencesLoadedAt > SEQUENCES_MAX_AGE_MS) loadSequences();
    }
  });

  if (state.canLead) setUpLaunchForm();
  await loadSequences();
  pollJobs();
}

start();
