"""Trial identity from a manifest table (``[logs] manifest = "trials.csv"``) instead of sidecars.

The manifest has a ``file`` column (the trial's path relative to the logs folder, ``/``
separators; a ROS 2 bag folder by its folder name) and the protocol's subject, factor and
repetition columns; any other column is carried into the table like an extra sidecar key. Its
values are matched to the protocol exactly as a sidecar's are (:func:`trialstats.logs.
match_sidecar`). Problems are reported per trial, never dropped: a file listed twice (both
lines named), a listed file that is not there, a trial the manifest does not list, a line whose
``file`` is empty.

>>> import tempfile, pathlib
>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = (d / "trials.csv").write_text("file,participant,method,delay_ms,repetition\\n"
...                                   "a.csv,P01,DC,200,1\\n")
>>> m = Manifest.read(d / "trials.csv", load_protocol(bundled_protocol_path()))
>>> m.identity("a.csv")
{'participant': 'P01', 'method': 'DC', 'delay_ms': 200, 'repetition': 1}
>>> m.identity("b.csv")
Traceback (most recent call last):
trialstats.errors.InputError: b.csv: not listed in the manifest trials.csv
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trialstats.errors import InputError, UsageError

if TYPE_CHECKING:
    from trialstats.protocol import Protocol

FILE_COLUMN = "file"


def normalise_name(text: str) -> str:
    """A manifest's ``file`` cell as a POSIX path relative to the logs folder.

    >>> normalise_name(" .\\\\P01\\\\run1.bag "), normalise_name("bags/P01_r1/")
    ('P01/run1.bag', 'bags/P01_r1')
    """
    name = text.strip().replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    return name.rstrip("/")


@dataclass
class Manifest:
    """A parsed manifest: identities by file, and the lines that name no usable file."""

    name: str
    #: normalised file name -> [(line number, identity or error message)]
    rows: dict[str, list[tuple[int, dict[str, Any] | str]]] = field(default_factory=dict)
    #: line numbers whose ``file`` cell is empty
    blank_lines: list[int] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path, protocol: Protocol) -> Manifest:
        """Read and check a manifest; a missing column or an unreadable file is a usage error
        (no trial could be identified), a bad line an error of that line's trial."""
        import pandas as pd

        from trialstats.logs import match_sidecar

        sep = "\t" if path.name.endswith(".tsv") else ","
        try:
            df = pd.read_csv(path, sep=sep, dtype=str, keep_default_na=False,
                             encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError, pd.errors.ParserError,
                pd.errors.EmptyDataError) as exc:
            raise UsageError(f"{path}: cannot read the manifest ({exc})") from None
        df.columns = [str(c).strip() for c in df.columns]
        design = protocol.design
        need = [FILE_COLUMN, design.subject, *design.factor_names, design.repetition]
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise UsageError(f"{path}: manifest has no column '{missing[0]}' (needs "
                             f"{', '.join(need)}; has {', '.join(df.columns) or 'none'})")
        out = cls(path.name)
        for i, rec in enumerate(df.to_dict("records")):
            line = i + 2  # the header is line 1
            name = normalise_name(rec.pop(FILE_COLUMN))
            if not name:
                out.blank_lines.append(line)
                continue
            raw = {k: (v.strip() if isinstance(v, str) else v) for k, v in rec.items()}
            # an empty cell of an extra column is a missing value, not the text ""
            raw = {k: v for k, v in raw.items() if v != "" or k in need}
            ident: dict[str, Any] | str
            try:
                ident = match_sidecar(raw, protocol, f"{path.name}: line {line}")
            except InputError as exc:
                ident = str(exc)
            out.rows.setdefault(name, []).append((line, ident))
        return out

    def identity(self, rel: str) -> dict[str, Any]:
        """The identity of the trial ``rel`` (its path relative to the logs folder)."""
        entries = self.rows.get(rel)
        if not entries:
            raise InputError(f"{rel}: not listed in the manifest {self.name}")
        if len(entries) > 1:
            lines = ", ".join(str(line) for line, _ in entries)
            raise InputError(f"{rel}: listed {len(entries)} times in the manifest {self.name} "
                             f"(lines {lines}); keep one")
        ident = entries[0][1]
        if isinstance(ident, str):
            raise InputError(ident)
        return dict(ident)

    def problem_rows(self, found: set[str], logs_dir: Path) -> list[tuple[str, str]]:
        """(file, message) rows for lines that name no trial that was found."""
        out = []
        for line in self.blank_lines:
            out.append((f"{self.name} line {line}",
                        f"{self.name}: line {line}: column 'file' is empty (expected the "
                        f"trial's path relative to the logs folder)"))
        for name, entries in sorted(self.rows.items()):
            if name in found or (logs_dir / name).exists():
                continue  # an existing file that is no trial has a row of its own
            lines = ", ".join(str(line) for line, _ in entries)
            out.append((name, f"{name}: listed in the manifest {self.name} (line {lines}) but "
                              "there is no such file in the logs folder"))
        return out


_CACHE: dict[tuple[Path, int, int, str], Manifest] = {}


def load_manifest(protocol: Protocol) -> Manifest | None:
    """The protocol's manifest, read once per process (None when it has none)."""
    path = protocol.logs.manifest
    if path is None:
        return None
    try:
        st = path.stat()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the manifest ({exc.strerror})") from None
    key = (path, st.st_mtime_ns, st.st_size, repr(protocol.design))
    if key not in _CACHE:
        _CACHE.clear()
        _CACHE[key] = Manifest.read(path, protocol)
    return _CACHE[key]
