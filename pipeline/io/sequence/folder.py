"""Sequence folder: the on-disk format of one stereo recording (real or simulated).

Layout
------
::

    <root>/
        calibration.yaml              required
        poses.txt                     required
        pointcloud/NNNNNN.npz         required, one file per line of poses.txt
        ground_truth/trees.csv        optional (simulated data)
        ground_truth/poses_true.txt   optional (simulated data)
        sequence.json                 optional metadata
        left/NNNNNN.png               optional, not read here: the rectified stereo pair of
        right/NNNNNN.png              each frame (simulator with sensor="stereo")
        depth/ map.ply                optional, not read yet

Any other file or folder is ignored by the reader.

``calibration.yaml``
    A YAML mapping (read with ``yaml.safe_load``) with the keys ``fx``, ``fy`` (focal lengths,
    pixels, > 0), ``cx``, ``cy`` (principal point, pixels), ``image_width``, ``image_height``
    (integers, pixels, > 0) and ``baseline`` (stereo baseline, metres, > 0). Extra keys are
    ignored. These are the intrinsics of the (left) camera whose pixels the organized clouds
    follow.

``poses.txt``
    One line per frame, ``t tx ty tz qx qy qz qw``, whitespace separated: ``t`` is the
    timestamp in seconds (strictly increasing), ``tx ty tz`` the camera position in the world
    frame (metres) and ``qx qy qz qw`` the camera-to-world rotation as a Hamilton unit
    quaternion, scalar last. The quaternion is normalised on reading; a zero quaternion is an
    error. Blank lines and lines starting with ``#`` are skipped. Line ``i`` (counting only pose
    lines, from 0) is the pose of ``pointcloud/{i:06d}.npz``. The camera frame is x forward,
    y left, z up; the world frame is z up.

``pointcloud/NNNNNN.npz``
    NumPy ``.npz`` archives named by the 0-based frame index with six digits (``000000.npz``,
    ``000001.npz``, ...); indices must be exactly ``0 .. N-1`` for the ``N`` poses. Arrays:

    - ``points`` (required): float32, either organized ``(image_height, image_width, 3)`` or
      unorganized ``(N, 3)``; camera-frame coordinates in metres (x forward, y left, z up);
      NaN where a pixel has no depth.
    - ``colors`` (optional): uint8 RGB with the same leading shape as ``points`` plus ``3``.
    - ``instance`` (optional, simulator): int32 with the leading shape of ``points``; the
      ground-truth tree id of the trunk or branch seen in that pixel, ``-1`` for none.
    - ``semantic`` (optional, simulator): uint8 with the leading shape of ``points``; the
      surface class (0 sky/none, 1 ground, 2 trunk, 3 branch, 4 foliage, 5 bush, 6 log).

``ground_truth/trees.csv``
    CSV with the header ``tree_id,x,y,dbh_m,height_m,lean_deg,lean_azimuth_deg``: integer
    unique id (the value used in ``instance``), stem base position in the world frame (metres,
    where the trunk axis meets the ground), diameter at breast height (metres, measured
    perpendicular to the axis at 1.3 m above the local ground), height of the top above the base
    (metres), lean from vertical (degrees) and lean azimuth (degrees, counter-clockwise from the
    world +x axis).

``ground_truth/poses_true.txt``
    The true poses in the format of ``poses.txt`` (``poses.txt`` may hold drifted estimates);
    it must have as many lines as ``poses.txt``.

``left/NNNNNN.png``, ``right/NNNNNN.png``
    Optional 8-bit PNG images (colour or grey) of the left and right cameras of a rectified
    pair, named like the frames (``left/000000.png`` belongs to ``pointcloud/000000.npz``);
    the left camera is the one of ``calibration.yaml`` and the right one sits ``baseline``
    metres to its right (along camera -y). The simulator writes them with the ``stereo``
    sensor, whose points are computed from them by semi-global matching. The reader ignores
    them; opened with format ``"stereo"`` (:mod:`pipeline.io.formats.stereo`) the same folder is matched
    again from the images (auto-detection picks the sequence folder).

``sequence.json``
    A JSON object with free-form metadata; the simulator writes ``seed``, ``config`` and
    ``software_version``.

Modules
-------
This module holds the layout (above), :func:`read_sequence_folder` and the public names of the
format, re-exported from where they are implemented: the records (:class:`Calibration`,
:class:`TreeRecord`, :class:`Frame`, :class:`GroundTruth`) in :mod:`pipeline.io.sequence.records`,
the per-file readers and writers, the file-name constants and :class:`SequenceFolder` in
:mod:`pipeline.io.sequence.files`, and the quaternion and pose-row helpers in
:mod:`pipeline.geometry.transforms`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from pipeline.geometry.transforms import (
    matrix_to_quat_xyzw,
    poses_to_rows,
    quat_xyzw_to_matrix,
    rows_to_poses,
)
from pipeline.io.sequence.files import (
    CALIBRATION_FILE,
    METADATA_FILE,
    POINTCLOUD_DIR,
    POSES_FILE,
    POSES_TRUE_FILE,
    TREES_CSV_HEADER,
    TREES_FILE,
    SequenceFolder,
    frame_path,
    read_calibration,
    read_frame,
    read_poses,
    read_trees_csv,
    write_calibration,
    write_frame,
    write_metadata,
    write_poses,
    write_trees_csv,
)
from pipeline.io.sequence.records import (
    Calibration,
    Frame,
    GroundTruth,
    TreeRecord,
)

__all__ = [
    "CALIBRATION_FILE",
    "METADATA_FILE",
    "POINTCLOUD_DIR",
    "POSES_FILE",
    "POSES_TRUE_FILE",
    "TREES_CSV_HEADER",
    "TREES_FILE",
    "Calibration",
    "Frame",
    "GroundTruth",
    "SequenceFolder",
    "TreeRecord",
    "frame_path",
    "matrix_to_quat_xyzw",
    "poses_to_rows",
    "quat_xyzw_to_matrix",
    "read_calibration",
    "read_frame",
    "read_poses",
    "read_sequence_folder",
    "read_trees_csv",
    "rows_to_poses",
    "write_calibration",
    "write_frame",
    "write_metadata",
    "write_poses",
    "write_trees_csv",
]

_FRAME_NAME = re.compile(r"^(\d{6})\.npz$")


def _frame_files(root: Path, n_poses: int) -> tuple[Path, ...]:
    folder = root / POINTCLOUD_DIR
    if not folder.is_dir():
        raise ValueError(f"{folder}: missing point cloud folder")
    indices = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _FRAME_NAME.match(p.name)))
    if len(indices) != n_poses:
        counts = (
            f"{len(indices)} frame files (NNNNNN.npz) but {root / POSES_FILE} has {n_poses} poses"
        )
        present = set(indices)
        missing = next((i for i in range(n_poses) if i not in present), None)
        if missing is not None:
            raise ValueError(f"{frame_path(root, missing)}: missing frame file ({counts})")
        raise ValueError(f"{folder}: {counts}")
    for expected, index in enumerate(indices):
        if index != expected:
            raise ValueError(f"{frame_path(root, expected)}: missing frame file")
    return tuple(frame_path(root, i) for i in range(n_poses))


def read_sequence_folder(path: Path) -> SequenceFolder:
    """Read and validate a sequence folder (see the module docstring).

    Frames are only listed here; ``SequenceFolder.load_frame`` loads and checks their arrays.

    Raises
    ------
    ValueError
        With a message naming the offending file, for a missing folder or calibration,
        bad or missing YAML keys, a non-positive focal length, malformed poses (NaN or inf,
        wrong column count, non-increasing timestamps), a frame/pose count mismatch, a
        missing frame file, or malformed ground truth or metadata.
    """
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"{root}: not a sequence folder (no such directory)")
    calibration = read_calibration(root / CALIBRATION_FILE)
    timestamps, poses = read_poses(root / POSES_FILE)
    frames = _frame_files(root, len(timestamps))

    trees_path, true_path = root / TREES_FILE, root / POSES_TRUE_FILE
    ground_truth = None
    if trees_path.is_file() or true_path.is_file():
        trees = read_trees_csv(trees_path) if trees_path.is_file() else None
        true_times, true_poses = read_poses(true_path) if true_path.is_file() else (None, None)
        if true_times is not None and len(true_times) != len(timestamps):
            raise ValueError(
                f"{true_path}: {len(true_times)} poses but {root / POSES_FILE} has "
                f"{len(timestamps)}"
            )
        ground_truth = GroundTruth(trees, true_times, true_poses)

    metadata = None
    meta_path = root / METADATA_FILE
    if meta_path.is_file():
        try:
            metadata = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{meta_path}: not valid JSON ({exc})") from exc
        if not isinstance(metadata, dict):
            raise ValueError(f"{meta_path}: expected a JSON object")
    return SequenceFolder(root, calibration, timestamps, poses, frames, ground_truth, metadata)
