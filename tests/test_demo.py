"""The demo preparation: a simulated plot ingested, fused and clustered once, then reused."""

from __future__ import annotations

from sqlmodel import Session

from app.cli.demo import DEMO_SEQUENCE, prepare_admin, prepare_plot
from app.runtime import Runtime
from app.services import auth, clustering
from app.services import sequences as sequence_service
from app.services.review.progress import review_progress
from tests.support.pipeline import SMALL_SIM


def test_demo_plot_is_prepared_once(runtime: Runtime, session: Session) -> None:
    said: list[str] = []
    prepare_plot(runtime, said.append, sim=SMALL_SIM)
    sequence = sequence_service.get_sequence_by_name(session, name=DEMO_SEQUENCE)
    assert sequence.frame_count == 30
    assert sequence.map_point_count > 0
    run = clustering.latest_cluster_set(session, sequence_id=sequence.id or 0)
    assert run is not None
    progress = review_progress(session, sequence_id=sequence.id or 0)
    assert said[-1] == f"demo plot ready: {progress.summary}"
    said.clear()
    prepare_plot(runtime, said.append, sim=SMALL_SIM)
    assert said == [f"demo plot {DEMO_SEQUENCE!r} is ready (sequence {sequence.id})"]
    again = clustering.latest_cluster_set(session, sequence_id=sequence.id or 0)
    assert again is not None
    assert again.id == run.id


def test_demo_admin_gets_a_fresh_password(runtime: Runtime, session: Session) -> None:
    name, first = prepare_admin(runtime)
    token, _ = auth.login(session, username=name, password=first, secret_key=runtime.secret_key,
                          ttl_h=1)  # fmt: skip
    _, second = prepare_admin(runtime)
    assert second != first
    import pytest

    from app.services.errors import AuthenticationRequired

    with pytest.raises(AuthenticationRequired):
        auth.resolve_token(session, token=token, secret_key=runtime.secret_key)
    auth.login(session, username=name, password=second, secret_key=runtime.secret_key, ttl_h=1)
