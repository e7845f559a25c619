// Drawing a sequence's stage status (GET /api/sequences/{id}/status) and its next-step button.

import { el } from "./dom.js";

export const STAGE_LABELS = {
  ingested: "Ingested",
  fused: "Fused",
  clustered: "Clustered",
  reviewed: "Reviewed",
  labelled: "Labelled",
  sparsified: "Sparsified",
  exported: "Exported",
};

/** A list of stage chips: done (✓) or to do, each with its detail as text. */
export function stageList(status) {
  const list = el("ol", null, "stages");
  for (const stage of status.stages) {
    const item = el("li", null, `stage ${stage.done ? "stage-done" : "stage-todo"}`);
    item.dataset.stage = stage.stage;
    item.dataset.done = String(stage.done);
    item.append(
      el("span", stage.done ? "✓" : "○", "stage-mark"),
      el("span", STAGE_LABELS[stage.stage] || stage.stage, "stage-name"),
      el("span", stage.detail, "stage-detail"),
    );
    item.title = `${STAGE_LABELS[stage.stage] || stage.stage}: ${stage.detail}`;
    list.append(item);
  }
  return list;
}

/** The first stage not done (what the sequence is waiting for), or "done". */
export function currentStage(status) {
  const todo = status.stages.find((s) => !s.done);
  return todo ? todo.stage : "done";
}

/**
 * The next step: a button that calls `launch(kind, status)` for a job kind, a Review link, or a
 * plain text for viewers / when nothing is left. `canLaunch`: the user may launch jobs (lead).
 */
export function nextStep(status, { canLaunch, canReview, launch }) {
  const next = status.next;
  const wrap = el("div", null, "next-step");
  wrap.dataset.next = next.kind || "none";
  if (next.kind === "review") {
    if (canReview) {
      const link = el("a", next.label, "button button-small button-primary");
      link.href = `/sequences/${status.sequence_id}/review`;
      link.dataset.action = "next";
      wrap.append(link);
    } else {
      wrap.append(el("span", next.label, "next-label"));
    }
  } else if (next.kind && canLaunch) {
    const button = el("button", next.label, "button button-small button-primary");
    button.type = "button";
    button.dataset.action = "next";
    button.dataset.kind = next.kind;
    button.addEventListener("click", () => launch(next.kind, status));
    wrap.append(button);
  } else {
    wrap.append(el("span", next.label, "next-label"));
  }
  wrap.append(el("span", next.explanation, "sub next-explanation"));
  return wrap;
}

/** Parameters to pre-fill for a next-step kind (the export needs names, not an id). */
export function presetParams(kind, status) {
  if (kind === "dataset.export") return { name: `${status.name}-kitti`, sequences: [status.name] };
  return null;
}
