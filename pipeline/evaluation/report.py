"""One evaluation report: several detectors and the tracker on the same frames of a sequence.

:func:`build_report` scores every method with the paper's single-frame protocol
(:mod:`pipeline.evaluation.range_bins`: boxes within 15 m, per-frame assignment on the 2-D centre
distance with a 1 m cutoff, counts and absolute errors per 1 m range bin):

* a **detector** with its per-frame detections (camera frame of each frame);
* a **tracker** in the same per-frame protocol with the confirmed tracks alive after each frame,
  in that frame's camera frame (:meth:`pipeline.tracking.FrameTracks.xyd`: every live track is
  inside the camera's field of view), plus the tracking metrics (MOTA, MOTP, IDF1, ID switches,
  :mod:`pipeline.evaluation.tracking_metrics`, tree ids against track ids, same range and cutoff)
  and, with the world's trees, its tree map against them
  (:mod:`pipeline.evaluation.tree_map_eval`).

The evaluated frames are those of ``truth`` (:func:`pipeline.evaluation.truth.frame_truth`); a
method without an entry for one of them found nothing there (stored detection runs list only
frames with detections).

:func:`write_report` writes ``report.json``, CSV tables and the PNG figures
(:mod:`pipeline.evaluation.figures`): the paper's Fig. 4 (matched, false positive and missed counts
per range bin), Fig. 5 (x, y and diameter errors per bin) and each tracker's tree map drawn
top-down over the true trees.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.detectors.base import TreeDetection
from pipeline.evaluation.range_bins import (
    FramePair,
    RangeBinConfig,
    RangeBinReport,
    evaluate_frames,
)
from pipeline.evaluation.tracking_metrics import (
    TrackingMetrics,
    frames_from_tracks,
    tracking_metrics,
)
from pipeline.evaluation.tree_map_eval import TreeMapEvaluation, evaluate_tree_map
from pipeline.evaluation.truth import FrameTruth, TruthTrees
from pipeline.store.atomic import write_atomic
from pipeline.tracking.sequence import TrackingResult
from pipeline.tracking.tree_map import TreeMap

__all__ = ["EvaluationReport", "MethodResult", "build_report", "write_report"]

FloatArray = npt.NDArray[np.float64]
Detections = Sequence[TreeDetection] | npt.ArrayLike


@dataclass(frozen=True, eq=False)
class MethodResult:
    """The figures of one method (a detector or a tracker).

    Attributes
    ----------
    name : str
    kind : {"detector", "tracker"}
    bins : RangeBinReport
        The per-frame protocol's counts and errors per range bin.
    tracking : TrackingMetrics or None
        Trackers only.
    tree_map : TreeMap or None
        Trackers only.
    tree_map_eval : TreeMapEvaluation or None
        Trackers, when the world's trees were given.
    """

    name: str
    kind: str
    bins: RangeBinReport
    tracking: TrackingMetrics | None = None
    tree_map: TreeMap | None = None
    tree_map_eval: TreeMapEvaluation | None = None


@dataclass(frozen=True, eq=False)
class EvaluationReport:
    """What :func:`build_report` found; :meth:`as_dict` is the content of ``report.json``.

    Attributes
    ----------
    frames : tuple of int
        The evaluated frames.
    config : RangeBinConfig
    methods : tuple of MethodResult
        Detectors first, then trackers, in the order given.
    world_truth : TruthTrees or None
    path_xy : ndarray of shape (K, 2) or None
        Camera positions of the walk (world frame), for the figures and the near-path filter.
    near_path_m : float
    title : str
    metadata : dict
        Free-form facts to record (sequence name, detector checkpoints, ...).
    """

    frames: tuple[int, ...]
    config: RangeBinConfig
    methods: tuple[MethodResult, ...]
    world_truth: TruthTrees | None
    path_xy: FloatArray | None
    near_path_m: float
    title: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(name)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready content (NaN written as null)."""
        methods = []
        for m in self.methods:
            entry: dict[str, Any] = {
                "name": m.name,
                "kind": m.kind,
                "totals": m.bins.totals(),
                "bins": [b.as_dict() for b in m.bins.bins],
            }
            if m.tracking is not None:
                entry["tracking_metrics"] = m.tracking.as_dict()
            if m.tree_map is not None:
                entry["tree_map_trees"] = len(m.tree_map)
            if m.tree_map_eval is not None:
                entry["tree_map"] = {"all_trees": m.tree_map_eval.all_trees.as_dict()}
                if m.tree_map_eval.near_path is not None:
                    entry["tree_map"]["near_path"] = m.tree_map_eval.near_path.as_dict()
            methods.append(entry)
        out = {
            "title": self.title,
            "frames": len(self.frames),
            "first_frame": self.frames[0] if self.frames else None,
            "last_frame": self.frames[-1] if self.frames else None,
            "protocol": {
                "bin_m": self.config.bin_m,
                "eval_range_m": self.config.eval_range_m,
                "match_distance_m": self.config.match_distance_m,
                "near_path_m": self.near_path_m,
            },
            "truth_trees": None if self.world_truth is None else len(self.world_truth),
            "metadata": self.metadata,
            "methods": methods,
        }
        return _json_safe(out)


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def _xyd(detections: Detections) -> FloatArray:
    """(K, 3) ``[x_m, y_m, diameter_m]`` of detections or of an (M, >= 4) row array."""
    if isinstance(detections, np.ndarray):
        arr = np.asarray(detections, dtype=np.float64)
        if arr.size == 0:
            return np.zeros((0, 3))
        if arr.ndim != 2 or arr.shape[1] < 4:
            raise ValueError(
                "a detection array has the columns x_m y_m z_bottom_m diameter_m ..., "
                f"got shape {arr.shape}"
            )
        return arr[:, (0, 1, 3)]
    items = list(detections)  # type: ignore[arg-type]
    rows = []
    for d in items:
        if not isinstance(d, TreeDetection):
            raise ValueError("detections must be TreeDetection objects or an (M, >= 4) array")
        rows.append((d.x_m, d.y_m, d.diameter_m))
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def build_report(
    *,
    truth: Mapping[int, FrameTruth],
    detections: Mapping[str, Mapping[int, Detections]] | None = None,
    tracking: Mapping[str, TrackingResult] | None = None,
    world_truth: TruthTrees | npt.ArrayLike | None = None,
    path_xy: npt.ArrayLike | None = None,
    config: RangeBinConfig | None = None,
    near_path_m: float = 7.0,
    title: str | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> EvaluationReport:
    """Score detectors and trackers on the frames of ``truth`` (module docstring).

    Parameters
    ----------
    truth : mapping of int to FrameTruth
        The trees each evaluated frame shows, in its camera frame.
    detections : mapping of str to (mapping of int to detections), optional
        Detector name -> frame -> its detections (``TreeDetection`` objects or rows
        ``x_m y_m z_bottom_m diameter_m ...``), camera frame.
    tracking : mapping of str to TrackingResult, optional
        Tracker name (e.g. ``"tracker (baseline)"``) -> its result on the same sequence.
    world_truth : TruthTrees or array-like of shape (T, 3), optional
        The world's trees, for the tree maps (:func:`pipeline.evaluation.truth.world_trees`, or
        rows ``[x_m, y_m, diameter_m]`` in the world frame, e.g. from reviewed labels; their ids
        are then ``0 .. T-1``).
    path_xy : array-like of shape (K, 2), optional
        Camera positions (world x, y) for the near-path figures.
    config : RangeBinConfig, optional
        The protocol (default: the paper's); its ``match_distance_m`` and ``eval_range_m`` also
        define the tracking metrics' matches and range.
    near_path_m : float, default=7.0
    title : str, optional
        Heading of the figures and ``report.json``'s ``title``.
    metadata : mapping, optional
        Recorded in ``report.json``.

    Raises
    ------
    ValueError
        Without any method, with no frame of truth, with a name used twice, or malformed
        detections.
    """
    cfg = config or RangeBinConfig()
    detections = detections or {}
    tracking = tracking or {}
    if not detections and not tracking:
        raise ValueError("a report needs at least one detector or tracker")
    if not truth:
        raise ValueError("a report needs at least one frame of truth")
    names = [*detections, *tracking]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique, got {names}")
    frames = tuple(sorted(int(f) for f in truth))
    path = None if path_xy is None else np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if world_truth is not None and not isinstance(world_truth, TruthTrees):
        world_truth = _truth_rows(world_truth)
    methods: list[MethodResult] = []
    for name, per_frame in detections.items():
        pairs = [FramePair.of(_xyd(per_frame.get(f, ())), truth[f].trees) for f in frames]
        methods.append(MethodResult(name, "detector", evaluate_frames(pairs, cfg)))
    for name, result in tracking.items():
        by_frame = result.by_frame()
        empty = np.zeros((0, 3))
        pairs = [
            FramePair.of(by_frame[f].xyd() if f in by_frame else empty, truth[f].trees)
            for f in frames
        ]
        tracks = {f: (t.track_ids[t.confirmed], t.xyd()[:, :2]) for f, t in by_frame.items()}
        truth_ids = {f: (truth[f].ids, truth[f].trees[:, :2]) for f in frames}
        mot = tracking_metrics(
            frames_from_tracks(tracks, truth_ids, eval_range_m=cfg.eval_range_m),
            match_distance_m=cfg.match_distance_m,
        )
        map_eval = None
        if world_truth is not None:
            map_eval = evaluate_tree_map(
                result.tree_map, world_truth, path_xy=path, near_path_m=near_path_m,
                match_distance_m=cfg.match_distance_m,
            )  # fmt: skip
        bins = evaluate_frames(pairs, cfg)
        methods.append(MethodResult(name, "tracker", bins, mot, result.tree_map, map_eval))
    return EvaluationReport(
        frames=frames,
        config=cfg,
        methods=tuple(methods),
        world_truth=world_truth,
        path_xy=path,
        near_path_m=float(near_path_m),
        title=title or "",
        metadata=dict(metadata or {}),
    )


def _truth_rows(values: npt.ArrayLike) -> TruthTrees:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        arr = np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
        raise ValueError(
            f"world_truth rows must be finite (T, 3) x_m y_m diameter_m, got {arr.shape}"
        )
    return TruthTrees(
        ids=np.arange(len(arr), dtype=np.int64), x_m=arr[:, 0].copy(), y_m=arr[:, 1].copy(),
        diameter_m=arr[:, 2].copy(), height_m=np.full(len(arr), np.nan),
    )  # fmt: skip


def _csv(rows: list[dict[str, Any]], fields: Sequence[str] | None = None) -> bytes:
    buffer = io.StringIO()
    names = list(rows[0]) if rows else list(fields or ())
    if names:
        writer = csv.DictWriter(buffer, fieldnames=names, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in _json_safe(row).items()})
    return buffer.getvalue().encode()


def write_report(out_dir: Path | str, report: EvaluationReport) -> dict[str, Path]:
    """Write the report's files into ``out_dir`` (created if missing); returns them by name.

    Files: ``report.json``; ``range_bins.csv`` (one row per method and range bin),
    ``totals.csv`` (one row per method), ``tracking_metrics.csv`` and ``tree_map_scores.csv``
    (one row per tracker; the latter per selection ``all_trees`` / ``near_path``),
    ``tree_map_pairs.csv`` (one row per mapped tree paired with a true one); the figures
    ``counts_per_range.png`` (Fig. 4), ``errors_per_range.png`` (Fig. 5) and
    ``tree_map.png`` (trackers' maps over the truth, when there is a tracker).
    """
    from pipeline.evaluation import figures  # matplotlib only when files are written

    root = Path(out_dir)
    out: dict[str, Path] = {}
    text = json.dumps(report.as_dict(), indent=2, allow_nan=False) + "\n"
    out["report.json"] = write_atomic(root / "report.json", text.encode())
    bins = [{"method": m.name, **b.as_dict()} for m in report.methods for b in m.bins.bins]
    out["range_bins.csv"] = write_atomic(root / "range_bins.csv", _csv(bins))
    totals = [{"method": m.name, "kind": m.kind, **m.bins.totals()} for m in report.methods]
    out["totals.csv"] = write_atomic(root / "totals.csv", _csv(totals))
    trackers = [m for m in report.methods if m.kind == "tracker"]
    if trackers:
        rows = [{"method": m.name, **m.tracking.as_dict()} for m in trackers if m.tracking]
        out["tracking_metrics.csv"] = write_atomic(root / "tracking_metrics.csv", _csv(rows))
        scores, pairs = [], []
        for m in trackers:
            ev = m.tree_map_eval
            if ev is None:
                continue
            scores.append({"method": m.name, "selection": "all_trees", **ev.all_trees.as_dict()})
            if ev.near_path is not None:
                scores.append(
                    {"method": m.name, "selection": "near_path", **ev.near_path.as_dict()}
                )
            for t, k, p, d in zip(ev.truth_ids, ev.map_ids, ev.position_error_m,
                                  ev.diameter_error_m, strict=True):  # fmt: skip
                pairs.append({"method": m.name, "tree_id": int(t), "map_id": int(k),
                              "position_error_m": float(p), "diameter_error_m": float(d)})  # fmt: skip
        if scores:
            out["tree_map_scores.csv"] = write_atomic(root / "tree_map_scores.csv", _csv(scores))
            header = ("method", "tree_id", "map_id", "position_error_m", "diameter_error_m")
            out["tree_map_pairs.csv"] = write_atomic(
                root / "tree_map_pairs.csv", _csv(pairs, header)
            )
        maps = {m.name: (m.tree_map, m.tree_map_eval) for m in trackers if m.tree_map}
        png = figures.tree_map_png(
            maps, truth=report.world_truth, path_xy=report.path_xy, title=report.title
        )
        out["tree_map.png"] = write_atomic(root / "tree_map.png", png)
    per_method = {m.name: m.bins for m in report.methods}
    out["counts_per_range.png"] = write_atomic(
        root / "counts_per_range.png", figures.counts_png(per_method, title=report.title)
    )
    out["errors_per_range.png"] = write_atomic(
        root / "errors_per_range.png", figures.errors_png(per_method, title=report.title)
    )
    return out
