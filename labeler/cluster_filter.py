"""The review panel's cluster list filter: by status, size (points) and trunk diameter. Pure.

The "Cluster" dropdown lists the clusters that pass the filter (the selected one always, so that the
dropdown never shows a value it does not offer).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from app.models import ClusterStatus
from labeler.state import ClusterInfo

ALL_STATUSES = "all"
STATUS_CHOICES = (ALL_STATUSES, *(s.value for s in ClusterStatus))
"""The "Show" dropdown: every status, or one."""


@dataclass(frozen=True)
class ClusterFilter:
    """Which clusters the list shows.

    Parameters
    ----------
    status : str
        ``"all"`` or one :class:`~app.models.ClusterStatus` value.
    min_points : int
        Smallest point count shown (0: no limit).
    min_diameter_cm, max_diameter_cm : float
        Trunk diameter range in centimetres (0: no limit). A cluster without a measured diameter
        passes only when neither limit is set.
    """

    status: str = ALL_STATUSES
    min_points: int = 0
    min_diameter_cm: float = 0.0
    max_diameter_cm: float = 0.0

    def __post_init__(self) -> None:
        if self.status not in STATUS_CHOICES:
            raise ValueError(
                f"status must be one of {', '.join(STATUS_CHOICES)}, not {self.status!r}"
            )
        if self.min_points < 0 or self.min_diameter_cm < 0 or self.max_diameter_cm < 0:
            raise ValueError("filter limits must be zero (no limit) or positive")

    @property
    def active(self) -> bool:
        return self != ClusterFilter()

    def accepts(self, info: ClusterInfo) -> bool:
        if self.status != ALL_STATUSES and info.status != self.status:
            return False
        if info.point_count < self.min_points:
            return False
        if self.min_diameter_cm or self.max_diameter_cm:
            if info.diameter_m is None:
                return False
            cm = info.diameter_m * 100.0
            if cm < self.min_diameter_cm:
                return False
            if self.max_diameter_cm and cm > self.max_diameter_cm:
                return False
        return True

    def apply(
        self, clusters: Iterable[ClusterInfo], *, keep: int | None = None
    ) -> list[ClusterInfo]:
        """The clusters that pass, in the given order; ``keep`` (an id) passes always."""
        return [c for c in clusters if c.id == keep or self.accepts(c)]
