"""``trialstats analyze`` on the command line: options, exit codes, one-line errors, streams."""

from __future__ import annotations

import subprocess
import sys

import pytest
from test_pipeline import make_metrics_csv, write_protocol

from trialstats.cli import main


def _one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_help_describes_every_option(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["analyze", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for word in ("INPUT", "--protocol", "--out", "metrics CSV", "reports/"):
        assert word in text


@pytest.mark.parametrize("argv_tail, message", [
    (["missing_dir"], "no such folder or file"),
    (["{csv}"], "needs --protocol"),
    (["{csv}", "--protocol", "nope.toml"], "nope.toml: no such protocol file"),
    (["{empty}"], "protocol.toml: no such protocol file (give one with --protocol FILE)"),
    (["{csv}", "--protocol", "{proto}", "--out", "{keep}"], "not a trialstats report"),
])
def test_usage_errors_exit_2_with_one_line(tmp_path, capsys, monkeypatch, argv_tail,
                                           message) -> None:
    monkeypatch.chdir(tmp_path)
    make_metrics_csv(tmp_path / "m.csv", n_subjects=3, repetitions=1)
    proto = write_protocol(tmp_path / "p")
    (tmp_path / "empty").mkdir()
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("mine")
    names = {"csv": "m.csv", "proto": str(proto), "empty": "empty", "keep": "keep"}
    argv = ["analyze", *(a.format(**names) for a in argv_tail)]
    assert main(argv) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert line.startswith("trialstats analyze: error: ") and message in line
    assert (tmp_path / "keep" / "notes.txt").read_text() == "mine"
    assert not (tmp_path / "reports").exists()


def test_bad_table_exits_1_naming_file_line_and_column(tmp_path, capsys) -> None:
    table = make_metrics_csv(tmp_path / "m.csv", n_subjects=3, repetitions=1)
    table = table.astype({"method": object})
    table.loc[7, "method"] = "Autopilot"
    table.to_csv(tmp_path / "m.csv", index=False)
    code = main(["analyze", str(tmp_path / "m.csv"), "--protocol",
                 str(write_protocol(tmp_path / "p")), "--out", str(tmp_path / "out")])
    assert code == 1
    line = _one_line_error(capsys.readouterr().err)
    assert "m.csv: line 9, column 'method': 'Autopilot' is not a level" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # an end-to-end run of seconds: python -m pytest -m slow
def test_run_writes_the_report_summary_on_stdout_progress_on_stderr(tmp_path) -> None:
    make_metrics_csv(tmp_path / "m.csv", n_subjects=4, repetitions=2)
    proto = write_protocol(tmp_path / "p")
    proc = subprocess.run(
        [sys.executable, "-m", "trialstats.cli", "analyze", "m.csv", "--protocol", str(proto)],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "reports" / "report.pdf").is_file()  # --out defaults to reports/
    out_lines = proc.stdout.strip().splitlines()
    assert len(out_lines) == 1 and out_lines[0].startswith("reports: 80 files, 78 valid")
    assert "trialstats analyze: report" in proc.stderr and "Traceback" not in proc.stderr
    # a second run replaces the report it made before, as a whole
    (tmp_path / "reports" / "stale.txt").write_text("left from before")
    assert main(["analyze", str(tmp_path / "m.csv"), "--protocol", str(proto), "--out",
                 str(tmp_path / "reports")]) == 0
    assert not (tmp_path / "reports" / "stale.txt").exists()
    assert (tmp_path / "reports" / "report.pdf").is_file()


def test_data_too_thin_exits_1_but_writes_the_accounting(tmp_path, capsys) -> None:
    table = make_metrics_csv(tmp_path / "m.csv", n_subjects=2, repetitions=1)
    table.loc[(table["participant"] == "P02") & (table["delay_ms"] == 600), "valid"] = False
    table.to_csv(tmp_path / "m.csv", index=False)
    code = main(["analyze", str(tmp_path / "m.csv"), "--protocol",
                 str(write_protocol(tmp_path / "p")), "--out", str(tmp_path / "out")])
    assert code == 1
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and err.splitlines()[-1] == errors[0] and "Traceback" not in err
    assert "cannot run the analysis" in errors[0] and "report.pdf" in errors[0]
    assert (tmp_path / "out" / "report.pdf").is_file()


@pytest.mark.parametrize("preset", [None, "3"])
def test_the_program_runs_with_one_blas_thread_unless_told_and_keeps_the_status(
        tmp_path, preset) -> None:
    """``trialstats`` (cli.console) sets OPENBLAS_NUM_THREADS=1 before numpy is imported,
    leaves a user's value alone, and exits with the command's status."""
    import os

    code = ("import os, sys\n"
            "import trialstats.cli as cli\n"
            "sys.argv = ['trialstats', 'analyze', sys.argv[1]]\n"
            "try:\n"
            "    cli.console()\n"
            "except SystemExit as exc:\n"
            "    print(exc.code, os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "missing")],
                          capture_output=True, text=True, env=env, timeout=120, check=False)
    assert proc.stdout.split() == ["2", preset or "1"], proc.stderr
