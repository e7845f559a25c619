"""Benchmark: time until the first points of a 2,000,000-point map show in the review view.

Set-up (not timed): a synthetic 40 m plot map of exactly ``--points`` points (seeded: a sloped,
noisy ground of 55 % of the points and ``--trees`` trees, each a noisy vertical trunk cylinder and an
ellipsoidal crown shell), written as the ``map.ply`` of a tiny simulated sequence folder (four
160 x 90 frames, so that it ingests and the baseline has trunks to detect), then ``arborist ingest``, ``fuse --provided`` and
``cluster`` (the paper's defaults) into a fresh data dir; ``arborist serve`` on a free port with one
annotator; Debian's headless Chromium (software WebGL: SwiftShader) signed in through the API.

Timed on the page's clock (seconds from the navigation start of ``/sequences/{id}/review``, which
goes through the app's authenticated proxy):

* ``first_points_s``: the end of the first frame that draws the map, i.e. the first animation frame
  after WebGL first draws a point primitive of at least 1,000 vertices (viser draws the map as
  ``THREE.Points``; ``first_points_draw_s`` is that draw call, ``points_drawn`` its vertex count).
  Then a screenshot of the page with every DOM overlay hidden (GUI panel, notifications) must show at
  least ``--min-pixels`` pixels in the cluster status colours (``status_pixels``): the points are on
  screen, not just drawn. (Polling screenshots alone is too coarse here: one costs 1-2 s of the same
  2 cores under software WebGL.)
* ``first_cloud_message_s``: when viser's websocket worker hands the first ``PointCloudMessage`` to
  the page (the main thread, seen through a wrapped ``Worker``).
* ``page_loaded_s``: until the page's ``load`` event (wall clock; viser's 0.8 MB self-contained
  client).

* ``detections_shown_s``: with a model's detections layer. The sequence holds a stored detection
  run of the DBSCAN baseline (parameters scaled to the tiny frames: ``eps_m`` 0.3, ``min_samples``
  3, ``min_cluster_points`` 10; ``detections`` is its count), so the view opens with the run loaded;
  as soon as the points show, the benchmark ticks "Show detections" and this is when the view's
  status line says "Showing N detections" (page clock, from the navigation start): what a
  reviewer waits for to see the map and the model's detections.

The first open (``cold``) includes the hub starting the sequence's viser server: reading the map and
labels, the level-of-detail subset (``viewer_lod_points``, default 300,000) and sending it; a second
open (``warm``) reuses that server. Both are measured; ``first_points_s`` is the cold one.

``--demo`` measures the demo's own sequence instead: the plot ``arborist demo`` simulates, ingests,
fuses and clusters (``app.cli.demo.prepare_plot``, several minutes on 2 cores), with the baseline's
detection run (paper defaults but ``min_cluster_points`` 500: the demo's 640 x 360 frames).
``--data-dir DIR`` starts from a copy of a data dir that a ``--keep`` run prepared (its
``data/``), or, with ``--demo``, one that ``make demo`` prepared (``./arborist-data``), skipping the
preparation; the sequence is the one of the same name; the baseline's detection run and the
benchmark's user are added to the copy when missing.

The demo's 14 proposed and 6 candidate clusters cover ~400 status-coloured pixels of the default
view, fewer than the 2,000 of ``--min-pixels``' default: pass ``--min-pixels 300`` with ``--demo``.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.viewer [--points 2000000] [--trees 40] [--demo]
        [--data-dir DIR] [--min-pixels 2000] [--keep]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.cli.demo import DEMO_SEQUENCE
from app.settings import Settings
from benchmarks import (
    REPO_ROOT,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    remove_scratch,
    scratch_dir,
)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update"]  # fmt: skip
USER, PASSWORD = "bench", "bench-password-123"
VIEWPORT: Any = {"width": 1280, "height": 900}
PLOT_M = 40.0
TARGET_S = 10.0
#: Cluster status colours of the review view (labeler/state.py STATUS_COLORS).
STATUS_RGB = np.array([(255, 170, 0), (40, 200, 80), (220, 40, 40), (70, 140, 255)], dtype=np.int16)
HIDE_DOM = "body * { visibility: hidden !important; } canvas { visibility: visible !important; }"
#: Records when viser's websocket worker first hands a point cloud to the page, and when WebGL first
#: draws a point primitive of at least MIN_DRAWN vertices (the map: viser draws THREE.Points).
PAGE_HOOK = """
(() => {
  const MIN_DRAWN = 1000;
  const bench = { cloudMs: null, drawMs: null, drawCount: null, frameMs: null };
  window.__bench = bench;
  const Original = window.Worker;
  window.Worker = class extends Original {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (event) => {
        const data = event.data;
        if (bench.cloudMs !== null || !data || data.type !== "message_batch") return;
        if (data.messages.some((m) => m && m.type === "PointCloudMessage")) {
          bench.cloudMs = performance.now();
        }
      });
    }
  };
  for (const ctx of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!ctx) continue;
    const drawArrays = ctx.prototype.drawArrays;
    ctx.prototype.drawArrays = function (mode, first, count) {
      const result = drawArrays.call(this, mode, first, count);
      if (mode === this.POINTS && count >= MIN_DRAWN && bench.drawMs === null) {
        bench.drawMs = performance.now();
        bench.drawCount = count;
        requestAnimationFrame(() => { bench.frameMs = performance.now(); });
      }
      return result;
    };
  }
})();
"""


def synthetic_map(
    n_points: int, n_trees: int, seed: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
    """A plot of ``n_points`` points: ground (55 %), trunks (30 %) and crowns (15 %), with colours."""
    rng = np.random.default_rng(seed)
    n_ground = int(n_points * 0.55)
    n_trunk = int(n_points * 0.30) // n_trees
    n_crown = (n_points - n_ground - n_trunk * n_trees) // n_trees
    n_ground = n_points - (n_trunk + n_crown) * n_trees
    half = PLOT_M / 2

    xy = rng.uniform(-half, half, size=(n_ground, 2))
    z = 0.02 * xy[:, 0] + 0.01 * xy[:, 1] + rng.normal(0, 0.015, n_ground)
    parts = [np.column_stack([xy, z])]
    colors = [np.tile([110, 90, 60], (n_ground, 1)) + rng.integers(-15, 16, (n_ground, 3))]

    centres: list[npt.NDArray[np.float64]] = []
    while len(centres) < n_trees:  # at least 3 m apart, 2 m inside the plot
        c = rng.uniform(-half + 2, half - 2, size=2)
        if all(np.hypot(*(c - o)) >= 3.0 for o in centres):
            centres.append(c)
    for cx, cy in centres:
        ground_z = 0.02 * cx + 0.01 * cy
        radius, height = rng.uniform(0.1, 0.25), rng.uniform(7.0, 12.0)
        angle = rng.uniform(0, 2 * np.pi, n_trunk)
        r = radius + rng.normal(0, 0.004, n_trunk)
        tz = ground_z + rng.uniform(0, 0.6 * height, n_trunk)
        parts.append(np.column_stack([cx + r * np.cos(angle), cy + r * np.sin(angle), tz]))
        colors.append(np.tile([100, 70, 40], (n_trunk, 1)) + rng.integers(-10, 11, (n_trunk, 3)))
        v = rng.normal(size=(n_crown, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        shell = v * np.array([1.6, 1.6, 0.25 * height]) * rng.uniform(0.85, 1.0, (n_crown, 1))
        parts.append(shell + np.array([cx, cy, ground_z + 0.75 * height]))
        colors.append(np.tile([45, 120, 40], (n_crown, 1)) + rng.integers(-15, 16, (n_crown, 3)))
    points = np.concatenate(parts).astype(np.float32)
    rgb = np.clip(np.concatenate(colors), 0, 255).astype(np.uint8)
    assert len(points) == n_points
    return points, rgb


def write_ply(path: Path, points: npt.NDArray[np.float32], colors: npt.NDArray[np.uint8]) -> None:
    """Binary little-endian PLY with float x y z and uchar red green blue."""
    row = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])  # fmt: skip
    table = np.empty(len(points), dtype=row)
    table["x"], table["y"], table["z"] = points[:, 0], points[:, 1], points[:, 2]
    table["red"], table["green"], table["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with path.open("wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(table.tobytes())


def _env(data_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    env.update(ARBORIST_DATA_DIR=str(data_dir), ARBORIST_EXECUTOR="serial", PYTHONUNBUFFERED="1")
    return env


def cli(data_dir: Path, *args: str, stdin: str | None = None) -> str:
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=REPO_ROOT, env=_env(data_dir), input=stdin, capture_output=True, text=True,
        timeout=1800, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    log(f"arborist {args[0]}: {time.perf_counter() - started:.1f} s  {done.stdout.strip()[-200:]}")
    return done.stdout


def prepare(work: Path, n_points: int, n_trees: int, seed: int) -> tuple[Path, int, str]:
    """Data dir, sequence id and the cluster run's summary line."""
    folder, data_dir = work / "plot", work / "data"
    # Four 160 x 90 frames of a walk whose trunks the scaled baseline finds (as the browser test's).
    cli(data_dir, "simulate", str(folder), "--seed", "4", "--frames", "12", "--stride", "3",
        "--width", "160", "--height", "90", "--no-drift", "--workers", "1")  # fmt: skip
    started = time.perf_counter()
    points, colors = synthetic_map(n_points, n_trees, seed)
    write_ply(folder / "map.ply", points, colors)
    log(f"map: {len(points):,} synthetic points in {time.perf_counter() - started:.1f} s")
    out = cli(data_dir, "ingest", str(folder), "--name", "viewer-bench")
    sequence_id = int(out.split("(id ", 1)[1].split(")", 1)[0])
    cli(data_dir, "fuse", "viewer-bench", "--provided")
    summary = cli(data_dir, "cluster", "viewer-bench").strip().splitlines()[-1]
    detect(data_dir, "viewer-bench", SMALL_BASELINE)
    add_user(data_dir)
    return data_dir, sequence_id, summary


#: Baseline parameters for the tiny 160 x 90 frames of the synthetic map's sequence.
SMALL_BASELINE = {"min_cluster_points": 10, "min_samples": 3, "eps_m": 0.3}
#: ... and for the demo's 640 x 360 frames.
DEMO_BASELINE = {"min_cluster_points": 500}
DETECT = """
import json, sys
from app.db.engine import session_scope
from app.runtime import Runtime
from app.services import detection, sequences
from app.settings import get_settings
runtime = Runtime.open(get_settings())
with session_scope(runtime.engine) as session:
    seq = sequences.get_sequence_by_name(session, name=sys.argv[1])
    count = detection.run_baseline(
        session, data_dir=runtime.settings.data_dir, sequence_id=seq.id or 0,
        params=detection.BaselineParams(**json.loads(sys.argv[2])), actor_id=None)
print(count)
runtime.close()
"""


def detect(data_dir: Path, sequence: str, params: dict[str, Any]) -> int:
    """Store a detection run of the DBSCAN baseline on ``sequence``; its detection count."""
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", DETECT, sequence, json.dumps(params)],
        cwd=REPO_ROOT, env=_env(data_dir), capture_output=True, text=True, timeout=1800,
        check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"baseline detection failed:\n{done.stdout}\n{done.stderr}")
    count = int(done.stdout.split()[-1])
    log(f"baseline detection run: {count} detections in {time.perf_counter() - started:.1f} s")
    return count


def add_user(data_dir: Path) -> None:
    cli(data_dir, "user", "add", USER, "--role", "annotator", "--password-stdin",
        stdin=f"{PASSWORD}\n")  # fmt: skip


def has_user(data_dir: Path) -> bool:
    return f" {USER} " in f" {cli(data_dir, 'user', 'list')} "


PREPARE_DEMO = """
from app.cli.demo import prepare_plot
from app.runtime import Runtime
from app.settings import get_settings
runtime = Runtime.open(get_settings())
prepare_plot(runtime, print)
runtime.close()
"""


def prepare_demo(work: Path) -> tuple[Path, str]:
    """Data dir holding the demo's plot (as ``arborist demo`` prepares it) and its summary."""
    data_dir = work / "data"
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", PREPARE_DEMO], cwd=REPO_ROOT, env=_env(data_dir),
        capture_output=True, text=True, timeout=3600, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"demo preparation failed:\n{done.stdout}\n{done.stderr}")
    summary = done.stdout.strip().splitlines()[-1]
    log(f"demo plot: {time.perf_counter() - started:.1f} s  {summary}")
    detect(data_dir, DEMO_SEQUENCE, DEMO_BASELINE)
    add_user(data_dir)
    return data_dir, summary


def sequence_info(data_dir: Path, name: str) -> tuple[int, int]:
    """The id of sequence ``name`` and the detection count of its latest detection run."""
    script = (
        "import sys\n"
        "from app.db.engine import session_scope\n"
        "from app.runtime import Runtime\n"
        "from app.services import detection, sequences\n"
        "from app.settings import get_settings\n"
        "runtime = Runtime.open(get_settings())\n"
        "with session_scope(runtime.engine) as session:\n"
        "    seq = sequences.get_sequence_by_name(session, name=sys.argv[1])\n"
        "    runs = detection.list_detection_runs(session, sequence_id=seq.id or 0)\n"
        "    print(seq.id, runs[-1].detection_count if runs else -1)\n"
        "runtime.close()\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, name], cwd=REPO_ROOT, env=_env(data_dir),
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    sequence_id, count = done.stdout.split()[-2:]
    return int(sequence_id), int(count)


def _free_port() -> int:
    with contextlib.closing(socket.socket()) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextlib.contextmanager
def serve(data_dir: Path, log_path: Path) -> Any:
    port = _free_port()
    with log_path.open("wb") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "app.cli.main", "serve", "--host", "127.0.0.1",
             "--port", str(port), "--no-worker"],
            cwd=REPO_ROOT, env=_env(data_dir), stdin=subprocess.DEVNULL, stdout=out,
            stderr=subprocess.STDOUT,
        )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180  # a loaded 2-core machine takes a while to import
        while True:
            with (
                contextlib.suppress(OSError),
                urllib.request.urlopen(f"{base}/api/health", timeout=2) as response,
            ):
                if response.status == 200:
                    break
            if process.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"arborist serve did not start:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        yield base
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


def status_pixels(page: Any, tolerance: int) -> int:
    """Canvas pixels within ``tolerance`` (per channel) of a cluster status colour."""
    from PIL import Image

    style = page.add_style_tag(content=HIDE_DOM)
    try:
        shot = page.screenshot()
    finally:
        style.evaluate("node => node.remove()")
    rgb = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).astype(np.int16)
    near = np.zeros(rgb.shape[:2], dtype=bool)
    for colour in STATUS_RGB:
        near |= np.abs(rgb - colour).max(axis=2) <= tolerance
    return int(np.count_nonzero(near))


def open_review(
    page: Any, url: str, min_pixels: int, tolerance: int, timeout_s: float
) -> dict[str, Any]:
    """Open the review view and time it (see the module docstring)."""
    started = time.perf_counter()
    page.goto(url, wait_until="load")
    loaded_s = time.perf_counter() - started
    page.wait_for_function(
        "window.__bench && window.__bench.frameMs !== null", timeout=timeout_s * 1000, polling=50
    )
    bench = page.evaluate("window.__bench")  # page clock: milliseconds since navigation start
    page.get_by_text("Show detections", exact=True).click(timeout=timeout_s * 1000)
    page.get_by_text(re.compile(r"^Showing \d+ detections")).first.wait_for(
        timeout=timeout_s * 1000
    )
    detections_ms = page.evaluate("performance.now()")
    pixels = 0
    deadline = time.perf_counter() + 30
    while pixels < min_pixels:  # the drawn points are on screen (what the user sees)
        pixels = status_pixels(page, tolerance)
        if time.perf_counter() > deadline:
            raise SystemExit(f"points drawn, but only {pixels} status-coloured pixels on screen")

    def to_s(ms: float | None) -> float | None:
        return None if ms is None else round(ms / 1000, 3)

    return {
        "first_points_s": to_s(bench["frameMs"]),
        "detections_shown_s": to_s(detections_ms),
        "first_cloud_message_s": to_s(bench["cloudMs"]),
        "first_points_draw_s": to_s(bench["drawMs"]),
        "points_drawn": bench["drawCount"],
        "page_loaded_s": round(loaded_s, 3),
        "status_pixels": pixels,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--points", type=int, default=2_000_000)
    parser.add_argument("--trees", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--min-pixels", type=int, default=2000)
    parser.add_argument("--tolerance", type=int, default=40)
    parser.add_argument("--timeout-s", type=float, default=300.0)
    parser.add_argument("--keep", action="store_true", help="keep the scratch folder")
    parser.add_argument("--demo", action="store_true", help="the demo's sequence instead")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="start from a copy of this prepared data dir (a --keep run's data/)")  # fmt: skip
    args = parser.parse_args()
    exit_cleanly_on_sigterm()
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} is missing (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    info = machine_info()
    work = scratch_dir("viewer")
    try:
        sequence_name = DEMO_SEQUENCE if args.demo else "viewer-bench"
        if args.data_dir is not None:
            data_dir, summary = work / "data", f"prepared data dir {args.data_dir}"
            shutil.copytree(args.data_dir, data_dir)
        elif args.demo:
            data_dir, summary = prepare_demo(work)
        else:
            data_dir, _, summary = prepare(work, args.points, args.trees, args.seed)
        sequence_id, detections = sequence_info(data_dir, sequence_name)
        if args.data_dir is not None and detections < 0:  # e.g. the data dir of `make demo`
            detect(data_dir, sequence_name, DEMO_BASELINE if args.demo else SMALL_BASELINE)
            sequence_id, detections = sequence_info(data_dir, sequence_name)
        if args.data_dir is not None and not has_user(data_dir):
            add_user(data_dir)
        if detections <= 0:
            raise SystemExit(
                f"sequence {sequence_name!r} has no detection run with detections to show"
            )
        url = f"/sequences/{sequence_id}/review"
        with serve(data_dir, work / "server.log") as base, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            runs: dict[str, dict[str, Any]] = {}
            try:
                for name in ("cold", "warm"):
                    context = browser.new_context(base_url=base, viewport=VIEWPORT)
                    context.add_init_script(PAGE_HOOK)
                    page = context.new_page()
                    response = page.request.post(
                        "/api/auth/login", data={"username": USER, "password": PASSWORD}
                    )
                    assert response.ok, response.text()
                    log(f"{name}: opening {url} ...")
                    runs[name] = open_review(
                        page, url, args.min_pixels, args.tolerance, args.timeout_s
                    )
                    log(f"{name}: {json.dumps(runs[name])}")
                    if name == "cold":
                        page.screenshot(path=str(work / "cold.png"))
                    context.close()
            finally:
                browser.close()
        result: dict[str, Any] = {
            "benchmark": "viewer",
            **info,
            "sequence": sequence_name,
            "cluster_run": summary,
            "detections": detections,
            "lod_points": Settings.model_fields["viewer_lod_points"].default,
            "webgl": "software (SwiftShader, headless Chromium --disable-gpu)",
            "viewport": f"{VIEWPORT['width']}x{VIEWPORT['height']}",
            "cold": runs["cold"],
            "warm": runs["warm"],
            "loadavg_1m_end": round(os.getloadavg()[0], 2),
            "points": None if args.demo else args.points,
            "target_s": TARGET_S,
            "meets_target": bool(
                runs["cold"]["first_points_s"] < TARGET_S
                and runs["cold"]["detections_shown_s"] < TARGET_S
            ),
            "first_points_s": runs["cold"]["first_points_s"],
            "detections_shown_s": runs["cold"]["detections_shown_s"],
        }
        emit(result)
    finally:
        if args.keep:
            log(f"kept {work}")
        else:
            remove_scratch(work)


if __name__ == "__main__":
    main()
