"""Where a command reads from and writes to: input resolution and output-location checks.

Every command resolves its input here and checks its output locations here, before any work
is done, so a bad path is a one-line :class:`~trialstats.errors.UsageError` (exit 2) instead of
a failure after the work. A leaf module: it imports only the standard library and
:mod:`trialstats.errors`.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> resolve_input(d, None)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
trialstats.errors.UsageError: ... no such protocol file (give one with --protocol FILE)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from trialstats.errors import UsageError

#: what summary.json says made it; an existing --out folder is replaced only if it says so
GENERATOR = "trialstats analyze"


@dataclass(frozen=True)
class Source:
    """Where the data come from: a logs folder or a metrics CSV, and the protocol file."""

    kind: str  # "logs" | "table"
    path: Path
    protocol_path: Path


def resolve_input(input_path: str | Path, protocol: str | Path | None) -> Source:
    """Decide what ``INPUT`` is and which protocol applies; a usage error if that cannot work."""
    path = Path(input_path)
    if path.is_dir():
        proto = Path(protocol) if protocol is not None else path / "protocol.toml"
        if not proto.is_file():
            hint = "" if protocol is not None else " (give one with --protocol FILE)"
            raise UsageError(f"{proto}: no such protocol file{hint}")
        return Source("logs", path, proto)
    if path.is_file():
        if path.suffix.lower() != ".csv":
            raise UsageError(f"{path}: expected a logs folder or a metrics table (.csv)")
        if protocol is None:
            raise UsageError(f"{path}: a metrics table needs --protocol FILE (the study protocol)")
        if not Path(protocol).is_file():
            raise UsageError(f"{protocol}: no such protocol file")
        return Source("table", path, Path(protocol))
    raise UsageError(f"{path}: no such folder or file")


def check_out(out: Path, source: Source) -> None:
    """Refuse an output folder whose replacement would destroy something that is not a report."""
    out_abs = out.resolve()
    inp = source.path.resolve()
    if out_abs == inp or out_abs in inp.parents:
        raise UsageError(f"--out {out}: the output folder would replace the input {source.path}")
    if source.kind == "logs" and inp in out_abs.parents:
        raise UsageError(f"--out {out}: inside the logs folder {source.path}, where its files "
                         "would be taken for trial logs next time; choose a folder outside it")
    cwd = Path.cwd().resolve()
    if out_abs == cwd or out_abs in cwd.parents:
        raise UsageError(f"--out {out}: refusing to replace the current folder or a parent")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    check_location(out, f"--out {out}")
    if out.is_dir() and any(out.iterdir()):
        summary = out / "summary.json"
        try:
            made_by = json.loads(summary.read_text(encoding="utf-8")).get("generator")
        except (OSError, ValueError, AttributeError):
            made_by = None
        if made_by != GENERATOR:
            raise UsageError(f"--out {out}: not empty and not a trialstats report (no "
                             "summary.json from 'trialstats analyze'); choose another folder")


def check_location(path: str | os.PathLike[str], label: str | None = None) -> None:
    """A usage error unless ``path`` could be created: its nearest existing ancestor must be
    a folder one may write in (not a file, not read-only), checked before any work is done.

    >>> import tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "afile"
    >>> _ = f.write_text("x")
    >>> check_location(f / "out" / "m.csv", "m.csv")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    trialstats.errors.UsageError: m.csv: cannot be created: .../afile is a file, not a folder
    """
    label = label if label is not None else os.fspath(path)
    parent = Path(os.path.abspath(path)).parent
    while not parent.exists() and parent != parent.parent:
        if parent.is_symlink():  # a link to nowhere: mkdir would fail on it
            raise UsageError(f"{label}: cannot be created: {parent} is a broken symbolic link")
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{label}: cannot be created: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{label}: cannot write in {parent} (permission denied or read-only)")


def check_outside(path: str | os.PathLike[str], folder: str | os.PathLike[str],
                  label: str | None = None) -> None:
    """A usage error when an output ``path`` lies inside the input ``folder`` (the next run
    would read the output as one of its inputs)."""
    label = label if label is not None else os.fspath(path)
    inside = Path(os.path.abspath(folder)).resolve()
    where = Path(os.path.abspath(path))
    # resolve what exists of the path (a symbolic link may lead into the folder)
    probe = where
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    real = probe.resolve() / where.relative_to(probe)
    if inside == real or inside in real.parents:
        raise UsageError(f"{label}: inside the logs folder {os.fspath(folder)}, where it would "
                         "be read as a trial file next time; choose a path outside it")


def check_output(path: str | os.PathLike[str]) -> None:
    """A usage error before any work is done when an output path names an existing folder
    or cannot be created (see :func:`check_location`).

    >>> check_output(".")
    Traceback (most recent call last):
    trialstats.errors.UsageError: .: is a folder, expected the path of a file
    """
    if os.path.isdir(path):
        raise UsageError(f"{os.fspath(path)}: is a folder, expected the path of a file")
    check_location(path)


def write_output(path: str | os.PathLike[str], text: str) -> None:
    """Write a command's output file atomically; a path that cannot be written (a folder, no
    permission, a read-only disk) is a one-line usage error instead of a traceback."""
    from trialstats._atomic import atomic_write_text

    check_output(path)
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise UsageError(f"{os.fspath(path)}: cannot write: {exc.strerror or exc}") from None
