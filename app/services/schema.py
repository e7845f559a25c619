"""API / job parameter models generated from the pipeline's configuration dataclasses.

The dataclass is the one schema of a stage's parameters (:mod:`pipeline.params`): its default,
unit, range and help. :func:`params_model` turns it into a frozen pydantic model (``extra``
forbidden; a nested configuration dataclass becomes a nested model) for the REST API and the job
queue; :func:`build_config` makes the dataclass from such values, and is the one place where a
validation failure of the pipeline becomes the service's :class:`InvalidInput`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Mapping
from dataclasses import MISSING
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from app.services.errors import InvalidInput
from pipeline.params import params_of

__all__ = ["build_config", "invalid_input", "params_model"]

C = TypeVar("C")


def params_model(
    config_class: type[Any],
    *,
    name: str | None = None,
    exclude: Collection[str] = (),
) -> type[BaseModel]:
    """A frozen pydantic model with one field per parameter of ``config_class``.

    Parameters
    ----------
    config_class : dataclass type
        Fields declared with :func:`pipeline.params.param` carry their help (with the unit) and
        bounds into the model; a field whose default is itself a dataclass becomes a nested model.
    name : str, optional
        The model's name (default: the class name with ``Config`` replaced by ``Params``).
    exclude : collection of str
        Parameters the model leaves out (the dataclass default applies).
    """
    fields: dict[str, Any] = {}
    for info in params_of(config_class):
        if info.name in exclude:
            continue
        annotation = info.type
        default = info.default
        if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
            nested = params_model(annotation)
            fields[info.name] = (nested, Field(default_factory=nested, description=info.help))
            continue
        kwargs: dict[str, Any] = dict(info.bounds)
        if info.help:
            kwargs["description"] = info.describe()
        if default is MISSING:
            fields[info.name] = (annotation, Field(**kwargs))
        else:
            fields[info.name] = (annotation, Field(default=default, **kwargs))
    model_name = name or config_class.__name__.replace("Config", "Params")
    model: type[BaseModel] = create_model(
        model_name,
        __config__=ConfigDict(extra="forbid", frozen=True),
        __doc__=f"Parameters of :class:`{config_class.__module__}.{config_class.__qualname__}`.",
        **fields,
    )
    return model


def build_config(config_class: type[C], values: BaseModel | Mapping[str, Any], *, what: str) -> C:
    """``config_class`` built from ``values`` (a model of :func:`params_model` or a mapping).

    Nested configurations are built too. A value the pipeline refuses (its ``__post_init__``
    raising ``ValueError``) or the model refuses becomes :class:`InvalidInput` naming ``what``.
    """
    data = values.model_dump() if isinstance(values, BaseModel) else dict(values)
    try:
        return _build(config_class, data)
    except (ValueError, TypeError) as exc:
        raise invalid_input(exc, what=what) from exc


def _build(config_class: type[C], data: Mapping[str, Any]) -> C:
    kwargs: dict[str, Any] = {}
    for info in params_of(config_class):
        if info.name not in data:
            continue
        value = data[info.name]
        if (
            isinstance(info.type, type)
            and dataclasses.is_dataclass(info.type)
            and isinstance(value, Mapping)
        ):
            value = _build(info.type, value)
        kwargs[info.name] = value
    unknown = sorted(set(data) - {i.name for i in params_of(config_class)})
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown}")
    return config_class(**kwargs)


def invalid_input(exc: Exception, *, what: str) -> InvalidInput:
    """The one translation of a parameter validation failure into :class:`InvalidInput`."""
    if isinstance(exc, ValidationError):
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or 'params'}: {err['msg']}"
            for err in exc.errors()
        )
        return InvalidInput(f"invalid parameters for {what}: {problems}")
    return InvalidInput(f"{what}: {exc}")
