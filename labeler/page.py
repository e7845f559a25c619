"""What the app's proxy adds to viser's page of the review view (plain strings: importing this module
is cheap, it never loads viser).

* An overlay "Loading the review view…" over the canvas from the first paint until the client's
  panel says the map is drawn (``#arborist-ready``, added by :class:`labeler.chrome.LoadingState`),
  or a note when it has not been drawn in time (``#arborist-slow``).
* viser's developer panel (websocket URL field, Dev Settings, Scene tree) and the icon that opens it
  are hidden the moment viser puts them into the page (a mutation observer runs before the next
  paint), so they are never shown. The hidden elements carry ``data-arborist-hidden``.
"""

from __future__ import annotations

READY_ID = "arborist-ready"
SLOW_ID = "arborist-slow"

_STYLE = f"""<style id="arborist-review-chrome">
body:not(:has(#{READY_ID}))::after {{
  content: "Loading the review view…";
  position: fixed; left: 0; right: 0; top: 45%; z-index: 1000; pointer-events: none;
  text-align: center; font: 600 1.25rem system-ui, sans-serif; color: #2b3a2e;
}}
body:has(#{SLOW_ID})::after {{ content: "The map has not finished drawing: see the panel"; }}
</style>"""

_SCRIPT = """<script id="arborist-hide-dev-panel">
(() => {
  "use strict";
  const hide = (node, what) => {
    if (node && !node.dataset.arboristHidden) {
      node.dataset.arboristHidden = what;
      node.style.setProperty("display", "none", "important");
    }
  };
  const sweep = () => {
    for (const label of document.querySelectorAll("label")) {
      if (label.textContent.trim() !== "Dev Settings") continue;
      let box = label.closest(".mantine-Stack-root");
      if (!box) {
        box = label;
        while (box.parentElement && !box.textContent.includes("Scene tree")) box = box.parentElement;
      }
      hide(box, "dev-panel");
    }
    for (const icon of document.querySelectorAll("svg.tabler-icon-adjustments")) {
      hide(icon.closest("button"), "dev-panel-toggle");
    }
  };
  new MutationObserver(sweep).observe(document.documentElement, { childList: true, subtree: true });
})();
</script>"""

REVIEW_PAGE_HEAD = _STYLE + _SCRIPT
"""Inserted into the ``<head>`` of viser's page by ``app.api.routes.review_proxy``."""
