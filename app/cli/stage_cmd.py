"""The pipeline commands, derived from the stage declaration (:data:`pipeline.stages.STAGES`).

:func:`add_stage_commands` adds one command per stage that has one (:attr:`Stage.command_name`),
in the declared order: the stage's own command where the CLI has one (``BESPOKE``: their options
and output are the services'), otherwise a command generated from the stage's configuration
dataclass (:func:`stage_command`): ``arborist <stage> SEQUENCE [--<param> VALUE ...]``, one option
per parameter with its help, unit and default, run by :mod:`app.services.stage_runs`. Generating
options imports the configuration's module, so a stage meant to get a generated command keeps its
configuration dataclass in a module light enough for ``arborist --help`` (numpy at most).
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import MISSING
from typing import Annotated, Any

import typer

from app.cli.common import cli_session
from pipeline.params import ParamInfo, params_of
from pipeline.stages import Stage

__all__ = ["add_stage_commands", "config_options", "stage_command"]

_SCALARS = (bool, int, float, str)


def _option_type(info: ParamInfo) -> Any:
    origin = typing.get_origin(info.type)
    if info.type in _SCALARS or origin is typing.Literal:
        return info.type
    raise TypeError(
        f"parameter {info.name} ({info.type!r}) has no command-line option; "
        "give the stage a command of its own"
    )


def config_options(config_class: type[Any]) -> list[inspect.Parameter]:
    """One keyword-only typer option per parameter of ``config_class`` (``--eps-m``)."""
    found = []
    for info in params_of(config_class):
        kind = _option_type(info)
        help_text = info.describe() or None
        if kind is bool:
            name = info.name.replace("_", "-")
            option = typer.Option(f"--{name}/--no-{name}", help=help_text)
        else:
            option = typer.Option(help=help_text)
        default = inspect.Parameter.empty if info.default is MISSING else info.default
        found.append(
            inspect.Parameter(
                info.name,
                inspect.Parameter.KEYWORD_ONLY,
                default=default,
                annotation=Annotated[kind, option],
            )
        )
    return found


def stage_command(stage: Stage, stages: Iterable[Stage] | None = None) -> Callable[..., None]:
    """The generated command of ``stage``: run it on the sequence named by the argument."""
    config_class = stage.config_class()
    declared = tuple(stages) if stages is not None else None

    def command(name: str, **values: Any) -> None:
        from app.services import sequences as sequence_service
        from app.services import stage_runs

        with cli_session() as (runtime, session):
            sequence = sequence_service.get_sequence_by_name(session, name=name)
            kwargs: dict[str, Any] = {} if declared is None else {"stages": declared}
            result = stage_runs.run_declared_stage(
                session,
                data_dir=runtime.settings.data_dir,
                sequence_id=sequence.id or 0,
                stage=stage,
                config=values,
                actor_id=None,
                **kwargs,
            )
        for artefact, item in result["outputs"].items():
            shape = " x ".join(str(n) for n in item["shape"]) or "scalar"
            typer.echo(f"{stage.name} {name}: {artefact} ({shape}) -> {item['key']}")

    argument = inspect.Parameter(
        "name",
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        annotation=Annotated[str, typer.Argument(help="Sequence name.")],
    )
    options = [] if config_class is None else config_options(config_class)
    command.__signature__ = inspect.Signature([argument, *options])  # type: ignore[attr-defined]
    command.__doc__ = stage.description
    command.__name__ = stage.name.replace("-", "_")
    return command


def add_stage_commands(
    app: typer.Typer,
    stages: Iterable[Stage],
    bespoke: Mapping[str, Callable[..., Any]],
    *,
    after: Mapping[str, Iterable[tuple[str, Callable[..., Any]]]] | None = None,
) -> None:
    """Add the command of every stage of ``stages`` that has one, in their order.

    ``bespoke`` maps a stage name to its own command function; ``after`` a stage name to
    commands that are not stages (``review``) and follow it in the help.
    """
    stages = tuple(stages)
    for stage in stages:
        if stage.command_name is not None:
            function = bespoke.get(stage.name) or stage_command(stage, stages)
            app.command(stage.command_name)(function)
        for name, extra in (after or {}).get(stage.name, ()):
            app.command(name)(extra)
