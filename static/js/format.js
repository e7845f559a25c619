// Formatting shared by the pages: dates, durations, sizes, job outcomes and job result links.

const dateTime = new Intl.DateTimeFormat(undefined, { dateStyle: "medium", timeStyle: "short" });

export function parseDate(value) {
  if (!value) return null;
  const text = /(?:[zZ]|[+-]\d\d:?\d\d)$/.test(value) ? value : `${value}Z`;
  const date = new Date(text);
  return Number.isNaN(date.getTime()) ? null : date;
}

export function when(value) {
  const date = parseDate(value);
  return date ? dateTime.format(date) : "—";
}

export function duration(seconds) {
  if (!Number.isFinite(seconds) || seconds < 0) return "";
  if (seconds < 10) return `${seconds.toFixed(1)} s`;
  if (seconds < 120) return `${Math.round(seconds)} s`;
  const minutes = Math.floor(seconds / 60);
  if (minutes < 120) return `${minutes} min ${Math.round(seconds % 60)} s`;
  return `${Math.floor(minutes / 60)} h ${minutes % 60} min`;
}

export function bytes(n) {
  if (!Number.isFinite(n)) return "—";
  if (n >= 1e9) return `${(n / 1e9).toFixed(2)} GB`;
  if (n >= 1e6) return `${(n / 1e6).toFixed(1)} MB`;
  if (n >= 1e3) return `${(n / 1e3).toFixed(0)} kB`;
  return `${n} B`;
}

export const ACTIVE = new Set(["queued", "running"]);

/**
 * A job's outcome: its one-line `summary`, a `warning`, and whether it needs attention (a
 * warning, or a summary starting "0 ", e.g. "0 clusters found: ..."); `label` is the badge text.
 */
export function outcome(job) {
  const result = job.result && typeof job.result === "object" && !Array.isArray(job.result) ? job.result : {};
  const summary = typeof result.summary === "string" ? result.summary.trim() : "";
  let warning = "";
  if (typeof result.warning === "string") warning = result.warning.trim();
  else if (result.warning) warning = "the job reported a warning";
  const attention = job.status === "succeeded" && Boolean(warning || /^0\s/.test(summary));
  return {
    summary,
    warning: warning === summary ? "" : warning,
    attention,
    label: attention ? "warning" : job.status,
  };
}

/** The sequence a job is about (its column, or its parameters'). */
export function jobSequenceId(job) {
  if (job.sequence_id) return job.sequence_id;
  const p = job.params || {};
  return Number.isInteger(p.sequence_id) ? p.sequence_id : null;
}

/** Links to what a job produced: [{ label, href }], from the ids in its result. */
export function resultLinks(job) {
  const r = job.result && typeof job.result === "object" ? job.result : {};
  const seq = Number.isInteger(r.sequence_id) ? r.sequence_id : jobSequenceId(job);
  const links = [];
  if (seq) links.push({ label: `Sequence #${seq}`, href: `/sequences/${seq}` });
  if (Number.isInteger(r.cluster_set_id) && seq) {
    links.push({ label: `Clustering run ${r.cluster_set_id}`, href: `/sequences/${seq}#runs` });
    links.push({ label: "Review in 3-D", href: `/sequences/${seq}/review` });
  }
  if (Number.isInteger(r.label_set_id) && seq) links.push({ label: `Label set ${r.label_set_id}`, href: `/sequences/${seq}#stages` });
  if (Number.isInteger(r.dataset_id)) {
    links.push({ label: `Dataset #${r.dataset_id}`, href: `/datasets#dataset-${r.dataset_id}` });
    links.push({ label: "Download (.tar)", href: `/api/datasets/${r.dataset_id}/download` });
  }
  if (Number.isInteger(r.model_run_id)) links.push({ label: `Model ${r.name || r.model_run_id}`, href: `/models#model-${r.model_run_id}` });
  if (Number.isInteger(r.detection_run_id) && seq) links.push({ label: `Detection run ${r.detection_run_id}`, href: `/sequences/${seq}#detections` });
  if (Number.isInteger(r.track_run_id) && seq) links.push({ label: `Tree map (track run ${r.track_run_id})`, href: `/sequences/${seq}#detections` });
  if (Number.isInteger(r.evaluation_id)) links.push({ label: `Evaluation ${r.evaluation_id}`, href: `/evaluations/${r.evaluation_id}` });
  return links;
}
