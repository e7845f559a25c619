// Typed job forms: fields generated from a job kind's parameter JSON schema (GET /api/jobs/kinds),
// an "Advanced (JSON)" view kept in sync both ways, and the server's 422 problems shown at fields.
//
// The parameters sent are one plain object (`values`): a field the user leaves empty is left out,
// so the server's default applies (shown as the placeholder / the selected option). The sequence is
// not a generated field but the page's sequence select, so it survives switching kinds and editing
// the JSON. All text goes into the DOM through textContent / attributes, never innerHTML.

const UNITS = [
  ["_minutes", "min"],
  ["_frames", "frames"],
  ["_deg", "°"],
  ["_m", "m"],
  ["_s", "s"],
];

function el(tag, props = {}, children = []) {
  const node = document.createElement(tag);
  const { className, text, attrs } = props;
  if (className) node.className = className;
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (attrs) for (const [k, v] of Object.entries(attrs)) if (v !== null && v !== undefined) node.setAttribute(k, String(v));
  for (const child of children) if (child) node.append(child);
  return node;
}

/** The readable label of a job kind: its description (without the final full stop). */
export function kindLabel(kind) {
  const text = String(kind.description || "").trim().replace(/\.$/, "");
  return text || kind.name;
}

/** "max_range_m" -> { label: "Max range", unit: "m" }; "sequence_id" -> { label: "Sequence id" }. */
export function fieldLabel(name) {
  let base = name;
  let unit = "";
  for (const [suffix, shown] of UNITS) {
    if (base.endsWith(suffix) && base.length > suffix.length) {
      base = base.slice(0, -suffix.length);
      unit = shown;
      break;
    }
  }
  const words = base.split("_").filter(Boolean).join(" ");
  return { label: words.charAt(0).toUpperCase() + words.slice(1), unit };
}

function resolve(schema, root) {
  let node = schema || {};
  for (let i = 0; i < 8 && node.$ref; i += 1) {
    const match = /^#\/\$defs\/(.+)$/.exec(node.$ref);
    const target = match && root.$defs ? root.$defs[match[1]] : null;
    node = target ? { ...target, ...Object.fromEntries(Object.entries(node).filter(([k]) => k !== "$ref")) } : {};
  }
  return node;
}

/** A property schema with `$ref` and `anyOf: [X, null]` unwrapped: { schema, nullable }. */
function unwrap(prop, root) {
  const node = resolve(prop, root);
  if (Array.isArray(node.anyOf)) {
    const options = node.anyOf.map((p) => resolve(p, root));
    const nonNull = options.filter((p) => p.type !== "null");
    if (nonNull.length === 1) {
      const { anyOf, ...outer } = node;
      return { schema: { ...nonNull[0], ...outer }, nullable: nonNull.length < options.length };
    }
  }
  return { schema: node, nullable: false };
}

/** The choices of an enum, or of a pattern that is a plain alternation such as ^(a|b)$. */
function choicesOf(schema) {
  if (Array.isArray(schema.enum)) return schema.enum.map(String);
  const match = /^\^\(([A-Za-z0-9_|-]+)\)\$$/.exec(schema.pattern || "");
  return match ? match[1].split("|") : null;
}

function rangeText(schema) {
  const parts = [];
  if (schema.exclusiveMinimum !== undefined) parts.push(`> ${schema.exclusiveMinimum}`);
  if (schema.minimum !== undefined) parts.push(`≥ ${schema.minimum}`);
  if (schema.exclusiveMaximum !== undefined) parts.push(`< ${schema.exclusiveMaximum}`);
  if (schema.maximum !== undefined) parts.push(`≤ ${schema.maximum}`);
  return parts.length ? `range ${parts.join(", ")}` : "";
}

function defaultText(value) {
  if (value === undefined) return "";
  if (value === null) return "default: none";
  if (Array.isArray(value)) return `default ${value.join(", ")}`;
  if (typeof value === "object") return `default ${JSON.stringify(value)}`;
  if (typeof value === "boolean") return `default ${value ? "on" : "off"}`;
  return `default ${value}`;
}

function getAt(object, path) {
  let node = object;
  for (const key of path) {
    if (node === null || typeof node !== "object" || !(key in node)) return undefined;
    node = node[key];
  }
  return node;
}

function setAt(object, path, value) {
  let node = object;
  for (const key of path.slice(0, -1)) {
    if (node[key] === null || typeof node[key] !== "object" || Array.isArray(node[key])) node[key] = {};
    node = node[key];
  }
  node[path[path.length - 1]] = value;
}

function deleteAt(object, path) {
  const parent = getAt(object, path.slice(0, -1));
  if (parent && typeof parent === "object") delete parent[path[path.length - 1]];
}

/**
 * The problems of a 422 answer as [{ path: ["cluster", "eps_m"], message }].
 *
 * Job kinds answer `invalid parameters for job kind 'k': a.b: msg; c: msg`; request validation
 * answers `errors` with `loc` lists (["body", "params", "x"]). Problems without a location get [].
 */
export function parseProblems(detail, body = null) {
  if (body && Array.isArray(body.errors) && body.errors.length) {
    return body.errors.map((err) => {
      const loc = (err.loc || []).map(String);
      if (loc[0] === "body") loc.shift();
      if (loc[0] === "params") loc.shift();
      return { path: loc, message: String(err.msg || "invalid") };
    });
  }
  const text = String(detail || "");
  const match = /^invalid parameters for job kind '[^']*': ([\s\S]*)$/.exec(text);
  if (!match) return [{ path: [], message: text }];
  return match[1].split(/; (?=[\w.]+: )/).map((part) => {
    const at = /^([\w.]+): ([\s\S]*)$/.exec(part);
    if (!at || at[1] === "params") return { path: [], message: at ? at[2] : part };
    return { path: at[1].split("."), message: at[2] };
  });
}

export class JobForm {
  /**
   * @param {object} nodes `fields` (container of the generated fields), `json` (the advanced
   *   view's textarea), `jsonError` (its error line), `sequence` (the page's sequence select),
   *   `sequenceField` (the select's field wrapper), `sequenceError` (its error line).
   */
  constructor({ fields, json, jsonError, sequence, sequenceField, sequenceError }) {
    Object.assign(this, { fields, json, jsonError, sequence, sequenceField, sequenceError });
    this.kind = null;
    this.root = {};
    this.values = {};
    this.controls = new Map(); // "a.b" -> { path, input, error, read, write, wrap }
    this.jsonValid = true;
    json.addEventListener("input", () => this.fromJson());
    json.addEventListener("blur", () => {
      if (!this.jsonValid) return;
      this.syncSequence(); // JSON without the sequence keeps the one chosen in the select
      this.writeJson();
    });
    sequence.addEventListener("change", () => {
      this.clearError("sequence_id");
      this.syncSequence(true);
      this.writeJson();
    });
  }

  takesSequence() {
    return Boolean(this.root.properties && this.root.properties.sequence_id);
  }

  /** Build the fields of `kind` (null: none). The sequence select keeps its choice. */
  setKind(kind) {
    this.kind = kind;
    this.root = (kind && kind.params_schema) || {};
    this.values = {};
    this.controls.clear();
    this.fields.replaceChildren();
    this.clearErrors();
    const required = new Set(this.root.required || []);
    const takesSequence = this.takesSequence();
    this.sequenceField.hidden = !takesSequence;
    this.sequenceField.dataset.required = String(required.has("sequence_id"));
    for (const [name, prop] of Object.entries(this.root.properties || {})) {
      if (name === "sequence_id") continue;
      this.fields.append(this.build([name], prop, required.has(name)));
    }
    if (!this.fields.children.length) {
      this.fields.append(el("p", { className: "help", text: takesSequence ? "No other parameters." : "This kind takes no parameters." }));
    }
    this.syncSequence();
    this.writeJson();
  }

  /** Put the chosen sequence into `values`; `clear`: none chosen removes it (the select changed). */
  syncSequence(clear = false) {
    if (!this.takesSequence()) return;
    const chosen = this.sequence.value;
    if (chosen) this.values.sequence_id = Number(chosen);
    else if (clear) delete this.values.sequence_id;
  }

  build(path, prop, required) {
    const { schema, nullable } = unwrap(prop, this.root);
    const name = path[path.length - 1];
    if (schema.type === "object" && schema.properties) {
      // A group's help is the property's own description, not its model's docstring.
      return this.buildGroup(path, schema, nullable, (prop && prop.description) || "");
    }
    const id = `jf-${path.join("--")}`;
    const { label, unit } = fieldLabel(name);
    const error = el("p", { className: "field-error", attrs: { id: `${id}-error`, role: "alert" } });
    error.hidden = true;
    const helpParts = [schema.description || "", rangeText(schema), defaultText(schema.default)];
    const choices = choicesOf(schema);
    let input;
    let read;
    let write;
    if (schema.type === "boolean") {
      input = el("input", { attrs: { id, type: "checkbox" } });
      read = () => input.checked;
      write = (v) => {
        input.checked = v === undefined ? Boolean(schema.default) : Boolean(v);
      };
    } else if (choices) {
      input = el("select", { attrs: { id } });
      if (schema.default === undefined || nullable) input.append(new Option(schema.default === undefined ? "— choose —" : "— default —", ""));
      for (const c of choices) input.append(new Option(c, c));
      read = () => (input.value === "" ? undefined : input.value);
      write = (v) => {
        const shown = v === undefined || v === null ? (nullable ? "" : schema.default) : v;
        input.value = shown === undefined ? "" : String(shown);
      };
    } else if (schema.type === "integer" || schema.type === "number") {
      const min = schema.minimum ?? schema.exclusiveMinimum;
      const max = schema.maximum ?? schema.exclusiveMaximum;
      input = el("input", {
        attrs: { id, type: "number", inputmode: schema.type === "integer" ? "numeric" : "decimal", step: schema.type === "integer" ? 1 : "any", min, max },
      });
      read = () => (input.value.trim() === "" ? undefined : Number(input.value));
      write = (v) => {
        input.value = v === undefined || v === null ? "" : String(v);
      };
    } else if (schema.type === "array") {
      const items = resolve(schema.items || (schema.prefixItems || [])[0] || {}, this.root);
      const numeric = items.type === "number" || items.type === "integer";
      input = el("input", { attrs: { id, type: "text", spellcheck: "false" } });
      helpParts.push("comma-separated");
      read = () => {
        const text = input.value.trim();
        if (!text) return undefined;
        return text.split(",").map((s) => s.trim()).filter(Boolean).map((s) => (numeric && s !== "" && Number.isFinite(Number(s)) ? Number(s) : s));
      };
      write = (v) => {
        input.value = Array.isArray(v) ? v.join(", ") : v === undefined || v === null ? "" : String(v);
      };
    } else if (schema.type === "object") {
      input = el("textarea", { attrs: { id, rows: 2, spellcheck: "false" } });
      helpParts.push("a JSON object");
      read = () => {
        const text = input.value.trim();
        if (!text) return undefined;
        try {
          return JSON.parse(text);
        } catch {
          return text; // the server names the problem at this field
        }
      };
      write = (v) => {
        input.value = v === undefined || v === null ? "" : JSON.stringify(v);
      };
    } else {
      input = el("input", { attrs: { id, type: "text", spellcheck: "false", maxlength: schema.maxLength } });
      read = () => (input.value === "" ? undefined : input.value);
      write = (v) => {
        input.value = v === undefined || v === null ? "" : String(v);
      };
    }
    if (input.tagName !== "SELECT" && input.type !== "checkbox" && schema.default !== undefined && schema.default !== null) {
      input.placeholder = Array.isArray(schema.default) ? schema.default.join(", ") : String(schema.default);
    }
    if (required) input.required = true;
    input.dataset.path = path.join(".");
    const help = el("p", { className: "help", text: helpParts.filter(Boolean).join(" · "), attrs: { id: `${id}-help` } });
    input.setAttribute("aria-describedby", `${id}-help ${id}-error`);
    const title = el("label", { attrs: { for: id } }, [
      label,
      unit ? el("span", { className: "unit", text: ` (${unit})` }) : null,
      required ? el("span", { className: "required", text: " *", attrs: { "aria-hidden": "true" } }) : null,
    ]);
    const wrap = el("div", { className: input.type === "checkbox" ? "field field-check" : "field" }, input.type === "checkbox" ? [el("div", { className: "check-line" }, [input, title]), help, error] : [title, input, help, error]);
    wrap.dataset.path = path.join(".");
    const control = { path, input, error, read, write, wrap };
    this.controls.set(path.join("."), control);
    write(undefined);
    input.addEventListener(input.tagName === "SELECT" || input.type === "checkbox" ? "change" : "input", () => {
      const value = read();
      if (value === undefined) deleteAt(this.values, path);
      else setAt(this.values, path, value);
      this.clearError(path.join("."));
      this.writeJson();
    });
    return wrap;
  }

  buildGroup(path, schema, nullable, description) {
    const { label } = fieldLabel(path[path.length - 1]);
    const id = `jf-${path.join("--")}`;
    const legend = el("legend", { text: label });
    const fieldset = el("fieldset", { className: "param-group", attrs: { id } }, [legend]);
    fieldset.dataset.path = path.join(".");
    if (description) fieldset.append(el("p", { className: "help", text: description }));
    const inner = el("div", { className: "param-grid" });
    const required = new Set(schema.required || []);
    for (const [name, prop] of Object.entries(schema.properties)) inner.append(this.build([...path, name], prop, required.has(name)));
    if (nullable) {
      // Off: the group is null (the server's default); on: an object, even when all fields are empty.
      const toggle = el("input", { attrs: { id: `${id}-on`, type: "checkbox" } });
      toggle.dataset.path = path.join(".");
      legend.replaceChildren(el("label", { className: "check-line", attrs: { for: `${id}-on` } }, [toggle, ` ${label}`]));
      const apply = () => {
        inner.hidden = !toggle.checked;
        for (const node of inner.querySelectorAll("input, select, textarea")) node.disabled = !toggle.checked;
      };
      toggle.addEventListener("change", () => {
        if (toggle.checked) setAt(this.values, path, getAt(this.values, path) || {});
        else deleteAt(this.values, path);
        apply();
        this.writeJson();
      });
      this.controls.set(path.join("."), {
        path,
        input: toggle,
        error: null,
        wrap: fieldset,
        group: true,
        read: () => toggle.checked,
        write: (v) => {
          toggle.checked = v !== undefined && v !== null;
          apply();
        },
      });
      apply();
    }
    fieldset.append(inner);
    return fieldset;
  }

  /** Show `values` in the advanced JSON view. */
  writeJson() {
    this.json.value = JSON.stringify(this.values, null, Object.keys(this.values).length > 1 ? 2 : 0);
    this.jsonValid = true;
    this.json.removeAttribute("aria-invalid");
    this.jsonError.hidden = true;
  }

  /** Take the advanced view's JSON: fields (and the sequence select) follow when it is an object. */
  fromJson() {
    const text = this.json.value.trim() || "{}";
    let value;
    try {
      value = JSON.parse(text);
    } catch (err) {
      return this.markJson(`Parameters are not valid JSON: ${err.message}`);
    }
    if (value === null || typeof value !== "object" || Array.isArray(value)) {
      return this.markJson("Parameters must be a JSON object, for example {}.");
    }
    this.jsonValid = true;
    this.json.removeAttribute("aria-invalid");
    this.jsonError.hidden = true;
    this.values = value;
    for (const control of this.controls.values()) control.write(getAt(value, control.path));
    if (this.takesSequence() && "sequence_id" in value) {
      const option = [...this.sequence.options].find((o) => o.value === String(value.sequence_id));
      this.sequence.value = option ? option.value : ""; // an id not listed: the JSON's is sent
    }
    return undefined;
  }

  markJson(message) {
    this.jsonValid = false;
    this.json.setAttribute("aria-invalid", "true");
    this.jsonError.textContent = message;
    this.jsonError.hidden = false;
  }

  /** The parameters to send; throws an Error when the advanced view holds invalid JSON. */
  params() {
    if (!this.jsonValid) throw new Error(this.jsonError.textContent);
    const params = JSON.parse(JSON.stringify(this.values));
    // The select is where the sequence lives; JSON without one keeps the chosen sequence.
    if (this.takesSequence() && this.sequence.value) params.sequence_id = Number(this.sequence.value);
    return params;
  }

  /** The sequence id for the job itself (null when the kind takes none or none is chosen). */
  sequenceId() {
    if (!this.takesSequence()) return null;
    if (this.sequence.value) return Number(this.sequence.value);
    return Number.isInteger(this.values.sequence_id) ? this.values.sequence_id : null;
  }

  /** Show problems at their fields; returns those no field could take. */
  showErrors(problems) {
    this.clearErrors();
    const unmatched = [];
    let first = null;
    for (const problem of problems) {
      const target = this.targetOf(problem.path);
      if (!target) {
        unmatched.push(problem);
        continue;
      }
      target.error.textContent = target.error.textContent ? `${target.error.textContent}; ${problem.message}` : problem.message;
      target.error.hidden = false;
      target.input.setAttribute("aria-invalid", "true");
      first = first || target.input;
    }
    if (first) first.focus();
    return unmatched;
  }

  targetOf(path) {
    if (path.length === 1 && path[0] === "sequence_id" && this.takesSequence()) {
      return { input: this.sequence, error: this.sequenceError };
    }
    for (let n = path.length; n > 0; n -= 1) {
      const control = this.controls.get(path.slice(0, n).join("."));
      if (control && control.error) return control;
    }
    return null;
  }

  clearError(key) {
    const target = key === "sequence_id" ? { input: this.sequence, error: this.sequenceError } : this.controls.get(key);
    if (!target || !target.error) return;
    target.error.textContent = "";
    target.error.hidden = true;
    target.input.removeAttribute("aria-invalid");
  }

  clearErrors() {
    this.clearError("sequence_id");
    for (const key of this.controls.keys()) this.clearError(key);
  }
}
