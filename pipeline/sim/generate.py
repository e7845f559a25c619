"""Generate a simulated sequence folder, streaming frame by frame to disk.

Two sensors: ``"analytic"`` (ray-cast depth with the noise model of :mod:`pipeline.sim.noise`)
and ``"stereo"`` (textured left and right images matched by OpenCV SGBM, see
:mod:`pipeline.sim.stereo_render`; the pair of frame ``i`` is also written as
``left/{i:06d}.png`` and ``right/{i:06d}.png``).

Randomness: ``SeedSequence(seed)`` children ``0`` (scene), ``1`` (trajectory), ``2`` (drift),
``4`` (stereo texture lattice) and, for frame ``k`` of the camera timeline,
``SeedSequence(seed, spawn_key=(3, k))`` (sensor noise and texture, or image noise), so every
frame is reproducible on its own and the output does not depend on the number of worker threads.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.io.formats.stereo import StereoParams
from pipeline.io.sequence.folder import (
    POINTCLOUD_DIR,
    POSES_FILE,
    POSES_TRUE_FILE,
    TREES_FILE,
    frame_path,
    write_calibration,
    write_frame,
    write_metadata,
    write_poses,
    write_trees_csv,
)
from pipeline.sim.camera import CameraIntrinsics
from pipeline.sim.drift import DriftConfig, drifted_poses
from pipeline.sim.noise import StereoNoiseConfig
from pipeline.sim.scene import Scene, generate_scene
from pipeline.sim.scene_config import SceneConfig
from pipeline.sim.sensor import FrameSimulator, SimFrame
from pipeline.sim.stereo_render import (
    StereoFrameSimulator,
    StereoRenderConfig,
    StereoSimFrame,
    default_stereo_params,
)
from pipeline.sim.trajectory import Trajectory, TrajectoryConfig, max_frames, walk_trajectory
from pipeline.store.atomic import write_atomic

ProgressCallback = Callable[[int, int], None]
SensorKind = Literal["analytic", "stereo"]
SENSORS: tuple[SensorKind, ...] = ("analytic", "stereo")
LEFT_DIR = "left"
RIGHT_DIR = "right"


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated sequence.

    Parameters
    ----------
    seed : int, default=0
        Master seed, >= 0.
    scene : SceneConfig
        Forest plot.
    camera : CameraIntrinsics
        Camera (default ZED 2 HD720, 60 fps).
    trajectory : TrajectoryConfig
        Handheld walk.
    noise : StereoNoiseConfig
        Stereo noise model of the analytic sensor (its ``max_range_m`` also sets the ray casting
        range, ``1.5 * max_range_m``, and the default depth cutoff of the stereo sensor).
    drift : DriftConfig or None
        Drift of the poses written to ``poses.txt``; None writes the true poses there.
    n_frames : int or None, default=None
        Camera frames to simulate from the start of the walk; None walks the whole path.
    frame_stride : int, default=1
        Write every ``frame_stride``-th camera frame (the paper kept every fifth at 60 fps);
        timestamps stay on the camera clock.
    write_colors : bool, default=True
        Store ``colors`` in the frames.
    write_labels : bool, default=True
        Store the ground-truth ``instance`` and ``semantic`` arrays in the frames.
    compress : bool, default=False
        Compress the ``.npz`` frames (smaller, slower).
    sensor : {"analytic", "stereo"}, default="analytic"
        ``"analytic"``: ray-cast depth plus the noise model. ``"stereo"``: render textured left
        and right images, compute depth with OpenCV SGBM (genuine matching artefacts) and write
        the images as ``left/NNNNNN.png`` and ``right/NNNNNN.png``; ``colors`` are then the left
        image.
    stereo : StereoParams or None, default=None
        Matcher of the stereo sensor; None gives :func:`default_stereo_params` of ``camera``
        (disparities down to 0.5 m, depth cut at ``noise.max_range_m``).
    """

    seed: int = 0
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    noise: StereoNoiseConfig = field(default_factory=StereoNoiseConfig)
    drift: DriftConfig | None = field(default_factory=DriftConfig)
    n_frames: int | None = None
    frame_stride: int = 1
    write_colors: bool = True
    write_labels: bool = True
    compress: bool = False
    sensor: SensorKind = "analytic"
    stereo: StereoParams | None = None

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"SimConfig: seed must be an integer >= 0, got {self.seed!r}")
        if self.n_frames is not None and (
            isinstance(self.n_frames, bool)
            or not isinstance(self.n_frames, int)
            or self.n_frames < 1
        ):
            raise ValueError(f"SimConfig: n_frames must be None or >= 1, got {self.n_frames!r}")
        stride = self.frame_stride
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise ValueError(f"SimConfig: frame_stride must be an integer >= 1, got {stride!r}")
        expected = (
            ("scene", SceneConfig),
            ("camera", CameraIntrinsics),
            ("trajectory", TrajectoryConfig),
            ("noise", StereoNoiseConfig),
        )
        for name, cls in expected:
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"SimConfig: {name} must be a {cls.__name__}")
        if self.drift is not None and not isinstance(self.drift, DriftConfig):
            raise ValueError("SimConfig: drift must be a DriftConfig or None")
        if self.sensor not in SENSORS:
            raise ValueError(f"SimConfig: sensor must be one of {SENSORS}, got {self.sensor!r}")
        if self.stereo is not None and not isinstance(self.stereo, StereoParams):
            raise ValueError("SimConfig: stereo must be a StereoParams or None")
        params = self.stereo_params
        if (
            self.sensor == "stereo"
            and params.min_disparity + params.num_disparities >= self.camera.width_px
        ):
            raise ValueError(
                f"SimConfig: stereo disparity range {params.min_disparity} + "
                f"{params.num_disparities} px must be below the image width {self.camera.width_px}"
            )

    @property
    def stereo_params(self) -> StereoParams:
        """The matcher of the stereo sensor (``stereo`` or the default for the camera)."""
        if self.stereo is not None:
            return self.stereo
        return default_stereo_params(self.camera, max_depth_m=self.noise.max_range_m)


@dataclass(frozen=True)
class SimResult:
    """What ``generate_sequence`` wrote.

    Parameters
    ----------
    root : Path
        The sequence folder.
    n_frames : int
        Frames written (``pointcloud/000000.npz`` ...).
    n_trees : int
        Trees in ``ground_truth/trees.csv``.
    calibration_path, poses_path, poses_true_path, trees_path, metadata_path : Path
        The files written.
    pointcloud_dir : Path
        Folder of the frames.
    elapsed_s : float
        Wall-clock time of the generation, seconds.
    """

    root: Path
    n_frames: int
    n_trees: int
    calibration_path: Path
    poses_path: Path
    poses_true_path: Path
    trees_path: Path
    metadata_path: Path
    pointcloud_dir: Path
    elapsed_s: float


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def build_scene(config: SimConfig) -> Scene:
    """The scene of ``config`` (deterministic from ``config.seed``)."""
    return generate_scene(config.scene, _rng(config.seed, 0))


def build_trajectory(config: SimConfig, scene: Scene) -> Trajectory:
    """The true camera trajectory of ``config`` over all camera frames."""
    return walk_trajectory(
        scene,
        config.trajectory,
        config.camera.fps_hz,
        _rng(config.seed, 1),
        n_frames=config.n_frames,
    )


def build_simulator(config: SimConfig, scene: Scene) -> FrameSimulator | StereoFrameSimulator:
    """The frame simulator of ``config.sensor`` for ``scene``."""
    if config.sensor == "analytic":
        return FrameSimulator(scene, config.camera, config.noise)
    texture_seed = int(np.random.SeedSequence(config.seed, spawn_key=(4,)).generate_state(1)[0])
    return StereoFrameSimulator(
        scene,
        config.camera,
        config.stereo_params,
        render_config=StereoRenderConfig(texture_seed=texture_seed),
        cast_range_m=1.5 * config.noise.max_range_m,
    )


def render_camera_frame(
    config: SimConfig,
    simulator: FrameSimulator | StereoFrameSimulator,
    trajectory: Trajectory,
    camera_index: int,
) -> SimFrame | StereoSimFrame:
    """Render camera frame ``camera_index`` with its own reproducible noise stream."""
    return simulator.render(trajectory.poses_c2w[camera_index], _rng(config.seed, 3, camera_index))


def image_path(root: Path, side: str, index: int) -> Path:
    """``<root>/<side>/NNNNNN.png``: the ``"left"`` or ``"right"`` image of frame ``index``."""
    return Path(root) / side / f"{index:06d}.png"


def write_png(path: Path, rgb: npt.NDArray[np.uint8]) -> Path:
    """Write an RGB (or grey) uint8 image as PNG (OpenCV encoder), atomically and durably."""
    image = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    return write_atomic(path, encoded.tobytes())


def _software_version() -> str:
    try:
        return metadata.version("arborist")
    except metadata.PackageNotFoundError:
        return "unknown"


def _prepare_dir(out_dir: Path, overwrite: bool, sensor: SensorKind) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise ValueError(f"{out_dir}: directory is not empty (pass overwrite=True to replace)")
        for child in out_dir.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    (out_dir / POINTCLOUD_DIR).mkdir(parents=True, exist_ok=True)
    if sensor == "stereo":
        (out_dir / LEFT_DIR).mkdir()
        (out_dir / RIGHT_DIR).mkdir()


def _config_record(config: SimConfig) -> dict[str, Any]:
    """``config`` for ``sequence.json`` (the analytic one exactly as before the stereo sensor)."""
    record = dataclasses.asdict(config)
    if config.sensor == "analytic":
        del record["sensor"], record["stereo"]
    else:
        record["stereo"] = dataclasses.asdict(config.stereo_params)
    return record


def generate_sequence(
    out_dir: Path,
    config: SimConfig,
    *,
    on_progress: ProgressCallback | None = None,
    overwrite: bool = False,
    workers: int = 1,
) -> SimResult:
    """Simulate a recording and write it as a sequence folder.

    Frames are rendered and written one at a time (at most ``2 * workers`` in memory).

    Parameters
    ----------
    out_dir : Path
        Target folder; created if missing, must be empty unless ``overwrite``.
    config : SimConfig
        What to simulate.
    on_progress : callable, optional
        Called as ``on_progress(done, total)`` after each frame written (and once with
        ``done = 0`` before the first).
    overwrite : bool, default=False
        Delete the contents of a non-empty ``out_dir`` first.
    workers : int, default=1
        Threads rendering frames in parallel (numpy releases the GIL); does not change the
        output.

    Returns
    -------
    SimResult
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    started = time.perf_counter()
    out_dir = Path(out_dir)
    scene = build_scene(config)
    trajectory = build_trajectory(config, scene)
    camera_indices = list(range(0, len(trajectory), config.frame_stride))
    _prepare_dir(out_dir, overwrite, config.sensor)

    times = trajectory.timestamps_s[camera_indices]
    poses_true = trajectory.poses_c2w[camera_indices]
    poses_est = (
        poses_true
        if config.drift is None
        else drifted_poses(times, poses_true, config.drift, _rng(config.seed, 2))
    )
    calibration_path = write_calibration(out_dir, config.camera.to_calibration())
    poses_path = write_poses(out_dir / POSES_FILE, times, poses_est)
    poses_true_path = write_poses(out_dir / POSES_TRUE_FILE, times, poses_true)
    trees_path = write_trees_csv(out_dir / TREES_FILE, [t.to_record() for t in scene.trees])
    metadata_path = write_metadata(
        out_dir,
        {
            "generator": "pipeline.sim",
            "software_version": _software_version(),
            "seed": config.seed,
            "config": _config_record(config),
            "n_frames": len(camera_indices),
            "n_trees": len(scene.trees),
            "camera_frames_available": max_frames(scene, config.trajectory, config.camera.fps_hz),
        },
    )

    simulator = build_simulator(config, scene)
    total = len(camera_indices)
    if on_progress is not None:
        on_progress(0, total)

    def write(index: int, frame: SimFrame | StereoSimFrame) -> None:
        if isinstance(frame, StereoSimFrame):
            write_png(image_path(out_dir, LEFT_DIR, index), frame.left)
            write_png(image_path(out_dir, RIGHT_DIR, index), frame.right)
        record = frame.to_frame(colors=config.write_colors, labels=config.write_labels)
        write_frame(frame_path(out_dir, index), record, compress=config.compress)
        if on_progress is not None:
            on_progress(index + 1, total)

    if workers == 1:
        for index, cam in enumerate(camera_indices):
            write(index, render_camera_frame(config, simulator, trajectory, cam))
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            pending: deque[Future[SimFrame | StereoSimFrame]] = deque()
            written = 0
            for cam in camera_indices:
                pending.append(pool.submit(render_camera_frame, config, simulator, trajectory, cam))
                if len(pending) >= 2 * workers:
                    write(written, pending.popleft().result())
                    written += 1
            while pending:
                write(written, pending.popleft().result())
                written += 1

    return SimResult(
        root=out_dir,
        n_frames=total,
        n_trees=len(scene.trees),
        calibration_path=calibration_path,
        poses_path=poses_path,
        poses_true_path=poses_true_path,
        trees_path=trees_path,
        metadata_path=metadata_path,
        pointcloud_dir=out_dir / POINTCLOUD_DIR,
        elapsed_s=time.perf_counter() - started,
    )
