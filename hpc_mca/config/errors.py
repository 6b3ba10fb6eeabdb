"""The one exception of the job-file loader, and the helpers that word its messages.

Every problem in a job file becomes a :class:`JobError` whose ``str()`` is ONE line::

    <source>: <key path>[ = <value>]: <problem>

e.g. ``job.toml: materials[0].poisson = 0.6: must be in (-1, 0.5)``.  The CLI
prints it as ``error: <message>`` and exits with status 2; it never needs a traceback.
"""
from __future__ import annotations

import datetime as _dt
import difflib
from typing import Any, Iterable

__all__ = ["JobError", "format_value", "type_name", "did_you_mean", "one_line"]

_NO_VALUE = object()


def one_line(text: str) -> str:
    """Collapse any line breaks / control characters so a message stays on one line."""
    return " ".join(str(text).split())


def type_name(value: Any) -> str:
    """TOML-flavoured name of a parsed value's type (``str``, ``int``, ``float``, ``bool``,
    ``array``, ``table``, ``datetime``, ``date``, ``time``)."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "table"
    if isinstance(value, _dt.datetime):
        return "datetime"
    if isinstance(value, _dt.date):
        return "date"
    if isinstance(value, _dt.time):
        return "time"
    return type(value).__name__


def format_value(value: Any, limit: int = 60) -> str:
    """Render a parsed TOML value the way the user wrote it (roughly), on one line,
    shortened to ``limit`` characters."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float)):
        text = repr(value)
    elif isinstance(value, str):
        text = repr(value)
    elif isinstance(value, list):
        text = "[" + ", ".join(format_value(v, limit) for v in value) + "]"
    elif isinstance(value, dict):
        inner = ", ".join(f"{k} = {format_value(v, limit)}" for k, v in value.items())
        text = "{ " + inner + " }" if inner else "{}"
    else:
        text = str(value)
    text = one_line(text)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def did_you_mean(word: str, choices: Iterable[str]) -> str | None:
    """Closest spelling of ``word`` among ``choices`` (difflib), or None."""
    match = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return match[0] if match else None


def _rebuild(problem, source, key, value_text):
    return JobError(problem, source=source, key=key, _value_text=value_text)


class JobError(Exception):
    """A job file is unreadable or invalid.

    Attributes
    ----------
    source : str | None
        File name (or the ``source`` given to :func:`parse_job`).
    key : str | None
        Key path of the offending entry, e.g. ``"materials[0].poisson"``, ``"blocks[1]"``,
        ``"blocks"``; None for file-level problems (unreadable file, TOML syntax).
    problem : str
        What is wrong and what is allowed.
    value_text : str | None
        The offending value as shown in the message (``"0.6"``, ``"'stel'"``), or None.

    ``str(err)`` is one line: ``"<source>: <key>[ = <value>]: <problem>"``.
    """

    def __init__(self, problem: str, *, source: str | None = None, key: str | None = None,
                 value: Any = _NO_VALUE, _value_text: str | None = None):
        self.problem = one_line(problem)
        self.source = None if source is None else one_line(source)
        self.key = key
        if value is not _NO_VALUE:
            _value_text = format_value(value)
        self.value_text = _value_text
        super().__init__(self.message)

    @property
    def message(self) -> str:
        """The one-line message (same as ``str(self)``)."""
        parts = []
        if self.source:
            parts.append(self.source)
        if self.key:
            parts.append(self.key if self.value_text is None
                         else f"{self.key} = {self.value_text}")
        parts.append(self.problem)
        return ": ".join(parts)

    def __str__(self) -> str:
        return self.message

    def with_source(self, source: str) -> "JobError":
        """Copy of this error attributed to ``source`` (the file name)."""
        return JobError(self.problem, source=source, key=self.key, _value_text=self.value_text)

    def __reduce__(self):
        return (_rebuild, (self.problem, self.source, self.key, self.value_text))
