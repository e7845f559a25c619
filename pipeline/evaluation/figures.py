"""The report's figures as PNG bytes (matplotlib, Agg canvas; no pyplot global state).

* :func:`counts_png`: the paper's Fig. 4: matched, false positive and missed counts per range
  bin, one line per method;
* :func:`errors_png`: the paper's Fig. 5: median absolute x, y and diameter errors per range bin
  with their 25-75 % band, one line per method;
* :func:`tree_map_png`: each tracker's tree map drawn top-down over the true trees (circles of
  their diameters, exaggerated), with the camera path.
"""

from __future__ import annotations

import io
import math
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

if TYPE_CHECKING:
    from pipeline.evaluation.report import EvaluationReport

__all__ = ["counts_png", "errors_png", "tree_map_png"]

#: Diameters are drawn this many times larger, so that 0.2 m trunks show on a 30 m plot.
DIAMETER_SCALE = 3.0


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _centres(report: EvaluationReport) -> np.ndarray:
    b = report.methods[0].bins.bins
    return np.array([(x.lo_m + x.hi_m) / 2 for x in b])


def counts_png(report: EvaluationReport) -> bytes:
    """Fig. 4: counts per range bin (matched, false positives, missed), one line per method."""
    fig = Figure(figsize=(7.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    centres = _centres(report)
    for ax, field, title in zip(
        axes,
        ("matched", "false_positives", "missed"),
        ("matched", "false positives", "missed (false negatives)"),
        strict=True,
    ):
        for m in report.methods:
            values = [getattr(b, field) for b in m.bins.bins]
            ax.plot(centres, values, marker="o", label=m.name)
        ax.set_ylabel("count")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("range from the camera (m)")
    fig.suptitle(
        f"{report.title}\nCounts per {report.config.bin_m:g} m range bin, {len(report.frames)} frames"
        if report.title
        else f"Counts per {report.config.bin_m:g} m range bin, {len(report.frames)} frames"
    )
    fig.tight_layout()
    return _png(fig)


def errors_png(report: EvaluationReport) -> bytes:
    """Fig. 5: median absolute x, y and diameter errors per bin (band: 25th-75th percentile)."""
    fig = Figure(figsize=(7.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    centres = _centres(report)
    for ax, field, title in zip(
        axes,
        ("x_error_m", "y_error_m", "diameter_error_m"),
        ("x (forward) error", "y (left) error", "diameter error"),
        strict=True,
    ):
        for m in report.methods:
            q = np.array([getattr(b, field) for b in m.bins.bins], dtype=np.float64)
            (line,) = ax.plot(centres, q[:, 0], marker="o", label=m.name)
            ax.fill_between(centres, q[:, 1], q[:, 2], color=line.get_color(), alpha=0.15)
        ax.set_ylabel("abs. error (m)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("range from the camera (m)")
    head = f"{report.title}\n" if report.title else ""
    fig.suptitle(head + "Median absolute errors of matched trees per range bin")
    fig.tight_layout()
    return _png(fig)


def _panel_height(report: EvaluationReport) -> float:
    """Height (inches) of a 6.5-inch wide map panel that fits the plot's aspect ratio."""
    parts = [m.tree_map.xy for m in report.methods if m.tree_map is not None]
    if report.world_truth is not None:
        parts.append(report.world_truth.xy)
    if report.path_xy is not None:
        parts.append(report.path_xy)
    xy = np.concatenate(parts) if parts else np.zeros((0, 2))
    if len(xy) < 2:
        return 6.0
    span = np.ptp(xy, axis=0) + 2.0
    return float(np.clip(1.6 + 5.0 * span[1] / span[0], 3.0, 9.0))


def tree_map_png(report: EvaluationReport) -> bytes:
    """Each tracker's tree map (filled circles) over the true trees (open circles), top-down."""
    trackers = [m for m in report.methods if m.tree_map is not None]
    n = max(1, len(trackers))
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(6.5 * cols, _panel_height(report) * rows + 0.6))
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).reshape(-1)
    truth = report.world_truth
    for ax, m in zip(axes, trackers, strict=False):
        if truth is not None:
            for x, y, d in zip(truth.x_m, truth.y_m, truth.diameter_m, strict=True):
                ax.add_patch(Circle((x, y), d * DIAMETER_SCALE / 2, fill=False, color="0.3"))
            ax.plot([], [], "o", mfc="none", color="0.3", label="true trees")
        tm = m.tree_map
        assert tm is not None
        for x, y, d in zip(tm.x_m, tm.y_m, tm.diameter_m, strict=True):
            ax.add_patch(Circle((x, y), d * DIAMETER_SCALE / 2, color="tab:green", alpha=0.6))
        ax.plot([], [], "o", color="tab:green", alpha=0.6, label=f"tree map ({len(tm)})")
        ev = m.tree_map_eval
        if ev is not None and len(ev.false_ids):
            false = np.isin(tm.ids, ev.false_ids)
            ax.plot(tm.x_m[false], tm.y_m[false], "x", color="tab:red", label="false trees")
        if report.path_xy is not None:
            ax.plot(report.path_xy[:, 0], report.path_xy[:, 1], "-", color="tab:blue", lw=1,
                    label="camera path")  # fmt: skip
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("world x (m)")
        ax.set_ylabel("world y (m)")
        title = m.name
        if ev is not None:
            s = ev.near_path or ev.all_trees
            title += f": {s.found}/{s.truth_trees} found, {s.false} false"
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in axes[len(trackers) :]:
        ax.set_axis_off()
    head = f"{report.title}: " if report.title else ""
    fig.suptitle(head + f"tree maps over the true trees (diameters x{DIAMETER_SCALE:g})")
    fig.tight_layout()
    return _png(fig)
