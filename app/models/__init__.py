"""Table models and their API shapes (families ``XBase``, ``XCreate``, ``XUpdate``, ``X``, ``XPublic``).

Importing this package registers every table on ``SQLModel.metadata`` (used by Alembic).
"""

from app.models.audit import AuditEvent, AuditEventPublic
from app.models.cluster import (
    Box,
    Cluster,
    ClusterPublic,
    ClusterSet,
    ClusterSetPublic,
    ClusterSource,
    ClusterStatus,
    LabelSet,
    LabelSetPublic,
    ReviewProgress,
)
from app.models.common import utcnow
from app.models.dataset import Dataset, DatasetPublic
from app.models.job import Job, JobCreate, JobPublic, JobStatus
from app.models.model_run import (
    DetectionRun,
    DetectionRunPublic,
    Evaluation,
    EvaluationPublic,
    ModelRun,
    ModelRunPublic,
    ModelRunStatus,
    TrackRun,
    TrackRunPublic,
)
from app.models.review_task import (
    ReviewTask,
    ReviewTaskCreate,
    ReviewTaskPublic,
    TaskProgress,
    TaskRegion,
    TaskReviewer,
    TaskScope,
    TaskStatus,
)
from app.models.sequence import (
    Frame,
    FramePublic,
    Sequence,
    SequenceCreate,
    SequencePublic,
    SequenceStatus,
    SequenceUpdate,
)
from app.models.user import AuthSession, Role, User, UserCreate, UserPublic, UserUpdate

__all__ = [
    "AuditEvent",
    "AuditEventPublic",
    "AuthSession",
    "Box",
    "Cluster",
    "ClusterPublic",
    "ClusterSet",
    "ClusterSetPublic",
    "ClusterSource",
    "ClusterStatus",
    "Dataset",
    "DatasetPublic",
    "DetectionRun",
    "DetectionRunPublic",
    "Evaluation",
    "EvaluationPublic",
    "Frame",
    "FramePublic",
    "Job",
    "JobCreate",
    "JobPublic",
    "JobStatus",
    "LabelSet",
    "LabelSetPublic",
    "ModelRun",
    "ModelRunPublic",
    "ModelRunStatus",
    "ReviewProgress",
    "ReviewTask",
    "ReviewTaskCreate",
    "ReviewTaskPublic",
    "Role",
    "Sequence",
    "SequenceCreate",
    "SequencePublic",
    "SequenceStatus",
    "SequenceUpdate",
    "TaskProgress",
    "TaskRegion",
    "TaskReviewer",
    "TaskScope",
    "TaskStatus",
    "TrackRun",
    "TrackRunPublic",
    "User",
    "UserCreate",
    "UserPublic",
    "UserUpdate",
    "utcnow",
]
