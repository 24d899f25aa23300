"""Errors a user can cause, kept apart from bugs so the CLI can print them as one line."""

from __future__ import annotations


class TrialstatsError(Exception):
    """Base class of every error caused by the user's input, not by a bug."""


class UsageError(TrialstatsError):
    """Bad command line or protocol: the command cannot start. The CLI exits with 2."""


class InputError(TrialstatsError):
    """A data file that cannot be analyzed.

    The message names the file and, where known, the row or key and what was expected.
    Commands that read many files record it per file and go on.
    """
