// One job launcher for the Sequences and Sequence pages: a panel with the typed form of one job
// kind (job-form.js), the sequence chosen in a field that cannot be lost, and, once queued, a link
// to the new job's page. Leads (and admins) only: the pages do not create it for other roles.

import { api } from "./api.js";
import { el, show } from "./dom.js";
import { JobForm, kindLabel, parseProblems } from "./job-form.js";

let kindsPromise = null;

/** The job kinds (GET /api/jobs/kinds), fetched once per page. */
export function loadKinds() {
  if (!kindsPromise) kindsPromise = api("/api/jobs/kinds").then((page) => new Map((page.data || []).map((k) => [k.name, k])));
  return kindsPromise;
}

export class Launcher {
  /** @param {HTMLElement} host where the panel goes; @param {Function} onLaunched(job) */
  constructor(host, { onLaunched = () => {} } = {}) {
    this.onLaunched = onLaunched;
    this.kind = null;
    this.panel = el("section", null, "panel launcher");
    this.panel.id = "launcher";
    this.panel.hidden = true;
    this.panel.setAttribute("aria-labelledby", "launcher-title");
    const title = el("h2", "Launch job");
    title.id = "launcher-title";
    this.title = title;
    const close = el("button", "Close", "button button-quiet button-small");
    close.type = "button";
    close.addEventListener("click", () => this.close());
    const head = el("div", null, "panel-head");
    head.append(title, close);
    this.help = el("p", "", "help");
    this.help.id = "launcher-help";

    this.sequence = el("select");
    this.sequence.id = "launcher-sequence";
    this.sequence.setAttribute("aria-describedby", "launcher-sequence-error");
    const seqLabel = el("label", "Sequence ");
    seqLabel.htmlFor = this.sequence.id;
    seqLabel.append(el("span", "*", "required"));
    this.sequenceError = el("p", "", "field-error");
    this.sequenceError.id = "launcher-sequence-error";
    this.sequenceError.hidden = true;
    this.sequenceField = el("div", null, "field");
    this.sequenceField.append(seqLabel, this.sequence, this.sequenceError);

    this.fields = el("div", null, "param-grid");
    this.fields.setAttribute("aria-label", "Parameters");
    this.json = el("textarea");
    this.json.id = "launcher-params";
    this.json.rows = 4;
    this.json.spellcheck = false;
    this.jsonError = el("p", "", "field-error");
    this.jsonError.hidden = true;
    const jsonLabel = el("label", "Parameters (JSON, kept in sync with the fields)");
    jsonLabel.htmlFor = this.json.id;
    const advanced = el("details", null, "launch-advanced");
    advanced.append(el("summary", "Advanced (JSON)"), jsonLabel, this.json, this.jsonError);
    this.advanced = advanced;

    this.submit = el("button", "Launch", "button button-primary");
    this.submit.type = "submit";
    this.submit.id = "launcher-submit";
    this.error = el("p", "", "form-error");
    this.error.setAttribute("role", "alert");
    this.error.hidden = true;
    this.ok = el("p", "", "form-ok");
    this.ok.setAttribute("role", "status");
    this.ok.hidden = true;
    const actions = el("div", null, "launch-actions");
    actions.append(this.submit, this.error, this.ok);

    this.formNode = el("form", null, "launch-form");
    this.formNode.noValidate = true;
    this.formNode.append(this.help, this.sequenceField, this.fields, advanced, actions);
    this.formNode.addEventListener("submit", (event) => this.launch(event));
    this.panel.append(head, this.formNode);
    host.prepend(this.panel);

    this.form = new JobForm({
      fields: this.fields, json: this.json, jsonError: this.jsonError, sequence: this.sequence,
      sequenceField: this.sequenceField, sequenceError: this.sequenceError,
    });
  }

  /** The sequences the select offers: [{ id, name }]. */
  setSequences(list) {
    const current = this.sequence.value;
    const options = [new Option("— choose a sequence —", "")];
    for (const s of list) options.push(new Option(`${s.name} (#${s.id})`, String(s.id)));
    this.sequence.replaceChildren(...options);
    if ([...this.sequence.options].some((o) => o.value === current)) this.sequence.value = current;
  }

  /** Show the form of job kind `name` for sequence `sequenceId` (and focus it). */
  async open(name, sequenceId, { params = null } = {}) {
    const kinds = await loadKinds();
    const kind = kinds.get(name);
    if (!kind) throw new Error(`unknown job kind ${name}`);
    this.kind = kind;
    this.title.textContent = kindLabel(kind);
    this.help.textContent = `Job kind ${kind.name}. Fields left empty use the default shown.`;
    show(this.error, "");
    show(this.ok, "");
    if (sequenceId) this.sequence.value = String(sequenceId);
    this.form.setKind(kind);
    if (params) {
      const takesSequence = Boolean(((kind.params_schema || {}).properties || {}).sequence_id);
      const withSequence = takesSequence && sequenceId ? { sequence_id: Number(sequenceId) } : {};
      this.json.value = JSON.stringify({ ...params, ...withSequence });
      this.form.fromJson();
    }
    this.panel.hidden = false;
    this.panel.dataset.kind = kind.name;
    this.panel.scrollIntoView({ block: "start" });
    this.submit.focus({ preventScroll: true });
  }

  close() {
    this.panel.hidden = true;
  }

  async launch(event) {
    event.preventDefault();
    if (!this.kind || this.submit.disabled) return;
    show(this.error, "");
    show(this.ok, "");
    this.form.clearErrors();
    let params;
    try {
      params = this.form.params();
    } catch (err) {
      show(this.error, err.message);
      this.advanced.open = true;
      return;
    }
    const body = { kind: this.kind.name, params, sequence_id: this.form.sequenceId() };
    this.submit.disabled = true;
    this.submit.textContent = "Launching…";
    try {
      const job = await api("/api/jobs", { method: "POST", body });
      this.ok.replaceChildren(`Job #${job.id} (${kindLabel(this.kind)}) queued. `);
      const link = el("a", `Open job #${job.id}`);
      link.href = `/jobs/${job.id}`;
      link.id = "launcher-job-link";
      this.ok.append(link);
      this.ok.hidden = false;
      this.onLaunched(job);
    } catch (err) {
      if (err.status === 401) return;
      if (err.status === 422) {
        const problems = parseProblems(err.detail, err.body);
        const unmatched = this.form.showErrors(problems);
        show(this.error, unmatched.length < problems.length ? `Check the marked fields. ${err.detail}` : err.detail);
      } else {
        show(this.error, err.detail || err.message);
      }
    } finally {
      this.submit.disabled = false;
      this.submit.textContent = "Launch";
    }
  }
}
