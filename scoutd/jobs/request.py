"""The shape every job request shares: a frozen dataclass, validated once, with a JSON form.

Owns: ``RequestError`` (the one error of a bad request, naming the user-facing option), the
JSON round trip (unknown keys and wrong types refused with the field named), and the small
checks requests validate with. Must never: know any particular job, or read anything.

A request's field is named as its option without the dashes (``episode_time`` is
``--episode-time``) and as its key in a control-socket message, so one name serves the
command line, the socket and the document of the socket.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, Self


class RequestError(ValueError):
    """A request the job refuses; ``option`` is how the user spells it (``--episodes``)."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(f"{option}: {message}")
        self.option = option
        self.message = message


def option_name(field_name: str) -> str:
    """``episode_time`` -> ``--episode-time``: the command line's spelling of a request field."""
    return "--" + field_name.replace("_", "-")


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(hint)[0])}"
    if hint is type(None):
        return "null"
    return {str: "string", int: "integer", float: "number", bool: "boolean"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


def _convert(name: str, value: Any, hint: Any) -> Any:
    """``value`` as ``hint`` from JSON, or RequestError naming ``name``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        for arm in typing.get_args(hint):
            try:
                return _convert(name, value, arm)
            except RequestError:
                continue
    elif hint is type(None):
        if value is None:
            return None
    elif origin is tuple:
        if isinstance(value, list | tuple):
            item = typing.get_args(hint)[0]
            return tuple(_convert(name, v, item) for v in value)
    elif hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    elif hint is str and isinstance(value, str):
        return value
    raise RequestError(name, f"must be {_type_name(hint)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class JobRequest:
    """Base of every request: subclasses are frozen dataclasses and override ``validate``."""

    #: The fields a control-socket message may carry (empty: the job is not offered there).
    SOCKET_FIELDS: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise RequestError for a value no run could use."""

    @classmethod
    def field_types(cls) -> dict[str, Any]:
        hints = typing.get_type_hints(cls)
        return {f.name: hints[f.name] for f in dataclasses.fields(cls)}

    @classmethod
    def default(cls, name: str) -> Any:
        """The default of field ``name``, for the parser and the document of the socket."""
        f = cls.__dataclass_fields__[name]
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        raise KeyError(f"{cls.__name__}.{name} has no default")

    @classmethod
    def from_json(cls, data: Mapping[str, Any], *, only: Iterable[str] | None = None) -> Self:
        """A request from a JSON object; ``only`` limits the keys accepted (the socket's fields).

        Raises:
            RequestError: an unknown key, a value of the wrong type, or a value ``validate`` refuses.
        """
        if not isinstance(data, Mapping):
            raise RequestError("request", f"must be a JSON object, got {data!r}")
        types_ = cls.field_types()
        allowed = set(types_ if only is None else only)
        for key in data:
            if key not in allowed:
                raise RequestError(str(key), f"unknown field; {cls.__name__} takes {', '.join(sorted(allowed))}")
        return cls(**{key: _convert(key, value, types_[key]) for key, value in data.items()})

    def to_json(self, *, only: Iterable[str] | None = None) -> dict[str, Any]:
        names = [f.name for f in dataclasses.fields(self)] if only is None else list(only)
        out = {}
        for name in names:
            value = getattr(self, name)
            out[name] = list(value) if isinstance(value, tuple) else value
        return out

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)


# -- the checks requests validate with ---------------------------------------------------------
def check_choice(name: str, value: Any, choices: Iterable[Any]) -> None:
    choices = tuple(choices)
    if value not in choices:
        raise RequestError(option_name(name), f"must be one of {', '.join(map(str, choices))}, got {value!r}")


def check_at_least(name: str, value: int, minimum: int) -> None:
    if value < minimum:
        raise RequestError(option_name(name), f"must be a whole number of at least {minimum}, got {value!r}")


def check_seconds(name: str, value: float, *, zero_allowed: bool = False) -> None:
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero_allowed):
        kind = "a number of seconds, 0 or more" if zero_allowed else "a number of seconds above 0"
        raise RequestError(option_name(name), f"must be {kind}, got {value!r}")


def check_rate(name: str, value: float, limit_hz: float) -> None:
    if not (math.isfinite(value) and 0 < value <= limit_hz):
        raise RequestError(
            option_name(name),
            f"must be a rate in Hz above 0 and at most {limit_hz:g} (the serial line's limit), got {value!r}",
        )
