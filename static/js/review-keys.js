// Keyboard shortcuts for the 3-D review view (injected into viser's page by the app's proxy).
//
// Each key clicks the viser GUI button with that label, so a shortcut does exactly what the button
// does (permission checks included). The listener runs first (window, capture phase) and stops the
// keys it handles, so viser neither moves the camera on A / D nor fires its own command hotkeys for
// the same key a second time. Keys are ignored while typing in an input. "?" shows the list.

(() => {
  "use strict";

  /** [keys shown in the help, button label, test(event)] */
  const BINDINGS = [
    ["A", "Accept", (e) => plain(e, "a")],
    ["D  or  Delete", "Delete", (e) => plain(e, "d") || plain(e, "delete")],
    ["R", "Restore", (e) => plain(e, "r")],
    ["P", "Promote", (e) => plain(e, "p")],
    ["N  or  Space", "Next unreviewed", (e) => plain(e, "n") || plain(e, " ")],
    ["B", "Previous unreviewed", (e) => plain(e, "b")],
    ["Ctrl+Z  or  U", "Undo", (e) => ctrl(e, "z", false) || plain(e, "u")],
    ["Ctrl+Shift+Z  or  Ctrl+Y  or  Y", "Redo", (e) => ctrl(e, "z", true) || ctrl(e, "y", false) || plain(e, "y")],
    ["F", "Fit box", (e) => plain(e, "f")],
    ["G", "Toggle ground", (e) => plain(e, "g")],
    ["X", "Draw box", (e) => plain(e, "x")],
  ];

  function plain(e, key) {
    return !e.ctrlKey && !e.metaKey && !e.altKey && e.key.toLowerCase() === key;
  }

  function ctrl(e, key, shift) {
    return (e.ctrlKey || e.metaKey) && !e.altKey && e.shiftKey === shift && e.key.toLowerCase() === key;
  }

  function typing(target) {
    if (!(target instanceof Element)) return false;
    if (target.isContentEditable) return true;
    const tag = target.tagName;
    if (tag === "TEXTAREA" || tag === "SELECT") return true;
    if (tag !== "INPUT") return false;
    const type = (target.getAttribute("type") || "text").toLowerCase();
    return !["checkbox", "radio", "button", "submit", "range", "color"].includes(type);
  }

  /** The enabled, visible viser GUI button labelled exactly `label`, or null. */
  function findButton(label) {
    for (const button of document.querySelectorAll("button")) {
      if (button.disabled || button.closest("#arborist-review-keys")) continue;
      if (button.textContent.trim() !== label) continue;
      if (button.getClientRects().length === 0) continue; // in a closed folder or hidden
      return button;
    }
    return null;
  }

  // --- the overlay: a hint, the help panel and a short confirmation of each key ------------------

  const STYLE = `
    #arborist-review-keys { position: fixed; left: 12px; bottom: 12px; z-index: 2147483000;
      font: 13px/1.4 system-ui, sans-serif; color: #1d2a1f; }
    #arborist-review-keys .ark-bar { display: flex; gap: 6px; align-items: center; }
    #arborist-review-keys .ark-chip { background: rgba(255,255,255,.92); border: 1px solid #c8d3c9;
      border-radius: 6px; padding: 3px 8px; text-decoration: none; color: inherit; cursor: pointer;
      font: inherit; box-shadow: 0 1px 3px rgba(0,0,0,.15); }
    #arborist-review-keys .ark-chip:focus-visible { outline: 2px solid #2f6b3a; outline-offset: 1px; }
    #arborist-review-keys .ark-toast { margin-top: 6px; background: #1d2a1f; color: #fff;
      border-radius: 6px; padding: 4px 10px; width: max-content; max-width: 60vw; }
    #arborist-review-keys .ark-help { position: fixed; left: 50%; top: 50%;
      transform: translate(-50%, -50%); background: #fff; border-radius: 10px; padding: 16px 20px;
      box-shadow: 0 8px 30px rgba(0,0,0,.3); min-width: 320px; }
    #arborist-review-keys .ark-help h2 { margin: 0 0 8px; font-size: 16px; }
    #arborist-review-keys .ark-help table { border-collapse: collapse; width: 100%; }
    #arborist-review-keys .ark-help td { padding: 3px 8px 3px 0; vertical-align: top; }
    #arborist-review-keys kbd { font: 12px ui-monospace, monospace; background: #eef2ee;
      border: 1px solid #c8d3c9; border-radius: 4px; padding: 0 5px; }
    #arborist-review-keys .ark-note { color: #56645a; margin: 10px 0 0; font-size: 12px; }
  `;

  let root;
  let help;
  let toast;
  let toastTimer = 0;

  function element(tag, props = {}, children = []) {
    const node = document.createElement(tag);
    Object.assign(node, props);
    for (const child of children) node.append(child);
    return node;
  }

  function keysCell(text) {
    const cell = element("td");
    text.split(/\s+or\s+/).forEach((part, i) => {
      if (i > 0) cell.append(" or ");
      cell.append(element("kbd", { textContent: part }));
    });
    return cell;
  }

  function build() {
    document.head.append(element("style", { textContent: STYLE }));
    const rows = BINDINGS.map(([keys, label]) =>
      element("tr", {}, [keysCell(keys), element("td", { textContent: label })]),
    );
    rows.push(element("tr", {}, [keysCell("?"), element("td", { textContent: "This help" })]));
    rows.push(
      element("tr", {}, [keysCell("W A S D Q E"), element("td", { textContent: "Move the camera (viser)" })]),
    );
    help = element("div", { className: "ark-help", hidden: true, id: "review-keys-help" }, [
      element("h2", { id: "review-keys-title", textContent: "Review keys" }),
      element("table", {}, [element("tbody", {}, rows)]),
      element("p", {
        className: "ark-note",
        textContent: "Each key clicks the button of the same name. Keys do nothing while you type in a field. Esc closes.",
      }),
    ]);
    help.setAttribute("role", "dialog");
    help.setAttribute("aria-labelledby", "review-keys-title");
    const helpButton = element("button", {
      type: "button",
      className: "ark-chip",
      textContent: "? Keys",
      title: "Keyboard shortcuts (?)",
    });
    helpButton.addEventListener("click", () => toggleHelp());
    const back = element("a", { className: "ark-chip", href: "/", textContent: "← Dashboard" });
    toast = element("div", { className: "ark-toast", hidden: true });
    toast.setAttribute("role", "status");
    root = element("div", { id: "arborist-review-keys" }, [
      element("div", { className: "ark-bar" }, [back, helpButton]),
      toast,
      help,
    ]);
    document.body.append(root);
  }

  function toggleHelp(show = help.hidden) {
    help.hidden = !show;
  }

  function say(text) {
    toast.textContent = text;
    toast.hidden = false;
    window.clearTimeout(toastTimer);
    toastTimer = window.setTimeout(() => {
      toast.hidden = true;
    }, 1500);
  }

  function onKeyDown(event) {
    if (event.defaultPrevented || event.isComposing || typing(event.target)) return;
    if (event.key === "Escape" && help && !help.hidden) {
      toggleHelp(false);
      event.preventDefault();
      return;
    }
    if (event.key === "?" && !event.ctrlKey && !event.metaKey && !event.altKey) {
      toggleHelp();
      event.preventDefault();
      event.stopImmediatePropagation();
      return;
    }
    const binding = BINDINGS.find(([, , test]) => test(event));
    if (!binding) return;
    // Ours, not viser's: "a" and "d" would otherwise also move the camera.
    event.preventDefault();
    event.stopImmediatePropagation();
    if (event.repeat) return; // holding a key does not delete clusters one after another
    const label = binding[1];
    const button = findButton(label);
    if (!button) {
      say(`No “${label}” button here (read-only, or its panel is closed)`);
      return;
    }
    button.click();
    say(label);
  }

  window.addEventListener("keydown", onKeyDown, { capture: true });
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", build);
  else build();

  window.arboristReviewKeys = { bindings: BINDINGS.map(([keys, label]) => ({ keys, label })), findButton };
})();
