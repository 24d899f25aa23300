"""The SHA-256 of every file of a few small simulated studies, to check a change keeps the outputs.

A speed change to the simulator must keep its seeded outputs (or say so and document the
change of the stream). Per file two hashes: of its bytes, and of its content (a Parquet file's
column names, types and values, a sidecar's bytes), which a change of the Parquet encoding
alone (e.g. the zstd level) keeps. Run this with the code *before* the change to write the
reference, and with the code after it to compare::

    PYTHONPATH=/path/to/old/tree python benchmarks/sim_hashes.py --write hashes.json
    python benchmarks/sim_hashes.py --check hashes.json

The cases: the bundled protocol with a 12-s time limit (2 participants, seed 7, all 16
conditions: the first seconds of every method and delay), the same with network jitter and
loss (the FIFO's reordering and loss paths), and one participant's full 16 trials (seed 3:
finishes, distractions, the batch shrinking as trials end).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import pyarrow.parquet as pq

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim import simulate_to_dir

CASES = {
    "quick": ("\n[simulator]\ntime_limit_s = 12.0\n", 2, 7),
    "network": ("\n[simulator]\ntime_limit_s = 12.0\njitter_ms = 20.0\nloss = 0.05\n", 2, 7),
    "full": ("", 1, 3),
}


def content_hash(path: Path) -> str:
    """SHA-256 of a file's content: a Parquet table's names, types and values; else bytes."""
    if path.suffix != ".parquet":
        return hashlib.sha256(path.read_bytes()).hexdigest()
    h = hashlib.sha256()
    table = pq.read_table(path)
    for name, col in zip(table.column_names, table.columns, strict=True):
        arr = col.to_numpy()
        h.update(f"{name}:{arr.dtype.str}:{len(arr)};".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def hashes(jobs: int = 1) -> dict[str, dict[str, list[str]]]:
    """Case -> file name -> [SHA-256 of the bytes, of the content] of the files
    ``simulate_to_dir`` writes."""
    base = bundled_protocol_path().read_text()
    out: dict[str, dict[str, str]] = {}
    with tempfile.TemporaryDirectory(prefix="sim_hashes_") as tmp:
        for case, (extra, participants, seed) in CASES.items():
            path = Path(tmp) / f"{case}.toml"
            path.write_text(base + extra)
            proto = load_protocol(path)
            folder = Path(tmp) / case
            simulate_to_dir(proto, folder, participants=participants, repetitions=1,
                            seed=seed, jobs=jobs, show_progress=False)
            out[case] = {p.name: [hashlib.sha256(p.read_bytes()).hexdigest(), content_hash(p)]
                         for p in sorted(folder.iterdir()) if p.name != "protocol.toml"}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", type=Path, help="write the hashes to this JSON file")
    group.add_argument("--check", type=Path, help="compare with the hashes in this JSON file")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    now = hashes(args.jobs)
    if args.write:
        args.write.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"wrote {sum(len(v) for v in now.values())} hashes to {args.write}")
        return 0
    ref = json.loads(args.check.read_text())
    bad = 0
    for case, files in ref.items():
        got = now.get(case, {})
        names = sorted(files.keys() | got.keys())
        content = [n for n in names if n not in files or n not in got
                   or files[n][1] != got[n][1]]
        raw = [n for n in names if n not in files or n not in got or files[n][0] != got[n][0]]
        bad += len(content)
        print(f"{case}: {len(files)} files, {len(content)} differ in content, {len(raw)} in bytes"
              + (f" (e.g. {', '.join(content[:4])})" if content else ""))
    return 1 if bad else 0

if __name__ == "__main__":
    sys.exit(main())
