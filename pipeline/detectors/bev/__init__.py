"""A fast bird's-eye-view trunk detector (CenterPoint-style); see :mod:`.family`."""

from pipeline.detectors.bev.config import BevConfig
from pipeline.detectors.bev.family import FAMILY, BevFamily

__all__ = ["FAMILY", "BevConfig", "BevFamily"]
