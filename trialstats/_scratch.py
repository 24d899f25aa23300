"""Scratch space: the temporary files trialstats writes outside its outputs, and the one-line
error when the machine cannot give them.

``metrics`` spools its rows and keeps the keys of duplicate trials in a temporary SQLite
database, ``analyze`` renders each figure's PNG in a temporary folder, ``simulate-sweep`` runs
each study in one, a local dask cluster keeps its workers' files in one. They all live in
:func:`scratch_folder`: ``$TMPDIR`` when it is set. A full disk, an unwritable or missing
folder, a failing temporary database are problems of the machine, not bugs: they become a
:class:`~trialstats.errors.UsageError` that names what failed, where, and what to do (set
``TMPDIR``), and the outputs are left as they were (they are written atomically,
:mod:`trialstats._atomic`).
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import tempfile
from collections.abc import Iterator

from trialstats.errors import UsageError

#: what to do about a scratch folder that failed (every message ends with it)
ADVICE = "free space there or set TMPDIR to a writable folder with room"

#: errors of SQLite that come from the machine (disk full, I/O error, file locked, database
#: corrupt: OperationalError, or DatabaseError itself); its other ones are bugs and stay so
_SQLITE_BUGS = (sqlite3.ProgrammingError, sqlite3.IntegrityError, sqlite3.DataError,
                sqlite3.NotSupportedError, sqlite3.InternalError, sqlite3.InterfaceError)


def scratch_folder() -> str:
    """The folder for temporary files: ``$TMPDIR`` if it is set, else Python's choice
    (:func:`tempfile.gettempdir`: ``/tmp`` on Linux).

    A ``TMPDIR`` that is set but is no writable folder is a usage error naming it: Python and
    SQLite would quietly fall back to ``/tmp``, which is often the small disk ``TMPDIR`` was
    set to avoid (a cluster node's), and a fleet's scratch files would fill it.

    >>> os.path.isdir(scratch_folder())
    True
    """
    chosen = os.environ.get("TMPDIR")
    if chosen:
        if not os.path.isdir(chosen):
            why = "is not a folder" if os.path.exists(chosen) else "does not exist"
            raise UsageError(f"TMPDIR={chosen} {why}; create it, point TMPDIR to a writable "
                             "folder with room for temporary files, or unset it")
        if not os.access(chosen, os.W_OK | os.X_OK):
            raise UsageError(f"TMPDIR={chosen} is not writable; point TMPDIR to a writable "
                             "folder with room for temporary files, or unset it")
        return chosen
    try:
        return tempfile.gettempdir()
    except OSError as exc:  # FileNotFoundError: no candidate (/tmp, /var/tmp, ...) could be used
        raise UsageError(f"no writable folder for temporary files ({exc}); set TMPDIR to "
                         "one") from None


def scratch_error(what: str, exc: BaseException, folder: str | None = None) -> UsageError:
    """The one-line error for ``exc`` (an OSError or a SQLite error) raised while using the
    scratch file or folder ``what``.

    >>> import errno
    >>> str(scratch_error("the temporary file of rows", OSError(errno.ENOSPC,
    ...     "No space left on device"), "/scratch"))  # doctest: +NORMALIZE_WHITESPACE
    'the temporary file of rows in /scratch failed (No space left on device); free space
    there or set TMPDIR to a writable folder with room'
    """
    reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    where = folder if folder is not None else _folder_or_unknown()
    return UsageError(f"{what} in {where} failed ({reason}); {ADVICE}")


def _folder_or_unknown() -> str:
    try:
        return scratch_folder()
    except UsageError:
        return "the temporary folder"


def is_machine_error(exc: BaseException) -> bool:
    """Whether ``exc`` says the machine failed a scratch file (an OSError, or a SQLite error
    that is not a bug of the code: disk full, I/O error, locked, corrupt)."""
    if isinstance(exc, OSError):
        return True
    return isinstance(exc, sqlite3.DatabaseError) and not isinstance(exc, _SQLITE_BUGS)


@contextlib.contextmanager
def scratch(what: str) -> Iterator[str]:
    """Use the scratch folder (given to the block) for ``what``: an OSError or a failing
    temporary database in the block becomes :func:`scratch_error`. Keep other I/O (the
    outputs, the logs) out of the block, or its errors would be blamed on the scratch folder.

    >>> with scratch("a test") as folder:
    ...     os.path.isdir(folder)
    True
    """
    folder = scratch_folder()
    try:
        yield folder
    except (OSError, sqlite3.Error) as exc:
        if not is_machine_error(exc):
            raise
        raise scratch_error(what, exc, folder) from None
