"""Training-set export: labelled sparse frames as a KITTI-style object-detection dataset."""

from pipeline.export.kitti_export import (
    ExportConfig,
    ExportManifest,
    ExportSequence,
    SequenceSummary,
    export_kitti,
    read_manifest,
)

__all__ = [
    "ExportConfig",
    "ExportManifest",
    "ExportSequence",
    "SequenceSummary",
    "export_kitti",
    "read_manifest",
]
