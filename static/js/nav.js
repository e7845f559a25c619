// The one navigation bar of every page, role-aware, and the signed-in user's box.
//
// Each page's header holds an empty <nav id="app-nav">; startPage() asks who is signed in
// (api() sends anonymous visitors to the login page), draws the links (Users for admins only),
// marks the current page, and adds the user box with a Log out button when the page has none.

import { api } from "./api.js";
import { $, ROLE_RANK, el } from "./dom.js";

export const NAV_LINKS = [
  { href: "/", label: "Dashboard", key: "dashboard" },
  { href: "/sequences", label: "Sequences", key: "sequences" },
  { href: "/jobs", label: "Jobs", key: "jobs" },
  { href: "/datasets", label: "Datasets", key: "datasets" },
  { href: "/models", label: "Models", key: "models" },
  { href: "/evaluations", label: "Evaluations", key: "evaluations" },
  { href: "/users", label: "Users", key: "users", role: "admin" },
];

/** True when `user` has at least `role`. */
export function atLeast(user, role) {
  return Boolean(user) && (ROLE_RANK[user.role] ?? -1) >= (ROLE_RANK[role] ?? 99);
}

/** Draw the links into #app-nav; `current` is the key of this page; `user` may be null. */
export function renderNav(current, user) {
  const nav = $("app-nav");
  if (!nav) return;
  const links = NAV_LINKS.filter((l) => !l.role || atLeast(user, l.role)).map((l) => {
    const a = el("a", l.label);
    a.href = l.href;
    a.dataset.nav = l.key;
    if (l.key === current) a.setAttribute("aria-current", "page");
    return a;
  });
  nav.replaceChildren(...links);
}

async function logout(button) {
  button.disabled = true;
  button.textContent = "Logging out…";
  try {
    await api("/api/auth/logout", { method: "POST", redirectOn401: false });
  } catch {
    // signed out already, or the server is away: the login page is right either way
  }
  window.location.replace("/login");
}

function renderUserBox(user) {
  if ($("user-box")) return; // the dashboard draws its own
  const header = document.querySelector(".app-header-inner");
  if (!header) return;
  const role = el("span", user.role, "role-badge");
  role.dataset.role = user.role;
  const button = el("button", "Log out", "button button-quiet");
  button.type = "button";
  button.addEventListener("click", () => logout(button));
  const box = el("div", null, "user-box");
  box.id = "page-user";
  box.append(el("span", "Signed in as", "user-label"), el("strong", user.username), role, button);
  header.append(box);
}

/**
 * Start a page: who is signed in, the navigation and the user box. Resolves to the user, or to
 * null when nobody is signed in and `optional` (the 404 page); otherwise api() goes to /login.
 */
export async function startPage(current, { optional = false } = {}) {
  let user = null;
  try {
    user = await api("/api/auth/me", { redirectOn401: !optional });
  } catch (err) {
    if (!optional && err.status !== 401) {
      const banner = $("page-error");
      if (banner) {
        banner.textContent = `Could not reach Arborist: ${err.detail || err.message}`;
        banner.hidden = false;
      }
    }
    renderNav(current, null);
    if (optional) return null;
    throw err;
  }
  document.body.dataset.role = user.role;
  renderNav(current, user);
  renderUserBox(user);
  return user;
}
