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
    from collections.abc import Mapping

    import numpy.typing as npt

    from pipeline.evaluation.range_bins import RangeBinReport
    from pipeline.evaluation.tree_map_eval import TreeMapEvaluation
    from pipeline.evaluation.truth import TruthTrees
    from pipeline.tracking.tree_map import TreeMap

__all__ = ["counts_png", "errors_png", "tree_map_png"]

#: Diameters are drawn this many times larger, so that 0.2 m trunks show on a 30 m plot.
DIAMETER_SCALE = 3.0


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _centres(bins: Mapping[str, RangeBinReport]) -> np.ndarray:
    if not bins:
        raise ValueError("a figure needs at least one method")
    b = next(iter(bins.values())).bins
    return np.array([(x.lo_m + x.hi_m) / 2 for x in b])


def counts_png(bins: Mapping[str, RangeBinReport], *, title: str = "") -> bytes:
    """Fig. 4: counts per range bin (matched, false positives, missed), one line per method.

    ``bins`` maps each method's name to its :class:`~pipeline.evaluation.range_bins.RangeBinReport`
    (same bins for all).
    """
    fig = Figure(figsize=(7.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    centres = _centres(bins)
    for ax, field, title in zip(
        axes,
        ("matched", "false_positives", "missed"),
        ("matched", "false positives", "missed (false negatives)"),
        strict=True,
    ):
        for name, report in bins.items():
            values = [getattr(b, field) for b in report.bins]
            ax.plot(centres, values, marker="o", label=name)
        ax.set_ylabel("count")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("range from the camera (m)")
    first = next(iter(bins.values()))
    head = f"{title}\n" if title else ""
    fig.suptitle(head + f"Counts per {first.config.bin_m:g} m range bin, {first.frames} frames")
    fig.tight_layout()
    return _png(fig)


def errors_png(bins: Mapping[str, RangeBinReport], *, title: str = "") -> bytes:
    """Fig. 5: median absolute x, y and diameter errors per bin (band: 25th-75th percentile)."""
    fig = Figure(figsize=(7.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    centres = _centres(bins)
    for ax, field, title in zip(
        axes,
        ("x_error_m", "y_error_m", "diameter_error_m"),
        ("x (forward) error", "y (left) error", "diameter error"),
        strict=True,
    ):
        for name, report in bins.items():
            q = np.array([getattr(b, field) for b in report.bins], dtype=np.float64)
            (line,) = ax.plot(centres, q[:, 0], marker="o", label=name)
            ax.fill_between(centres, q[:, 1], q[:, 2], color=line.get_color(), alpha=0.15)
        ax.set_ylabel("abs. error (m)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("range from the camera (m)")
    head = f"{title}\n" if title else ""
    fig.suptitle(head + "Median absolute errors of matched trees per range bin")
    fig.tight_layout()
    return _png(fig)


def _panel_height(xy: np.ndarray) -> float:
    """Height (inches) of a 6.5-inch wide map panel that fits the plot's aspect ratio."""
    if len(xy) < 2:
        return 6.0
    span = np.ptp(xy, axis=0) + 2.0
    return float(np.clip(1.6 + 5.0 * span[1] / span[0], 3.0, 9.0))


def tree_map_png(
    maps: Mapping[str, tuple[TreeMap, TreeMapEvaluation | None]],
    *,
    truth: TruthTrees | None = None,
    path_xy: npt.ArrayLike | None = None,
    title: str = "",
) -> bytes:
    """Each tracker's tree map (filled circles) over the true trees (open circles), top-down.

    ``maps`` maps a tracker's name to its tree map and, when scored, its evaluation (whose false
    trees are marked); ``path_xy`` (K, 2) is the camera path (world frame, metres).
    """
    path = None if path_xy is None else np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    parts = [tm.xy for tm, _ in maps.values()]
    parts += [a for a in (None if truth is None else truth.xy, path) if a is not None]
    extent = np.concatenate(parts) if parts else np.zeros((0, 2))
    n = max(1, len(maps))
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(6.5 * cols, _panel_height(extent) * rows + 0.6))
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).reshape(-1)
    for ax, (name, (tm, ev)) in zip(axes, maps.items(), strict=False):
        if truth is not None:
            for x, y, d in zip(truth.x_m, truth.y_m, truth.diameter_m, strict=True):
                ax.add_patch(Circle((x, y), d * DIAMETER_SCALE / 2, fill=False, color="0.3"))
            ax.plot([], [], "o", mfc="none", color="0.3", label="true trees")
        for x, y, d in zip(tm.x_m, tm.y_m, tm.diameter_m, strict=True):
            ax.add_patch(Circle((x, y), d * DIAMETER_SCALE / 2, color="tab:green", alpha=0.6))
        ax.plot([], [], "o", color="tab:green", alpha=0.6, label=f"tree map ({len(tm)})")
        if ev is not None and len(ev.false_ids):
            false = np.isin(tm.ids, ev.false_ids)
            ax.plot(tm.x_m[false], tm.y_m[false], "x", color="tab:red", label="false trees")
        if path is not None:
            ax.plot(path[:, 0], path[:, 1], "-", color="tab:blue", lw=1, label="camera path")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("world x (m)")
        ax.set_ylabel("world y (m)")
        heading = name
        if ev is not None:
            s = ev.near_path or ev.all_trees
            heading += f": {s.found}/{s.truth_trees} found, {s.false} false"
        ax.set_title(heading, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in axes[len(maps) :]:
        ax.set_axis_off()
    head = f"{title}: " if title else ""
    fig.suptitle(head + f"tree maps over the true trees (diameters x{DIAMETER_SCALE:g})")
    fig.tight_layout()
    return _png(fig)
