"""Log lines that journald keeps whole: one line per event, ``key=value`` fields.

Owns: the line format (``level=... logger=... <fields>``), quoting of values, folding a
traceback into one field, the syslog priority prefix journald reads, and ``setup_logging``.
Must never: write anywhere but the stream it is given (standard error by default), or add a
timestamp when journald is the reader (journald stamps every line itself).

The runtime already logs messages written as fields (``"event=link_down error=%r"``); those
pass through as they are. Any other message becomes ``msg="..."``. ``kv(...)`` builds a
correctly quoted field string for new call sites.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import time
from collections.abc import Mapping
from typing import Any, TextIO

_BARE_VALUE = re.compile(r"[^\s\"'=\\]+")
_LOOKS_LIKE_FIELDS = re.compile(r"[A-Za-z_][\w.]*=")

#: journald's priority prefixes (sd-daemon.h): read from each line when SyslogLevelPrefix=yes,
#: which is the default, so `journalctl -p warning` works on our stderr.
_SYSLOG_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}


def quote(value: Any) -> str:
    """A field value: bare when safe, else double-quoted with \\, " and newlines escaped."""
    text = str(value)
    if text and _BARE_VALUE.fullmatch(text):
        return text
    escaped = (
        text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\r", "\\r").replace("\t", "\\t")
    )
    return f'"{escaped}"'


def kv(**fields: Any) -> str:
    """``kv(event="refused", pid=12, uid=1000)`` -> ``event=refused pid=12 uid=1000``."""
    return " ".join(f"{key}={quote(value)}" for key, value in fields.items())


def _priority(levelno: int) -> int:
    for threshold in sorted(_SYSLOG_PRIORITY, reverse=True):
        if levelno >= threshold:
            return _SYSLOG_PRIORITY[threshold]
    return 7


class KeyValueFormatter(logging.Formatter):
    """``[ts=...] level=warning logger=scoutd.loop event=link_down error='...'`` on one line.

    ``journal=True`` drops the timestamp and prefixes the syslog priority (``<4>``).
    Fields passed as ``extra={"fields": {...}}`` are appended, quoted.
    """

    def __init__(self, *, journal: bool = False) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        parts = []
        if not self.journal:
            stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(record.created))
            parts.append(f"ts={stamp}.{int(record.msecs):03d}")
        parts.append(f"level={record.levelname.lower()}")
        parts.append(f"logger={quote(record.name)}")
        message = record.getMessage()
        if _LOOKS_LIKE_FIELDS.match(message):
            parts.append(_one_line(message))
        elif message:
            parts.append(f"msg={quote(message)}")
        extra = getattr(record, "fields", None)
        if isinstance(extra, Mapping) and extra:
            parts.append(kv(**{str(k): v for k, v in extra.items()}))
        if record.exc_info:
            parts.append(f"exc={quote(self.formatException(record.exc_info))}")
        if record.stack_info:
            parts.append(f"stack={quote(record.stack_info)}")
        line = " ".join(parts)
        return f"<{_priority(record.levelno)}>{line}" if self.journal else line


def _one_line(text: str) -> str:
    return text.replace("\r", "\\r").replace("\n", "\\n")


def stream_is_journal(stream: TextIO, environ: Mapping[str, str] = os.environ) -> bool:
    """True when ``stream`` is the journald connection systemd announced in JOURNAL_STREAM.

    JOURNAL_STREAM is ``device:inode`` of the stream systemd connected; it is inherited by
    children whose stderr may go elsewhere, so the stream's own identity is compared when it
    has one (as systemd.exec(5) advises).
    """
    announced = environ.get("JOURNAL_STREAM")
    if not announced:
        return False
    try:
        device, inode = (int(part) for part in announced.split(":"))
    except ValueError:
        return False
    try:
        st = os.fstat(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return True  # no descriptor to compare (a wrapped stream): trust the environment
    return (st.st_dev, st.st_ino) == (device, inode)


_OUR_HANDLER_FLAG = "_scoutd_logfmt"


def setup_logging(
    level: int | str = "info", *, stream: TextIO | None = None, environ: Mapping[str, str] = os.environ
) -> logging.Handler:
    """Send every logger's records to ``stream`` (stderr) in key=value form, at ``level``.

    Idempotent: a handler installed by an earlier call is replaced, others are left alone.
    Raises ValueError for an unknown level name.
    """
    if isinstance(level, str):
        resolved = logging.getLevelName(level.upper())
        if not isinstance(resolved, int):
            raise ValueError(f"unknown log level {level!r}: use debug, info, warning or error")
        level = resolved
    out = sys.stderr if stream is None else stream
    handler = logging.StreamHandler(out)
    handler.setFormatter(KeyValueFormatter(journal=stream_is_journal(out, environ)))
    setattr(handler, _OUR_HANDLER_FLAG, True)
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, _OUR_HANDLER_FLAG, False)]:
        root.removeHandler(old)
        old.close()
    root.addHandler(handler)
    root.setLevel(level)
    return handler
