"""One schema per configuration: a parameter's default, unit, range and help live in its dataclass.

A frozen configuration dataclass declares each parameter once, with :func:`param`::

    @dataclass(frozen=True)
    class ToyConfig:
        radius_m: float = param(0.5, help="Search radius.", unit="m", gt=0.0)

        def __post_init__(self) -> None:
            check_ranges(self)

:func:`check_ranges` validates the declared ranges (``ValueError`` naming the parameter, its
range and the value); :func:`params_of` lists the parameters for the layers that expose them: the
app generates its API / job parameter models (:func:`app.services.schema.params_model`) and the
command-line options (:func:`app.cli.stage_cmd.config_options`) from it, so no default is written
twice.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass
from typing import Any

__all__ = ["ParamInfo", "check_ranges", "param", "params_of"]

_BOUNDS = ("ge", "gt", "le", "lt")
_SYMBOL = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}


def param(
    default: Any = MISSING,
    *,
    help: str,
    unit: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    default_factory: Callable[[], Any] | None = None,
) -> Any:
    """A dataclass field carrying its help, unit and range (``ge``/``gt``/``le``/``lt``)."""
    if not help.strip():
        raise ValueError("a parameter needs a help sentence")
    metadata = {"help": help, "unit": unit, "ge": ge, "gt": gt, "le": le, "lt": lt}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@dataclass(frozen=True)
class ParamInfo:
    """One parameter of a configuration dataclass, as :func:`param` declared it.

    ``type`` is the resolved annotation; ``default`` is ``dataclasses.MISSING`` for a required
    parameter (a ``default_factory`` is called once to give it); ``help`` is empty and the bounds
    None for a field declared without :func:`param`.
    """

    name: str
    type: Any
    default: Any
    help: str
    unit: str
    ge: float | None
    gt: float | None
    le: float | None
    lt: float | None

    @property
    def bounds(self) -> dict[str, float]:
        """The declared bounds, e.g. ``{"gt": 0.0, "le": 2.0}``."""
        return {k: v for k in _BOUNDS if (v := getattr(self, k)) is not None}

    def describe(self) -> str:
        """``help`` with its unit: ``"DBSCAN radius (m)."``."""
        if not self.unit:
            return self.help
        text = self.help.rstrip(".")
        return f"{text} ({self.unit})."


def params_of(cls: type[Any]) -> tuple[ParamInfo, ...]:
    """The parameters of the configuration dataclass ``cls``, in declaration order."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    found = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not MISSING:
            default = f.default
        elif f.default_factory is not MISSING:
            default = f.default_factory()
        else:
            default = MISSING
        meta = f.metadata
        found.append(
            ParamInfo(
                name=f.name,
                type=hints[f.name],
                default=default,
                help=str(meta.get("help", "")),
                unit=str(meta.get("unit", "")),
                **{k: meta.get(k) for k in _BOUNDS},
            )
        )
    return tuple(found)


def check_ranges(config: Any) -> None:
    """``ValueError`` for the first parameter of ``config`` outside its declared range."""
    for info in params_of(type(config)):
        value = getattr(config, info.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        for bound, limit in info.bounds.items():
            ok = {
                "ge": value >= limit,
                "gt": value > limit,
                "le": value <= limit,
                "lt": value < limit,
            }[bound]
            if not ok:
                raise ValueError(f"{info.name} must be {_SYMBOL[bound]} {limit}, got {value!r}")
