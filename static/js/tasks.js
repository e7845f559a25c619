// Review tasks on the dashboard: "My tasks" first for annotators (what, how much is left, due, a link
// into the review view); for leads "Review tasks": every task, who reviewed what, an assign form and
// "Send back" (a second review). The panel is built here and put first in <main>; index.html only
// loads this module.
//
// Data goes into the DOM through textContent / attributes only (never innerHTML).

import { api } from "./api.js";
import { $, el, ROLE_RANK, show } from "./dom.js";

const REFRESH_MS = 10_000;

function cell(content, className) {
  const td = el("td", typeof content === "string" || typeof content === "number" ? content : null, className);
  if (content instanceof Node) td.append(content);
  return td;
}

function scopeText(task) {
  if (task.scope === "region" && task.region) {
    const r = task.region;
    return `region x ${r.x_min_m}…${r.x_max_m} m, y ${r.y_min_m}…${r.y_max_m} m`;
  }
  if (task.scope === "clusters") return `${task.cluster_ids.length} listed clusters`;
  return "whole sequence";
}

function dueCell(task) {
  const td = el("td");
  if (!task.due_date) {
    td.append(el("span", "—", "muted"));
    return td;
  }
  td.append(el("span", task.due_date));
  if (task.overdue) td.append(" ", el("span", "overdue", "badge badge-failed"));
  return td;
}

function statusCell(task) {
  const td = el("td");
  const round = task.round > 1 ? ` · review ${task.round}` : "";
  td.append(el("span", `${task.status}${round}`, `badge badge-${task.status === "done" ? "succeeded" : "queued"}`));
  return td;
}

function reviewersText(task) {
  if (!task.reviewers.length) return "—";
  return task.reviewers.map((r) => `${r.username} (${r.clusters})`).join(", ");
}

function actionsCell(task, lead, refresh) {
  const td = el("td", null, "actions");
  const link = el("a", "Review", "button button-small button-primary");
  link.href = task.review_url;
  link.dataset.action = "review-task";
  td.append(link);
  if (task.status === "open" && task.progress.remaining === 0 && task.progress.total > 0) {
    td.append(" ", actionButton("Mark done", `/api/tasks/${task.id}/complete`, refresh));
  }
  if (lead && (task.status === "done" || task.progress.reviewed > 0)) {
    td.append(" ", actionButton("Send back", `/api/tasks/${task.id}/reopen`, refresh,
      "Send this task back for a second review? Its accepted and deleted clusters become proposed again."));
  }
  return td;
}

function actionButton(label, path, refresh, confirmText) {
  const button = el("button", label, "button button-small button-quiet");
  button.type = "button";
  button.dataset.action = label.toLowerCase().replace(" ", "-");
  button.addEventListener("click", async () => {
    if (confirmText && !window.confirm(confirmText)) return;
    button.disabled = true;
    try {
      await api(path, { method: "POST" });
      show($("tasks-error"), "");
    } catch (err) {
      show($("tasks-error"), `${label} failed: ${err.detail || err.message}`);
    } finally {
      button.disabled = false;
      refresh();
    }
  });
  return button;
}

function render(tasks, lead, refresh) {
  const rows = tasks.map((t) => {
    const tr = el("tr");
    tr.dataset.taskId = String(t.id);
    tr.dataset.remaining = String(t.progress.remaining);
    const cells = [cell(t.sequence_name, "cell-name")];
    if (lead) cells.push(cell(t.assignee));
    cells.push(
      cell(scopeText(t)),
      cell(t.progress.text, "task-left"),
      dueCell(t),
      statusCell(t),
      cell(reviewersText(t)),
      actionsCell(t, lead, refresh),
    );
    tr.append(...cells);
    return tr;
  });
  $("tasks-table").tBodies[0].replaceChildren(...rows);
  $("tasks-table").hidden = tasks.length === 0;
  $("tasks-empty").hidden = tasks.length !== 0;
}

function buildPanel(lead) {
  const section = el("section", null, "panel");
  section.id = "tasks-panel";
  section.setAttribute("aria-labelledby", "tasks-title");
  const head = el("div", null, "panel-head");
  const title = el("h2", lead ? "Review tasks" : "My tasks");
  title.id = "tasks-title";
  head.append(title, el("span", "Clusters left to review, due dates, who reviewed what", "muted small"));
  const error = el("p", null, "banner banner-error");
  error.id = "tasks-error";
  error.setAttribute("role", "alert");
  error.hidden = true;
  const table = el("table", null, "data-table");
  table.id = "tasks-table";
  table.hidden = true;
  const headers = ["Sequence", ...(lead ? ["Assignee"] : []), "Scope", "Left to review", "Due", "Status", "Reviewed by", ""];
  const tr = el("tr");
  for (const h of headers) {
    const th = el("th", h);
    th.scope = "col";
    tr.append(th);
  }
  table.append(el("caption", lead ? "Every review task" : "Review tasks assigned to you", "visually-hidden"));
  table.createTHead().append(tr);
  table.createTBody();
  const wrap = el("div", null, "table-wrap");
  wrap.append(table);
  const empty = el("div", null, "empty");
  empty.id = "tasks-empty";
  empty.hidden = true;
  empty.append(el("p", lead ? "No review tasks yet: assign one below." : "No review tasks are assigned to you.", "muted"));
  section.append(head, error, wrap, empty);
  if (lead) section.append(buildAssignForm());
  return section;
}

function field(labelText, input, help) {
  const div = el("div", null, "field");
  const label = el("label", labelText);
  label.htmlFor = input.id;
  div.append(label, input);
  if (help) div.append(el("p", help, "help"));
  return div;
}

function buildAssignForm() {
  const form = el("form", null, "launch-form");
  form.id = "task-form";
  form.noValidate = true;
  const sequence = el("select");
  sequence.id = "task-sequence";
  sequence.required = true;
  const user = el("input");
  user.id = "task-user";
  user.required = true;
  user.autocomplete = "off";
  const due = el("input");
  due.id = "task-due";
  due.type = "date";
  const clusters = el("input");
  clusters.id = "task-clusters";
  clusters.placeholder = "e.g. 12, 15, 18";
  const submit = el("button", "Assign", "button button-primary");
  submit.type = "submit";
  const status = el("p", null, "form-ok");
  status.id = "task-form-status";
  status.setAttribute("role", "status");
  status.hidden = true;
  const grid = el("div", null, "launch-grid");
  grid.append(
    field("Sequence", sequence),
    field("Annotator (user name)", user),
    field("Due date (optional)", due),
    field("Only these cluster ids (optional)", clusters, "Empty: every cluster of the sequence."),
  );
  form.append(el("h3", "Assign a review"), grid, submit, status);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const body = { sequence_id: Number(sequence.value), assignee: user.value.trim() };
    if (due.value) body.due_date = due.value;
    const ids = clusters.value.split(",").map((s) => s.trim()).filter(Boolean).map(Number);
    if (ids.length) body.cluster_ids = ids;
    submit.disabled = true;
    try {
      const task = await api("/api/tasks", { method: "POST", body });
      show($("tasks-error"), "");
      show(status, `Assigned ${task.sequence_name} to ${task.assignee}: ${task.progress.text}.`);
      form.dispatchEvent(new CustomEvent("task-assigned"));
    } catch (err) {
      show(status, "");
      show($("tasks-error"), `Could not assign: ${err.detail || err.message}`);
    } finally {
      submit.disabled = false;
    }
  });
  return form;
}

async function loadSequences() {
  const select = $("task-sequence");
  if (!select) return;
  const page = await api("/api/sequences?limit=500", { redirectOn401: false });
  const current = select.value;
  select.replaceChildren(
    ...page.data.map((s) => {
      const option = el("option", s.name);
      option.value = String(s.id);
      return option;
    }),
  );
  if (current) select.value = current;
}

async function start() {
  let user;
  try {
    user = await api("/api/auth/me", { redirectOn401: false });
  } catch {
    return; // not signed in, or the server is away: dashboard.js reports it
  }
  const rank = ROLE_RANK[user.role] ?? -1;
  if (rank < ROLE_RANK.annotator) return; // viewers have no review tasks
  const lead = rank >= ROLE_RANK.lead;
  const main = $("main");
  const panel = buildPanel(lead);
  const banner = $("page-error");
  if (banner && banner.parentNode === main) banner.after(panel);
  else main.prepend(panel);
  const refresh = async () => {
    try {
      const page = await api("/api/tasks", { redirectOn401: false });
      render(page.data, lead, refresh);
    } catch (err) {
      if (err.status === 401) return;
      show($("tasks-error"), `Could not load the review tasks: ${err.detail || err.message}`);
    }
  };
  if (lead) {
    $("task-form").addEventListener("task-assigned", refresh);
    loadSequences().catch((err) => show($("tasks-error"), `Could not load the sequences: ${err.detail || err.message}`));
  }
  await refresh();
  setInterval(() => {
    if (document.visibilityState === "visible") refresh();
  }, REFRESH_MS);
}

start();
