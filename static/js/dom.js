// Small DOM helpers shared by the dashboard's pages. Server text goes in through textContent only.

export const ROLE_RANK = { viewer: 0, annotator: 1, lead: 2, admin: 3 };

export const $ = (id) => document.getElementById(id);

// An element with optional text (as textContent) and class.
export function el(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (className) node.className = className;
  return node;
}

// Show a message in a node (hidden when there is none).
export function show(node, message) {
  node.textContent = message || "";
  node.hidden = !message;
}

// A finite number with `digits` decimals, else an em dash.
export function num(value, digits = 3) {
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(digits) : "—";
}
