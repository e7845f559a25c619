"""Demo preparation: an admin account with a fresh password."""

from __future__ import annotations

from app.cli.common import open_runtime
from app.db.engine import session_scope
from app.models import Role, UserCreate, UserUpdate
from app.services import auth as auth_service
from app.services import users as user_service
from app.services.passwords import generate_password

DEMO_ADMIN = "admin"


def prepare_demo() -> tuple[str, str]:
    """Create the ``admin`` user, or give it a new password (revoking its sessions)."""
    password = generate_password()
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            user = user_service.get_user_by_name(session, username=DEMO_ADMIN)
            if user is None or user.id is None:
                user_service.create_user(
                    session,
                    data=UserCreate(username=DEMO_ADMIN, role=Role.admin, password=password),
                )
            else:
                user_service.update_user(
                    session,
                    user_id=user.id,
                    data=UserUpdate(password=password, role=Role.admin, is_active=True),
                )
                auth_service.revoke_all(session, user_id=user.id)
    finally:
        runtime.close()
    return DEMO_ADMIN, password
