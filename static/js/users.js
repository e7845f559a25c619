// The Users page (admins): add a user, change a role, deactivate / activate, reset a password
// (a new generated password, shown once). Others see a sentence saying who can.

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { when } from "./format.js";
import { atLeast, startPage } from "./nav.js";

const ROLES = ["admin", "lead", "annotator", "viewer"];
const state = { user: null };

function generatePassword() {
  const alphabet = "abcdefghijkmnopqrstuvwxyzABCDEFGHJKLMNPQRSTUVWXYZ23456789";
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  return [...bytes].map((b) => alphabet[b % alphabet.length]).join("");
}

function showPassword(username, password) {
  const node = $("password-shown");
  node.replaceChildren(`Password of ${username} (shown once; hand it over safely): `, el("code", password));
  node.hidden = false;
}

async function update(user, body, control) {
  control.disabled = true;
  try {
    await api(`/api/users/${user.id}`, { method: "PATCH", body });
    show($("user-error"), "");
  } catch (err) {
    show($("user-error"), `Could not change ${user.username}: ${err.detail || err.message}`);
  }
  await load();
}

async function reset(user, button) {
  if (!window.confirm(`Give ${user.username} a new password? Their open sessions end.`)) return;
  button.disabled = true;
  try {
    const answer = await api(`/api/users/${user.id}/reset-password`, { method: "POST" });
    showPassword(user.username, answer.password);
    show($("user-error"), "");
  } catch (err) {
    show($("user-error"), `Could not reset the password of ${user.username}: ${err.detail || err.message}`);
  }
  button.disabled = false;
}

function row(user) {
  const tr = el("tr");
  tr.dataset.userId = user.id;
  tr.dataset.username = user.username;
  const name = el("td");
  name.append(el("strong", user.username));
  if (user.id === state.user.id) name.append(el("span", "you", "sub"));
  const role = el("select");
  role.setAttribute("aria-label", `Role of ${user.username}`);
  role.dataset.action = "role";
  for (const r of ROLES) role.append(new Option(r, r));
  role.value = user.role;
  role.addEventListener("change", () => update(user, { role: role.value }, role));
  const roleCell = el("td");
  roleCell.append(role);
  const active = el("button", user.is_active ? "Deactivate" : "Activate", `button button-small ${user.is_active ? "button-danger" : ""}`);
  active.type = "button";
  active.dataset.action = "active";
  active.addEventListener("click", () => {
    if (user.is_active && !window.confirm(`Deactivate ${user.username}? They are signed out and cannot log in.`)) return;
    update(user, { is_active: !user.is_active }, active);
  });
  const resetButton = el("button", "Reset password", "button button-quiet button-small");
  resetButton.type = "button";
  resetButton.dataset.action = "reset";
  resetButton.addEventListener("click", () => reset(user, resetButton));
  const actions = el("td", null, "cell-actions");
  actions.append(active, resetButton);
  tr.append(name, roleCell, el("td", user.is_active ? "active" : "deactivated"), el("td", when(user.last_login_at)), actions);
  return tr;
}

async function load() {
  try {
    const page = await api("/api/users");
    $("users-table").tBodies[0].replaceChildren(...(page.data || []).map(row));
    show($("page-error"), "");
  } catch (err) {
    if (err.status === 401) return;
    show($("page-error"), `Could not load the users: ${err.detail || err.message}`);
  }
}

async function add(event) {
  event.preventDefault();
  show($("add-error"), "");
  show($("add-ok"), "");
  const username = $("add-name").value.trim();
  if (!username) {
    show($("add-error"), "Give a user name.");
    $("add-name").focus();
    return;
  }
  const typed = $("add-password").value;
  const password = typed || generatePassword();
  try {
    await api("/api/users", { method: "POST", body: { username, role: $("add-role").value, password } });
    show($("add-ok"), `Added ${username}.`);
    if (!typed) showPassword(username, password);
    $("add-form").reset();
    await load();
  } catch (err) {
    if (err.status === 401) return;
    show($("add-error"), err.detail || err.message);
  }
}

async function start() {
  state.user = await startPage("users");
  if (!atLeast(state.user, "admin")) {
    $("not-admin").hidden = false;
    return;
  }
  $("add-panel").hidden = false;
  $("users-panel").hidden = false;
  $("add-form").addEventListener("submit", add);
  await load();
}

start().catch(() => {});
