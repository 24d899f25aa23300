"""Errors a user can cause, kept apart from bugs so the CLI can print them as one line."""

from __future__ import annotations

from typing import Any

#: at most this many characters of a file's content are quoted in a message
EXCERPT_CHARS = 200


class TrialstatsError(Exception):
    """Base class of every error caused by the user's input, not by a bug."""


class UsageError(TrialstatsError):
    """Bad command line or protocol: the command cannot start. The CLI exits with 2."""


class InputError(TrialstatsError):
    """A data file that cannot be analyzed.

    The message names the file and, where known, the row or key and what was expected.
    Commands that read many files record it per file and go on.
    """


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str:
    """``value`` as Python would show it (``repr``), cut to ``limit`` characters: a message
    quotes a short excerpt of a file's content, never all of it.

    >>> excerpt("abc"), excerpt("x" * 300, limit=10)
    ("'abc'", "'xxxxx... (300 characters)")
    """
    try:
        text = repr(value)
    except ValueError:  # an integer beyond Python's limit on digits converted to text
        return f"<an integer of {value.bit_length()} bits>"
    if len(text) <= limit:
        return text
    size = f" ({len(value)} characters)" if isinstance(value, str | bytes) else ""
    return text[: max(1, limit - 4)] + "..." + size
