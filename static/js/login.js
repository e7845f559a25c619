// The login form: POST /api/auth/login, then back to ?next= (same-origin paths only).

import { api, safeNext } from "./api.js";

const form = document.getElementById("login-form");
const username = document.getElementById("username");
const password = document.getElementById("password");
const submit = document.getElementById("login-submit");
const errorBox = document.getElementById("login-error");

const next = safeNext(new URLSearchParams(window.location.search).get("next") ?? "/");

function showError(message) {
  errorBox.textContent = message;
  errorBox.hidden = !message;
}

function setBusy(busy) {
  submit.disabled = busy;
  submit.textContent = busy ? "Signing in…" : "Sign in";
  form.setAttribute("aria-busy", busy ? "true" : "false");
}

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  if (submit.disabled) return;
  showError("");
  if (!username.value.trim() || !password.value) {
    showError("Enter your username and password.");
    (username.value.trim() ? password : username).focus();
    return;
  }
  setBusy(true);
  try {
    await api("/api/auth/login", {
      method: "POST",
      body: { username: username.value.trim(), password: password.value },
      redirectOn401: false,
    });
    window.location.replace(next);
  } catch (err) {
    setBusy(false);
    showError(err.detail || err.message || "Sign-in failed.");
    password.select();
    password.focus();
  }
});

// Already signed in (for example, a second tab)? Go straight on.
api("/api/auth/me", { redirectOn401: false })
  .then(() => window.location.replace(next))
  .catch(() => {});
