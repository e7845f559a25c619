"""``arborist simulate``: write a simulated forest walk as a sequence folder."""

from __future__ import annotations

import os
from dataclasses import replace
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from app.cli.common import fail


class Layout(StrEnum):
    random = "random"
    rows = "rows"


class Sensor(StrEnum):
    analytic = "analytic"
    stereo = "stereo"


def simulate(
    out_dir: Annotated[Path, typer.Argument(help="Folder to create (must be empty or absent).")],
    seed: Annotated[int, typer.Option(min=0, help="Random seed: same seed, same output.")] = 0,
    trees: Annotated[int, typer.Option(min=1, help="Trees in a random layout.")] = 40,
    frames: Annotated[
        int | None, typer.Option(min=1, help="Camera frames to simulate (default: whole walk).")
    ] = None,
    layout: Annotated[Layout, typer.Option(help="random, or rows along the path.")] = Layout.random,
    plot_size_m: Annotated[float, typer.Option(help="Side of the square plot, metres.")] = 40.0,
    stride: Annotated[int, typer.Option(min=1, help="Keep every N-th camera frame.")] = 1,
    width: Annotated[
        int, typer.Option(min=16, help="Image width, pixels (ZED 2 HD720: 1280).")
    ] = 1280,
    height: Annotated[int, typer.Option(min=16, help="Image height, pixels (720).")] = 720,
    sensor: Annotated[
        Sensor,
        typer.Option(
            help="analytic: ray-cast depth with a noise model; stereo: textured left/right "
            "images (also written) matched by OpenCV SGBM."
        ),
    ] = Sensor.analytic,
    drift: Annotated[
        bool, typer.Option("--drift/--no-drift", help="Write drifted pose estimates in poses.txt.")
    ] = True,
    workers: Annotated[int, typer.Option(min=0, help="Render processes; 0 = all cores.")] = 0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing non-empty folder.")
    ] = False,
) -> None:
    """Simulate a handheld ZED 2 walk through a procedural forest plot, with ground truth."""
    from tqdm import tqdm

    from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence

    if not overwrite and out_dir.is_dir() and any(out_dir.iterdir()):
        fail(f"{out_dir} is not empty: pass --overwrite to replace it")
    try:
        camera = CameraIntrinsics()
        if (width, height) != (camera.width_px, camera.height_px):
            camera = camera.resized(width, height)
        config = SimConfig(
            seed=seed,
            scene=SceneConfig(layout=layout.value, n_trees=trees, plot_size_m=plot_size_m),
            camera=camera,
            n_frames=frames,
            frame_stride=stride,
            sensor=sensor.value,
        )
        if not drift:
            config = replace(config, drift=None)
    except ValueError as exc:
        fail(exc, code=2)
    bar = tqdm(total=0, unit="frame", desc="simulate", disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        result = generate_sequence(
            out_dir,
            config,
            on_progress=progress,
            overwrite=overwrite,
            workers=workers or os.cpu_count() or 1,
        )
    except ValueError as exc:
        fail(str(exc))
    finally:
        bar.close()
    typer.echo(
        f"wrote {result.n_frames} frames and {result.n_trees} trees to {result.root} "
        f"in {result.elapsed_s:.1f} s"
    )
