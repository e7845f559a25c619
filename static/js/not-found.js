// The HTML 404 page: the navigation (for whoever is signed in) and the path that was asked for.

import { $ } from "./dom.js";
import { startPage } from "./nav.js";

$("nf-path").textContent = window.location.pathname;
startPage("none", { optional: true }).then((user) => {
  $("nf-login").hidden = Boolean(user);
});
