// The Sequences page: every sequence with the status of each pipeline stage and its next step as a
// button (leads launch the right job kind through the typed form; annotators get the review link).

import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { Launcher } from "./launcher.js";
import { atLeast, startPage } from "./nav.js";
import { currentStage, nextStep, presetParams, stageList } from "./stages.js";

const state = { user: null, launcher: null, sequences: [] };

function render(statuses) {
  const byId = new Map(state.sequences.map((s) => [s.id, s]));
  const rows = statuses.map((status) => {
    const sequence = byId.get(status.sequence_id) || { frame_count: 0 };
    const tr = el("tr");
    tr.dataset.sequenceId = status.sequence_id;
    tr.dataset.stage = currentStage(status);
    const name = el("a", status.name, "seq-name");
    name.href = `/sequences/${status.sequence_id}`;
    const nameCell = el("td", null, "cell-name");
    nameCell.append(name);
    if (sequence.description) nameCell.append(el("span", sequence.description, "sub"));
    const review = status.review;
    const reviewText = review.cluster_set_id === null
      ? "—"
      : `${review.reviewed} of ${review.reviewed + review.remaining} reviewed`;
    const stagesCell = el("td");
    stagesCell.append(stageList(status));
    const nextCell = el("td");
    nextCell.append(
      nextStep(status, {
        canLaunch: atLeast(state.user, "lead"),
        canReview: atLeast(state.user, "annotator"),
        launch: (kind) => state.launcher.open(kind, status.sequence_id, { params: presetParams(kind, status) }),
      }),
    );
    tr.append(
      nameCell,
      el("td", Number(sequence.frame_count).toLocaleString(), "num"),
      stagesCell,
      el("td", reviewText, "review-counts"),
      nextCell,
    );
    return tr;
  });
  $("sequences-table").tBodies[0].replaceChildren(...rows);
  $("sequences-table").hidden = rows.length === 0;
  $("sequences-empty").hidden = rows.length !== 0;
}

async function load() {
  try {
    const [sequences, statuses] = await Promise.all([api("/api/sequences"), api("/api/sequences/status")]);
    state.sequences = sequences.data || [];
    if (state.launcher) state.launcher.setSequences(state.sequences);
    render(statuses.data || []);
    show($("page-error"), "");
  } catch (err) {
    if (err.status === 401) return;
    show($("page-error"), `Could not load the sequences: ${err.detail || err.message}`);
  }
}

async function start() {
  state.user = await startPage("sequences");
  if (atLeast(state.user, "lead")) state.launcher = new Launcher($("main"), { onLaunched: () => setTimeout(load, 1500) });
  $("refresh").addEventListener("click", load);
  await load();
}

start().catch(() => {});
