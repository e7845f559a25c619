// A small fetch wrapper for the Arborist API.
//
// Every request is same-origin and carries the HttpOnly session cookie; the token is never stored by
// the page. A failed request throws an ApiError with the HTTP `status` and the server's readable
// `detail`. A 401 sends the user to /login (with ?next= pointing back here) unless the caller opts out.

export class ApiError extends Error {
  constructor(status, detail, body = null) {
    super(detail);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
    this.body = body;
  }
}

function detailText(body, fallback) {
  if (body && typeof body === "object" && "detail" in body) {
    const { detail } = body;
    if (typeof detail === "string" && detail.trim()) return detail;
    if (detail !== null && detail !== undefined) return JSON.stringify(detail);
  }
  return fallback;
}

/**
 * The same-origin path to return to after login, or "/" when `value` is missing or unsafe.
 * Only paths starting with a single "/" are accepted ("//host" and "/\\host" are not), and never
 * the login page itself.
 */
export function safeNext(value) {
  if (typeof value !== "string" || !value.startsWith("/") || value.startsWith("//")) return "/";
  if (value.startsWith("/\\")) return "/";
  try {
    const url = new URL(value, window.location.origin);
    if (url.origin !== window.location.origin) return "/";
    if (url.pathname === "/login") return "/";
    return url.pathname + url.search + url.hash;
  } catch {
    return "/";
  }
}

/** The login page URL that brings the user back to where they are now. */
export function loginUrl() {
  const here = window.location.pathname + window.location.search + window.location.hash;
  const next = safeNext(here);
  return next === "/" ? "/login" : `/login?next=${encodeURIComponent(next)}`;
}

let redirecting = false;

/**
 * Call the API. `body` (if any) is sent as JSON. Resolves to the parsed JSON body (or null for an
 * empty response); rejects with ApiError.
 */
export async function api(path, { method = "GET", body, redirectOn401 = true, signal } = {}) {
  const init = {
    method,
    credentials: "same-origin",
    cache: "no-store",
    headers: { Accept: "application/json" },
    signal,
  };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }

  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(0, "cannot reach the server; check your connection");
  }

  let data = null;
  const text = await response.text();
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = null;
    }
  }

  if (!response.ok) {
    const detail = detailText(data, `${response.status} ${response.statusText || "error"}`);
    if (response.status === 401 && redirectOn401) {
      if (!redirecting) {
        redirecting = true;
        window.location.assign(loginUrl());
      }
    }
    throw new ApiError(response.status, detail, data);
  }
  return data;
}
