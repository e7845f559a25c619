"""Job kinds, re-exported from :mod:`app.services.job_kinds` where they are defined.

Kept so that kind declarations (``app.jobs.builtin``) and the API read ``app.jobs.registry`` as
before; the definitions sit below, in the services, which validate a job against its kind when it
is queued.
"""

from __future__ import annotations

from app.services.job_kinds import (
    Handler,
    JobKind,
    NoParams,
    all_kinds,
    get_kind,
    register,
    unregister,
)

__all__ = ["Handler", "JobKind", "NoParams", "all_kinds", "get_kind", "register", "unregister"]
