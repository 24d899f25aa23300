"""Hostile input (issue 12): no silent losses, no tracebacks, no absurd numbers marked valid.

One test per case of the issue; each builds its own input and states the answer from the
construction (a row the file must get, an exit code, a bound on a message's length).
"""

from __future__ import annotations

import gzip
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from logmaker import lap_log, sidecar, write_trial

from trialstats.cli import main
from trialstats.errors import InputError, UsageError
from trialstats.logs import read_log_arrays, read_sidecar
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.table import metrics_table


def _communicate(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """``proc.communicate`` that kills the child if it does not end in time (a child that
    missed its signal would otherwise go on, e.g. drawing figures, after the test failed)."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise


def _sigint_default() -> None:
    """In a child about to receive SIGINT: the default disposition. A shell starts background
    jobs with SIGINT ignored, and a Python started so installs no KeyboardInterrupt handler,
    so these tests failed whenever pytest itself ran in the background."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)

STUDY = load_protocol(bundled_protocol_path())
ROUTE = Route.from_protocol(STUDY)
GOOD = lap_log(ROUTE, speed_mps=10.0, offset=0.5)


def _logs(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(bundled_protocol_path(), folder / "protocol.toml")
    return folder


def _row(table: pd.DataFrame, file: str) -> pd.Series:
    rows = table[table["file"] == file]
    assert len(rows) == 1, (file, list(table["file"]))
    return rows.iloc[0]


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- 1. silent loss: symlinked sub-folders ------------------------------------------------------
def test_trials_in_a_symlinked_subfolder_are_read(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    elsewhere = tmp_path / "elsewhere"
    write_trial(elsewhere, "p02_dc_200_r1", GOOD, sidecar("P02"), "csv")
    write_trial(logs, "p01_dc_200_r1", GOOD, sidecar("P01"), "csv")
    (logs / "linked").symlink_to(elsewhere, target_is_directory=True)
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    assert list(table["file"]) == ["linked/p02_dc_200_r1.csv", "p01_dc_200_r1.csv"]
    assert table["valid"].all()


def test_a_symlink_cycle_is_walked_once_and_reported(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    write_trial(logs / "sub", "p01_dc_200_r1", GOOD, sidecar("P01"), "csv")
    (logs / "sub" / "loop").symlink_to(logs, target_is_directory=True)
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    assert list(table["file"]) == ["sub/loop", "sub/p01_dc_200_r1.csv"]
    loop = _row(table, "sub/loop")
    assert loop["exclusion"] == "error" and "already" in loop["message"]
    assert bool(_row(table, "sub/p01_dc_200_r1.csv")["valid"])


def test_a_broken_symlink_gets_an_error_row(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    (logs / "gone.csv").symlink_to(tmp_path / "nowhere.csv")
    (logs / "gonedir").symlink_to(tmp_path / "nowhere", target_is_directory=True)
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    assert list(table["file"]) == ["gone.csv", "gonedir"]
    assert (table["exclusion"] == "error").all()


# -- 2. double counting: one normalisation of ids and levels ----------------------------------
def test_subject_1_and_text_1_are_the_same_trial(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, sidecar(1), "csv")
    write_trial(logs, "b", GOOD, sidecar("1"), "csv")
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    assert list(table["participant"]) == ["1", "1"]
    assert (table["exclusion"] == "error").all()
    assert "the same trial" in _row(table, "a.csv")["message"]


@pytest.mark.parametrize("key,value", [("participant", " P01"), ("participant", "P01 "),
                                       ("method", "DC "), ("delay_ms", " 200"),
                                       ("repetition", "1 ")])
def test_surrounding_whitespace_is_an_error_naming_the_key(tmp_path: Path, key: str,
                                                           value: str) -> None:
    p = tmp_path / "t.json"
    p.write_text(json.dumps({**sidecar(), key: value}))
    with pytest.raises(InputError, match=f"key '{key}'.*whitespace"):
        read_sidecar(p, STUDY)


@pytest.mark.parametrize("key", ["participant", "repetition", "delay_ms", "extra"])
def test_a_sidecar_integer_beyond_64_bits_is_one_line(tmp_path: Path, key: str) -> None:
    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, None, "csv")
    (logs / "a.json").write_text(json.dumps({**sidecar(), key: 2 ** 64}))
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    row = _row(table, "a.csv")
    if key == "extra":  # an extra key is carried through (as text when it does not fit)
        assert bool(row["valid"]) and str(row["extra"]) == str(2 ** 64)
    else:
        assert row["exclusion"] == "error" and f"key '{key}'" in row["message"]


@pytest.mark.parametrize("text", ['{"participant": ' + "9" * 5000 + "}", "[" * 100_000])
def test_a_sidecar_json_python_cannot_hold_is_an_input_error(tmp_path: Path, text: str) -> None:
    p = tmp_path / "t.json"
    p.write_text(text)
    with pytest.raises(InputError, match="sidecar is not valid JSON") as info:
        read_sidecar(p, STUDY)
    assert len(str(info.value)) < 400


# -- 3. absurd values are not marked valid --------------------------------------------------
def _write(logs: Path, stem: str, log: pd.DataFrame, fmt: str = "csv") -> None:
    write_trial(logs, stem, log, sidecar(stem), fmt)


def test_a_position_glitch_is_implausible_naming_the_row(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    glitch = GOOD.copy()
    glitch.loc[40, "x"] = 9999.0
    _write(logs, "glitch", glitch)
    row = _row(metrics_table(logs, protocol=STUDY, jobs=1), "glitch.csv")
    assert not row["valid"] and row["exclusion"] == "implausible"
    assert "line 42" in row["message"] and "km/h" in row["message"]  # row 40 = line 42


def test_far_from_the_route_is_implausible(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    # the whole lap 60 m to the left: a plausible speed, but not on this route
    far = lap_log(ROUTE, speed_mps=10.0, offset=60.0)
    _write(logs, "far", far)
    row = _row(metrics_table(logs, protocol=STUDY, jobs=1), "far.csv")
    assert not row["valid"] and "implausible" in row["exclusion"].split(";")
    assert "m from the route (validity.max_offset_m = 50)" in row["message"]


def test_coordinates_scaled_by_1e298_are_never_valid(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    huge = GOOD.copy()
    huge[["x", "y"]] *= 1e298
    _write(logs, "huge", huge, "parquet")
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    row = _row(table, "huge.parquet")
    assert not row["valid"]
    assert "implausible" in row["exclusion"].split(";") or row["exclusion"] == "error"


def test_no_valid_trial_carries_a_non_finite_metric(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    fast = lap_log(ROUTE, speed_mps=60.0)  # 216 km/h: plausible, valid
    _write(logs, "fast", fast)
    _write(logs, "good", GOOD)
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    valid = table[table["valid"]]
    assert len(valid) == 2
    assert np.isfinite(valid[["D2C", "TCT", "SE", "avg_speed_kmh"]].to_numpy()).all()


def test_max_speed_is_a_protocol_setting(tmp_path: Path) -> None:
    text = bundled_protocol_path().read_text() + "\n"
    proto = tmp_path / "p.toml"
    proto.write_text(text.replace("[validity]", "[validity]\nmax_speed_kmh = 30.0", 1)
                     if "[validity]" in text else text + "[validity]\nmax_speed_kmh = 30.0\n")
    p = load_protocol(proto)
    assert p.validity.max_speed_kmh == 30.0 and p.validity.max_offset_m > 0
    logs = tmp_path / "logs"
    _write(logs, "good", GOOD)  # 36 km/h
    row = _row(metrics_table(logs, protocol=p, jobs=1), "good.csv")
    assert row["exclusion"] == "implausible"
    assert row["message"] == ("implausible: line 3: a jump of 0.5 m in 0.05 s (36 km/h; "
                              "validity.max_speed_kmh = 30)")


def test_a_metrics_csv_marking_inf_valid_is_refused_naming_the_line(tmp_path: Path) -> None:
    from trialstats.pipeline import read_metrics_csv

    csv = tmp_path / "m.csv"
    csv.write_text("participant,method,delay_ms,repetition,D2C,TCT,SE,valid,exclusion\n"
                   "P01,DC,200,1,1.0,60,2.0,True,\n"
                   "P01,DC,400,1,inf,60,2.0,True,\n")
    with pytest.raises(InputError, match=r"m.csv: line 3, column 'D2C'.*finite"):
        read_metrics_csv(csv, STUDY)
    csv.write_text(csv.read_text().replace("inf", "nan"))
    with pytest.raises(InputError, match=r"m.csv: line 3, column 'D2C'"):
        read_metrics_csv(csv, STUDY)


def test_the_statistics_name_the_file_of_a_non_finite_value() -> None:
    from trialstats.pipeline import protocol_analysis

    rng = np.random.default_rng(0)
    rows = []
    for subj in ["P1", "P2", "P3"]:
        for cell in [("DC", 0), *[(m, d) for m in ("DC", "PTGC", "ePTGC")
                                  for d in (200, 400, 600, 800, 1000)]]:
            rows.append({"file": f"{subj}_{cell[0]}_{cell[1]}.csv", "participant": subj,
                         "method": cell[0], "delay_ms": cell[1], "repetition": 1,
                         "D2C": rng.uniform(1, 2), "TCT": rng.uniform(50, 60),
                         "SE": rng.uniform(1, 2)})
    table = pd.DataFrame(rows)
    table.loc[5, "TCT"] = math.inf  # row 5: P1's sixth cell, DC at 1000 ms
    with pytest.raises(InputError, match=r"^P1_DC_1000.csv: TCT = inf in a valid trial"):
        protocol_analysis(table, STUDY)


def test_parquet_time_stored_as_a_timestamp_is_an_error_about_t(tmp_path: Path) -> None:
    log = GOOD.copy()
    log["t"] = pd.to_datetime(log["t"], unit="s")
    p = tmp_path / "ts.parquet"
    log.to_parquet(p, index=False)
    with pytest.raises(InputError, match=r"column 't'.*timestamp.*seconds"):
        read_log_arrays(p)


# -- 4. tracebacks ------------------------------------------------------------------------------
def test_analyze_with_an_unreadable_file_runs(tmp_path: Path, capsys) -> None:
    logs = _logs(tmp_path / "logs")
    for i, m in enumerate(["DC", "PTGC"]):
        write_trial(logs, f"t{i}", GOOD, sidecar(method=m), "csv")
    (logs / "gone.csv").symlink_to(tmp_path / "nowhere.csv")
    out = tmp_path / "out"
    code = main(["analyze", str(logs), "--out", str(out)])
    err = capsys.readouterr().err
    assert code in (0, 1) and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    inputs = {f["file"]: f for f in summary["inputs"]}
    assert inputs["gone.csv"]["sha256"] is None and inputs["gone.csv"]["unreadable"]
    table = pd.read_csv(out / "metrics.csv")
    assert set(table["file"]) <= set(inputs)
    assert _row(table, "gone.csv")["exclusion"] == "error"


@pytest.mark.parametrize("command", ["analyze", "metrics"])
def test_an_output_under_a_file_is_refused_before_any_work(tmp_path: Path, capsys,
                                                           command: str, monkeypatch) -> None:
    import trialstats.table

    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, sidecar(), "csv")
    blocker = tmp_path / "afile"
    blocker.write_text("x")

    def no_work(*args, **kwargs):
        raise AssertionError("the metrics step ran before the output was checked")

    monkeypatch.setattr(trialstats.table, "metrics_table", no_work)
    args = (["analyze", str(logs), "--out", str(blocker / "out")] if command == "analyze"
            else ["metrics", str(logs), "-o", str(blocker / "m.csv")])
    assert main(args) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "afile" in line and "not a folder" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_an_output_in_a_read_only_folder_is_refused(tmp_path: Path, capsys) -> None:
    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, sidecar(), "csv")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["analyze", str(logs), "--out", str(ro / "out")]) == 2
        assert "cannot write" in _one_line_error(capsys.readouterr().err)
    finally:
        ro.chmod(0o755)


def test_metrics_output_inside_the_logs_folder_is_refused(tmp_path: Path, capsys) -> None:
    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, sidecar(), "csv")
    assert main(["metrics", str(logs), "-o", str(logs / "sub" / "metrics.csv")]) == 2
    assert "inside the logs folder" in _one_line_error(capsys.readouterr().err)
    assert not (logs / "sub").exists()


def _protocol_with_route(tmp_path: Path, route: str) -> Path:
    text = bundled_protocol_path().read_text()
    start = text.index("[route]")
    end = text.index("\n[", start + 1)
    p = tmp_path / "p.toml"
    p.write_text(text[:start] + textwrap.dedent(route) + text[end:])
    return p


@pytest.mark.parametrize("points", ["x,y\n", "x,y\n1,2\n", "x,y\n1,2\n1,2\n1,2\n"])
def test_a_centreline_of_fewer_than_two_distinct_points_is_exit_2(tmp_path: Path, capsys,
                                                                  points: str) -> None:
    (tmp_path / "c.csv").write_text(points)
    proto = _protocol_with_route(tmp_path, '[route]\ncenterline_csv = "c.csv"\nwidth_m = 4.0\n')
    logs = _logs(tmp_path / "logs")
    write_trial(logs, "a", GOOD, sidecar(), "csv")
    assert main(["metrics", str(logs), "--protocol", str(proto), "-o",
                 str(tmp_path / "m.csv")]) == 2
    assert "c.csv" in _one_line_error(capsys.readouterr().err)


def test_a_route_longer_than_the_maximum_is_refused(tmp_path: Path, capsys) -> None:
    from trialstats.route import MAX_ROUTE_LENGTH_M

    proto = _protocol_with_route(tmp_path, """\
        [route]
        width_m = 4.0
        segments = [{straight = 1e15}]
        """)
    with pytest.raises(UsageError, match="longer than"):
        Route.from_protocol(load_protocol(proto))
    assert MAX_ROUTE_LENGTH_M >= 100_000  # a lab's longest test course fits


# -- 5. messages ------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["csv", "csv.gz"])
def test_a_file_of_nul_bytes_gives_a_short_message(tmp_path: Path, fmt: str) -> None:
    p = tmp_path / f"junk.{fmt}"
    junk = b"\0" * 200_000
    p.write_bytes(gzip.compress(junk) if fmt == "csv.gz" else junk)
    with pytest.raises(InputError) as info:
        read_log_arrays(p)
    assert len(str(info.value)) < 300 and "\0" not in str(info.value)
    assert "binary" in str(info.value)


def test_a_wide_header_is_quoted_in_part(tmp_path: Path) -> None:
    p = tmp_path / "wide.csv"
    p.write_text(",".join(f"column_{i}" for i in range(5000)) + "\n" + ",".join(["1"] * 5000))
    with pytest.raises(InputError, match="missing required column 't'") as info:
        read_log_arrays(p)
    assert len(str(info.value)) < 400


def test_a_gzip_bomb_is_refused_with_bounded_memory(tmp_path: Path) -> None:
    import tracemalloc

    p = tmp_path / "bomb.csv.gz"
    member = gzip.compress(b"\0" * (1 << 20))  # 1 MiB of NULs in about 1 KiB
    p.write_bytes(member * 512)  # a gzip stream of 512 members: 512 MiB inside, 0.5 MiB here
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match="binary") as info:
            read_log_arrays(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(str(info.value)) < 300
    assert peak < 10 * 2 ** 20  # what the reader allocated: far below the 512 MiB inside


@pytest.mark.parametrize("junk", ["nul", "wide"])
@pytest.mark.parametrize("command", ["anova", "power", "analyze"])
def test_a_junk_table_gives_a_short_message(tmp_path: Path, capsys, junk: str,
                                            command: str) -> None:
    p = tmp_path / "t.csv"
    if junk == "nul":
        p.write_bytes(b"\0" * 200_000)
    else:
        p.write_text(",".join(f"c{i}" for i in range(5000)) + "\n" + ",".join(["1"] * 5000))
    proto = str(bundled_protocol_path())
    args = {"anova": ["anova", str(p), "--dv", "D2C", "--subject", "participant", "--within",
                      "method", "-o", str(tmp_path / "o.csv")],
            "power": ["power", "--protocol", proto, "--pilot", str(p), "-o",
                      str(tmp_path / "p.csv")],
            "analyze": ["analyze", str(p), "--protocol", proto, "--out", str(tmp_path / "r")]}
    assert main(args[command]) in (1, 2)
    line = _one_line_error(capsys.readouterr().err)
    assert len(line) < 500 and "\0" not in line
    if junk == "nul":
        assert "binary data" in line


def test_simulate_out_under_a_file_is_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "afile").write_text("x")
    assert main(["simulate", "--out", str(tmp_path / "afile" / "sim"), "--participants", "1",
                 "--repetitions", "1"]) == 2
    assert "not a folder" in _one_line_error(capsys.readouterr().err)


def test_csv_line_numbers_count_blank_lines(tmp_path: Path) -> None:
    p = tmp_path / "blank.csv"
    p.write_text("t,x,y,steer\n0,0,0,0\n\n\n0.1,1,0,0\n\n0.2,abc,0,0\n")
    with pytest.raises(InputError, match="line 7: column 'x'"):
        read_log_arrays(p)


def test_metrics_csv_line_numbers_count_blank_lines(tmp_path: Path) -> None:
    from trialstats.pipeline import read_metrics_csv

    csv = tmp_path / "m.csv"
    csv.write_text("participant,method,delay_ms,repetition,D2C,TCT,SE\n"
                   "P01,DC,200,1,1.0,60,2.0\n\n\n"
                   "P01,XX,400,1,1.0,60,2.0\n")
    with pytest.raises(InputError, match=r"line 5, column 'method'"):
        read_metrics_csv(csv, STUDY)


def test_no_numpy_warning_reaches_stderr(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "logs")
    huge = GOOD.copy()
    huge[["x", "y"]] *= 1e298
    _write(logs, "huge", huge, "parquet")
    _write(logs, "good", GOOD)
    zero = GOOD.copy()
    zero["steer"] = 0.0
    zero["x"] = zero["x"].iloc[0]
    _write(logs, "still", zero)
    res = subprocess.run([sys.executable, "-m", "trialstats.cli", "metrics", str(logs), "-o",
                          str(tmp_path / "m.csv")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "Warning" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


# -- 6. signals -------------------------------------------------------------------------------
def test_sigterm_cleans_up_like_sigint(tmp_path: Path) -> None:
    """``analyze`` killed by SIGTERM while building leaves no hidden ``.building`` folder."""
    logs = _logs(tmp_path / "logs")
    for i, m in enumerate(["DC", "PTGC", "ePTGC"]):
        write_trial(logs, f"t{i}", GOOD, sidecar(method=m), "csv")
    script = textwrap.dedent(f"""\
        import os, signal, sys, time
        import trialstats.pipeline as pipeline
        def slow_figures(*a, **k):
            sys.stdout.write("building\\n"); sys.stdout.flush()
            time.sleep(60)
        pipeline.FigureDrawer.finish = slow_figures
        from trialstats.cli import main
        sys.exit(main(["analyze", {str(logs)!r}, "--out", {str(tmp_path / "out")!r}]))
        """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    assert proc.stdout.readline().strip() == "building"
    assert any(p.name.startswith(".out.building") for p in tmp_path.iterdir())
    proc.send_signal(signal.SIGTERM)
    _, err = _communicate(proc, 60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_plotting_stops_the_run(tmp_path: Path, sig: int) -> None:
    """Ctrl-C (or SIGTERM) while matplotlib draws and saves figures ends the run at once with
    the documented status and no half-built folder (the issue saw it swallowed at times)."""
    logs = _logs(tmp_path / "logs")
    for i, m in enumerate(["DC", "PTGC", "ePTGC"]):
        write_trial(logs, f"t{i}", GOOD, sidecar(method=m), "csv")
    script = textwrap.dedent(f"""\
        import sys
        import trialstats.pipeline as pipeline
        from trialstats.figures import route_figure, save_figure
        from trialstats.protocol import bundled_protocol_path, load_protocol
        from trialstats.route import Route
        route = Route.from_protocol(load_protocol(bundled_protocol_path()))
        def plotting(drawer):
            sys.stdout.write("plotting\\n"); sys.stdout.flush()
            drawer.folder.mkdir(parents=True, exist_ok=True)
            for i in range(10_000):
                save_figure(route_figure(route), drawer.folder, f"route{{i}}")
        pipeline.FigureDrawer.finish = plotting
        from trialstats.cli import main
        sys.exit(main(["analyze", {str(logs)!r}, "--out", {str(tmp_path / "out")!r}]))
        """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    assert proc.stdout.readline().strip() == "plotting"
    import time

    time.sleep(1.0)  # inside matplotlib's drawing and saving
    proc.send_signal(sig)
    _, err = _communicate(proc, 60)
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), err
    assert "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.slow
def test_sigterm_while_figure_workers_draw_ends_them_too(tmp_path: Path) -> None:
    """SIGTERM while the forked figure workers draw: the run ends with 143, no half-built
    folder, and no worker is left behind."""
    logs = _logs(tmp_path / "logs")
    for i, m in enumerate(["DC", "PTGC", "ePTGC"]):
        write_trial(logs, f"t{i}", GOOD, sidecar(method=m), "csv")
    script = textwrap.dedent(f"""\
        import os, sys, time
        import trialstats.figures.report as report
        def slow_draw(job):
            sys.stdout.write(f"drawing {{os.getpid()}}\\n"); sys.stdout.flush()
            time.sleep(60)
        report.FigureJob.draw = slow_draw
        from trialstats.cli import main
        sys.exit(main(["analyze", {str(logs)!r}, "--out", {str(tmp_path / "out")!r},
                       "--jobs", "2"]))
        """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    line = proc.stdout.readline().split()
    assert line[0] == "drawing"
    worker = int(line[1])
    assert worker != proc.pid
    proc.send_signal(signal.SIGTERM)
    _, err = _communicate(proc, 60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    import time

    for _ in range(50):  # the worker is ended by the run's clean-up, not left sleeping
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail(f"figure worker {worker} still running")


def test_an_implausible_row_stays_excluded_when_validity_is_applied_again(tmp_path: Path) -> None:
    """The samples that made a trial implausible are not in the table: re-applying other
    thresholds (apply_validity, a metrics CSV read back) keeps the reason and its message."""
    from trialstats.pipeline import read_metrics_csv
    from trialstats.table import table_to_csv
    from trialstats.validity import apply_validity

    logs = _logs(tmp_path / "logs")
    glitch = GOOD.copy()
    glitch.loc[40, "x"] = 9999.0
    _write(logs, "glitch", glitch)
    _write(logs, "good", GOOD)
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    again = apply_validity(table, STUDY.validity)
    assert again["valid"].tolist() == [False, True]
    assert again.loc[0, "exclusion"] == "implausible"
    assert again.loc[0, "message"] == table.loc[0, "message"]
    csv = tmp_path / "metrics.csv"
    csv.write_text(table_to_csv(table.drop(columns=["valid"])))
    back = read_metrics_csv(csv, STUDY)
    assert back["valid"].tolist() == [False, True]
    assert back.loc[0, "exclusion"] == "implausible"


@pytest.mark.slow
def test_sigterm_ends_the_simulators_workers_at_once(tmp_path: Path) -> None:
    """SIGTERM reaches only the main process: it ends its worker processes instead of waiting
    for them to simulate everything, then cleans up (exit 143, no hidden folder)."""
    import time

    out = tmp_path / "sim"
    proc = subprocess.Popen([sys.executable, "-m", "trialstats.cli", "simulate", "--out",
                             str(out), "--participants", "9", "--repetitions", "3", "--jobs",
                             "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    deadline = time.monotonic() + 60
    while not any(p.name.startswith(".sim.building") for p in tmp_path.iterdir()):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    time.sleep(1.0)  # the workers are simulating (the whole study takes minutes)
    proc.send_signal(signal.SIGTERM)
    sent = time.monotonic()
    _, err = _communicate(proc, 120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert time.monotonic() - sent < 15
    assert "Traceback" not in err and not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []


_CALLBACK_SCRIPT = textwrap.dedent("""\
    import os, signal, sys, time, weakref
    import trialstats.cli as cli
    import trialstats.commands.analyze as analyze
    if sys.argv[1] == "without":
        cli._redeliver = sys.__unraisablehook__  # what Python does by itself
    class Thing:
        pass
    def callback(ref):  # matplotlib and the import system run many such callbacks
        os.kill(os.getpid(), signal.{sig})  # the handler runs here, inside the callback
        for _ in range(1000):
            pass
    def run(args):
        thing = Thing()
        ref = weakref.ref(thing, callback)
        del thing
        for _ in range(50):
            time.sleep(0.1)
        print("not interrupted")
        return 0
    analyze.run = run
    sys.exit(cli.main(["analyze", "x"]))
    """)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_inside_a_weakref_callback_is_not_swallowed(sig: str) -> None:
    """The cause of Ctrl-C "swallowed during plotting": Python drops (prints) an exception
    raised inside a weakref callback or ``__del__``, so a signal whose handler ran there was
    lost and the run went on. The CLI delivers it again."""
    script = _CALLBACK_SCRIPT.replace("{sig}", sig)
    without = subprocess.run([sys.executable, "-c", script, "without"], capture_output=True,
                             text=True, timeout=120, preexec_fn=_sigint_default)
    assert without.returncode == 0 and "not interrupted" in without.stdout  # the bug
    res = subprocess.run([sys.executable, "-c", script, "with"], capture_output=True,
                         text=True, timeout=120, preexec_fn=_sigint_default)
    assert res.returncode == (130 if sig == "SIGINT" else 143), res.stderr
    assert "not interrupted" not in res.stdout and "Traceback" not in res.stderr
