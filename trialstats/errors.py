"""Errors a user can cause, kept apart from bugs so the CLI can print them as one line.

One hierarchy: :class:`TrialstatsError` is the base; :class:`UsageError` (a wrong argument,
option or protocol; also a ``ValueError``) and :class:`InputError` (a bad data file) derive
from it. Every check of an argument of the public API raises ``UsageError``.

>>> issubclass(UsageError, ValueError) and issubclass(UsageError, TrialstatsError)
True
"""

from __future__ import annotations

from typing import Any

#: at most this many characters of a file's content are quoted in a message
EXCERPT_CHARS = 200


class TrialstatsError(Exception):
    """Base class of every error caused by the user's input, not by a bug."""


class UsageError(TrialstatsError, ValueError):
    """Bad command line, protocol or argument value: the command cannot start. The CLI exits 2.

    Also a :class:`ValueError`, so that code calling the Python API with a wrong argument can
    catch it the way it would catch numpy's or pandas' (``except ValueError``).
    """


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
