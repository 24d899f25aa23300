"""The scratch space (``$TMPDIR``): a folder or disk the machine cannot give is a one-line usage
error naming what failed and TMPDIR, never a traceback, and the outputs are not half-written."""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from logmaker import lap_log, sidecar, write_trial

import trialstats.table
from trialstats._scratch import scratch_folder
from trialstats.cli import main
from trialstats.errors import UsageError
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route

STUDY = load_protocol(bundled_protocol_path())


def _logs(folder: Path) -> Path:
    good = lap_log(Route.from_protocol(STUDY), speed_mps=10.0, offset=0.5)
    write_trial(folder, "p01_dc_200_r1", good, sidecar(), "parquet")
    write_trial(folder, "p02_dc_200_r1", good, sidecar("P02"), "csv")
    (folder / "protocol.toml").write_bytes(bundled_protocol_path().read_bytes())
    return folder


def _run(args: list[str], tmpdir: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "TMPDIR": tmpdir}
    return subprocess.run([sys.executable, "-m", "trialstats.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def _one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def logs(tmp_path) -> Path:
    return _logs(tmp_path / "logs")


@pytest.mark.parametrize("kind", ["missing", "a file"])
def test_an_unusable_tmpdir_stops_metrics_and_analyze_with_one_line(tmp_path, logs,
                                                                    kind) -> None:
    bad = tmp_path / "no" / "such" if kind == "missing" else tmp_path / "plain.txt"
    if kind == "a file":
        bad.write_text("not a folder")
    out = tmp_path / "out"
    out.mkdir()
    for args in (["metrics", str(logs), "-o", str(out / "m.csv")],
                 ["metrics", str(logs), "-o", str(out / "m.parquet")],
                 ["analyze", str(logs), "--out", str(out / "report")]):
        proc = _run(args, str(bad), tmp_path)
        assert proc.returncode == 2, proc.stderr
        line = _one_line(proc.stderr)
        why = "does not exist" if kind == "missing" else "is not a folder"
        assert f"TMPDIR={bad} {why}" in line and "unset it" in line
        assert list(out.iterdir()) == []  # nothing written, nothing half-written


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_tmpdir_is_named(tmp_path, logs) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = _run(["metrics", str(logs), "-o", str(tmp_path / "m.csv")], str(ro), tmp_path)
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 2
    assert f"TMPDIR={ro} is not writable" in _one_line(proc.stderr)
    assert not (tmp_path / "m.csv").exists()


def test_a_full_disk_under_the_row_spool_is_one_line_and_writes_nothing(
        tmp_path, logs, monkeypatch, capsys) -> None:
    """/dev/full: every write fails with ENOSPC, as on a full disk."""
    def full(*args, **kwargs):
        return open("/dev/full", "w+b")  # closed by the spool

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    monkeypatch.setattr(tempfile, "TemporaryFile", full)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["metrics", str(logs), "-o", str(out / "m.csv")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("trialstats metrics: error: the temporary file of metrics rows in ")
    assert "(No space left on device)" in line and "set TMPDIR" in line
    assert list(out.iterdir()) == []


def test_a_failing_trial_key_database_is_one_line_and_writes_nothing(
        tmp_path, logs, monkeypatch, capsys) -> None:
    """SQLite's own "database or disk is full" (SQLITE_FULL), from a database allowed one
    page: what a full disk gives."""
    connect = sqlite3.connect

    def tiny(*args, **kwargs):
        db = connect(*args, **kwargs)
        db.execute("PRAGMA max_page_count = 1")
        return db

    monkeypatch.setattr(sqlite3, "connect", tiny)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["metrics", str(logs), "-o", str(out / "m.parquet")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "the temporary SQLite database of trial keys in " in line
    assert "(database or disk is full)" in line and "set TMPDIR" in line
    assert list(out.iterdir()) == []


def test_a_bug_in_the_ledger_is_not_blamed_on_the_machine() -> None:
    with trialstats.table._Ledger() as ledger, pytest.raises(sqlite3.OperationalError):
        # a malformed statement is OperationalError too, but raised outside the guarded
        # methods: only what the ledger does is translated
        ledger.db.execute("SELEC 1")
    with trialstats.table._Ledger() as ledger, pytest.raises(sqlite3.ProgrammingError):
        with ledger._machine_errors():
            ledger.db.execute("SELECT ?", (1, 2))  # wrong number of bindings: a bug


def test_a_figure_png_folder_that_fails_is_a_usage_error(monkeypatch, tmp_path) -> None:
    from trialstats.figures import draw

    def no_room(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "TemporaryDirectory", no_room)
    with pytest.raises(UsageError, match=r"figure's PNG in .* failed \(No space left"):
        draw.pdf_to_png(b"%PDF-1.4 /MediaBox [0 0 10 10]")


def test_the_scratch_folder_is_tmpdir_when_it_is_usable(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    assert scratch_folder() == str(tmp_path)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "gone"))
    with pytest.raises(UsageError, match="does not exist"):
        scratch_folder()


def test_an_unusable_tmpdir_stops_a_sweep_and_a_dask_cluster_before_they_start(
        tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("TMPDIR", str(tmp_path / "gone"))
    assert main(["simulate-sweep", "--set", "caution=0.5,1", "--seeds", "4:5", "--out",
                 str(tmp_path / "sweep")]) == 2
    assert "TMPDIR=" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "sweep").exists()
    pytest.importorskip("distributed")
    from trialstats.compute import Compute, map_ordered

    with pytest.raises(UsageError, match=r"TMPDIR=.* does not exist"):
        list(map_ordered(pow, [1, 2], context=2, compute=Compute("dask", 1)))


def test_a_figure_png_that_cannot_be_made_leaves_no_report_folder(tmp_path, monkeypatch,
                                                                  capsys) -> None:
    """analyze draws the figures (here in this process, -j 1) after the statistics: the
    scratch folder failing then is one line, and the output folder is not half-built."""
    from test_pipeline import make_metrics_csv, write_protocol

    def no_room(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    make_metrics_csv(tmp_path / "m.csv")
    proto = write_protocol(tmp_path / "proto")
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "TemporaryDirectory", no_room)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["analyze", str(tmp_path / "m.csv"), "--protocol", str(proto), "--out",
                 str(out / "report"), "-j", "1"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"the temporary folder of a figure's PNG in {tmp_path} failed" in line
    assert list(out.iterdir()) == []
