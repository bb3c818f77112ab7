"""What a running job tells whoever started it: events delivered to listeners, never printed.

Owns: ``JobEvent`` (a kind, one line a person can read, and the details a program reads),
the ``JobListener`` protocol and ``Listeners`` (the fan-out a runner emits through). Must
never: print or format for a terminal; a front end decides what to show.

Kinds every front end can rely on: ``progress`` (transient, e.g. a status line; the daemon does
not publish it), ``step`` (a stage of a composed job began) and ``step_done`` (it ended; its
``result`` is the stage's typed result), ``leg``, ``episode``, ``alert``, ``intervention``,
``set``, ``filtered`` (one file's filter result, in ``result``), ``notice`` (something the user
should read, e.g. a torn file used).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol


@dataclass(frozen=True)
class JobEvent:
    kind: str
    text: str
    detail: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "text": self.text, **dict(self.detail)}


class JobListener(Protocol):
    def on_job_event(self, event: JobEvent) -> None: ...


class Listeners:
    """The listeners of one job run; ``emit`` builds the event once and hands it to each."""

    def __init__(self, listeners: Iterable[JobListener] = ()) -> None:
        self._listeners = list(listeners)

    def add(self, listener: JobListener) -> None:
        self._listeners.append(listener)

    def emit(self, kind: str, text: str, **detail: Any) -> None:
        event = JobEvent(kind, text, MappingProxyType(dict(detail)))
        for listener in self._listeners:
            listener.on_job_event(event)


class CallbackListener:
    """A listener made of a function (``CallbackListener(print_event)``)."""

    def __init__(self, callback) -> None:
        self._callback = callback

    def on_job_event(self, event: JobEvent) -> None:
        self._callback(event)
