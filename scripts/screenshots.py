"""Screenshots of every dashboard page, from a demo-like instance, into ``docs/screenshots/``.

Run it from the repository root (``.venv/bin/python scripts/screenshots.py``); it needs Chromium
(``/usr/bin/chromium``) and playwright, like the browser tests. What it does:

1. a fresh data folder (``--data-dir``, default a temporary one) with the demo's plot, smaller
   (``--sim small``, the default, takes a few minutes on two cores; ``--sim demo`` is ``make demo``'s
   plot): simulated, ingested, fused and clustered exactly as ``arborist demo`` does it;
2. that plot reviewed (proposed clusters accepted), labelled, sparsified and exported, and the same
   recording ingested a second time as ``walk-2``, left at its first stage; users of every role;
3. ``arborist serve`` on a free port; as the lead, a ``map.fuse`` and a ``map.cluster`` job on
   ``walk-2`` through the API (so that the Jobs and Job pages show real jobs and logs);
4. one screenshot per page (1280 x 860, PNG, quantized to 256 colours when that keeps it under
   ``--max-kb``), named after the page.

The last output line is one JSON object: ``{"screenshots": [...], "bytes": {...}}``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
PASSWORD = "screenshots-pass-1"
VIEWPORT = {"width": 1280, "height": 860}


def _env(data_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    env.update(ARBORIST_DATA_DIR=str(data_dir), ARBORIST_WORKER_POLL_S="0.2", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = str(REPO_ROOT)
    return env


def _cli(data_dir: Path, *args: str, stdin: str | None = None) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args], input=stdin, capture_output=True,
        text=True, cwd=REPO_ROOT, env=_env(data_dir), check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout


def prepare(data_dir: Path, sim_name: str, say: Callable[[str], None]) -> None:
    """The demo plot (simulated, ingested, fused, clustered), taken to an export; walk-2; users."""
    os.environ["ARBORIST_DATA_DIR"] = str(data_dir)
    from app.cli.common import open_runtime
    from app.cli.demo import DEMO_SEQUENCE, DEMO_SIM, prepare_plot
    from app.settings import get_settings
    from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig

    small = SimConfig(
        seed=7,
        scene=SceneConfig(layout="rows", plot_size_m=20.0, row_background_trees=4),
        camera=CameraIntrinsics().resized(320, 180),
        frame_stride=8,
    )
    runtime = open_runtime(get_settings())
    try:
        prepare_plot(runtime, say, sim=small if sim_name == "small" else DEMO_SIM)
    finally:
        runtime.close()
    say("review, labels, sparse frames and export of the demo plot")
    _cli(data_dir, "review", DEMO_SEQUENCE, "--accept-proposed")
    _cli(data_dir, "labels", DEMO_SEQUENCE, "--sparsify")
    _cli(data_dir, "export", DEMO_SEQUENCE, "--out", "demo-kitti", "--all-train")
    folder = data_dir / "incoming" / DEMO_SEQUENCE
    _cli(data_dir, "ingest", str(folder), "--name", "walk-2")
    for name, role in (("admin", "admin"), ("lead1", "lead"), ("anna", "annotator"),
                       ("viewer1", "viewer")):  # fmt: skip
        try:
            _cli(data_dir, "user", "add", name, "--role", role, "--password-stdin",
                 stdin=f"{PASSWORD}\n")  # fmt: skip
        except SystemExit:
            _cli(data_dir, "user", "passwd", name, "--password-stdin", stdin=f"{PASSWORD}\n")


def _free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextlib.contextmanager
def serve(data_dir: Path) -> Iterator[str]:
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    log = (data_dir / "screenshots-server.log").open("wb")
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli.main", "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=REPO_ROOT, env=_env(data_dir), stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"{base}/api/health", timeout=2):
                    break
            except OSError:
                if process.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit("arborist serve did not start; see its log") from None
                time.sleep(0.3)
        yield base
    finally:
        process.terminate()
        process.wait(timeout=20)
        log.close()


def _login(page: Any, name: str) -> None:
    page.context.clear_cookies()
    response = page.request.post("/api/auth/login", data={"username": name, "password": PASSWORD})
    if not response.ok:
        raise SystemExit(f"login as {name} failed: {response.text()}")


def _run_job(page: Any, kind: str, params: dict[str, Any], sequence_id: int) -> int:
    response = page.request.post(
        "/api/jobs", data={"kind": kind, "params": params, "sequence_id": sequence_id}
    )
    if response.status != 201:
        raise SystemExit(f"{kind}: {response.text()}")
    job_id = int(response.json()["id"])
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline:
        job = page.request.get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job_id
        time.sleep(1)
    raise SystemExit(f"{kind} job {job_id} did not finish in 15 minutes")


def _save(page: Any, out: Path, name: str, max_kb: int, sizes: dict[str, int]) -> None:
    from PIL import Image

    raw = page.screenshot(full_page=False)
    image = Image.open(io.BytesIO(raw)).convert("RGB")
    buffer = io.BytesIO()
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(
        buffer, format="PNG", optimize=True
    )
    data = min(raw, buffer.getvalue(), key=len)  # 256 colours are plenty for these pages
    path = out / f"{name}.png"
    path.write_bytes(data)
    sizes[path.name] = len(data)
    if len(data) > max_kb * 1024:
        print(f"warning: {path} is {len(data) // 1024} kB (over {max_kb} kB)", file=sys.stderr)


def shoot(base: str, out: Path, max_kb: int) -> dict[str, int]:
    from playwright.sync_api import sync_playwright

    sizes: dict[str, int] = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        context = browser.new_context(base_url=base, viewport=VIEWPORT)
        context.set_default_timeout(60_000)
        page = context.new_page()

        page.goto("/login")
        page.fill("#username", "lead1")
        _save(page, out, "login", max_kb, sizes)

        _login(page, "lead1")
        sequences = {s["name"]: s["id"] for s in page.request.get("/api/sequences").json()["data"]}
        walk = sequences["walk-2"]
        _run_job(page, "map.fuse", {"sequence_id": walk}, walk)
        cluster_job = _run_job(page, "map.cluster", {"sequence_id": walk}, walk)
        demo = sequences["demo-plot"]

        shots = [
            ("dashboard", "/", "#jobs-table tbody tr"),
            ("sequences", "/sequences", "#sequences-table tbody tr"),
            ("sequence", f"/sequences/{walk}", "#map-plot rect.cluster"),
            ("sequence-exported", f"/sequences/{demo}", "#exports-table tbody tr"),
            ("jobs", "/jobs", "#jobs-table tbody tr"),
            ("job", f"/jobs/{cluster_job}", "#job-log"),
            ("datasets", "/datasets", "#datasets-table tbody tr"),
            ("models", "/models", "#models-table"),
            ("evaluations", "/evaluations", "#main"),
        ]
        for name, url, ready in shots:
            page.goto(url)
            page.locator(ready).first.wait_for(state="attached")
            page.wait_for_timeout(800)  # the polls' second answers (progress, stage chips)
            _save(page, out, name, max_kb, sizes)

        page.goto(f"/sequences/{walk}")
        page.locator("#seq-next [data-action=next]").first.wait_for()
        page.locator("#other-kind").select_option("map.cluster")
        page.click("#other-launch")
        page.locator("#launcher").wait_for()
        page.wait_for_timeout(300)
        _save(page, out, "launch-form", max_kb, sizes)

        _login(page, "admin")
        page.goto("/users")
        page.locator("#users-table tbody tr").first.wait_for()
        _save(page, out, "users", max_kb, sizes)
        page.goto("/no-such-page")
        page.locator("#nf-title").wait_for()
        _save(page, out, "not-found", max_kb, sizes)
        page.goto("/docs")
        page.locator(".swagger-ui .info .title").wait_for()
        _save(page, out, "api-docs", max_kb, sizes)

        _login(page, "anna")
        page.goto("/sequences")
        page.locator("#sequences-table tbody tr").first.wait_for()
        page.wait_for_timeout(500)
        _save(page, out, "sequences-annotator", max_kb, sizes)
        browser.close()
    return sizes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "screenshots")
    parser.add_argument("--data-dir", type=Path, default=None, help="default: a temporary folder")
    parser.add_argument("--sim", choices=("small", "demo"), default="small")
    parser.add_argument("--max-kb", type=int, default=300)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="arborist-shots-") as tmp:
        data_dir = (args.data_dir or Path(tmp) / "data").resolve()
        prepare(data_dir, args.sim, lambda text: print(text, flush=True))
        with serve(data_dir) as base:
            sizes = shoot(base, args.out, args.max_kb)
    print(json.dumps({"screenshots": sorted(sizes), "bytes": sizes}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
