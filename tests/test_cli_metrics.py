"""``trialstats metrics`` end to end: every file accounted for, exit codes, reproducible output."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from logmaker import lap_log, offset_points, sidecar, write_trial

import trialstats.table
from trialstats.cli import main
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.table import metrics_table

STUDY = load_protocol(bundled_protocol_path())
ROUTE = Route.from_protocol(STUDY)
COLUMNS = ["file", "participant", "method", "delay_ms", "repetition", "D2C", "TCT", "SE",
           "avg_speed_kmh", "max_offroad_s", "rollover", "valid", "exclusion", "message"]


def make_folder(folder: Path) -> Path:
    """A logs folder with good trials in every format and one of every kind of bad file."""
    good = lap_log(ROUTE, speed_mps=10.0, offset=0.5)
    write_trial(folder, "p01_dc_200_r1", good, sidecar(), "parquet")
    write_trial(folder, "p01_dc_0_r1", good, sidecar(delay_ms="0"), "csv")
    write_trial(folder, "p02_ptgc_400_r2", good,
                sidecar("P02", "PTGC", 400.0, 2), "csv.gz")
    slow = lap_log(ROUTE, speed_mps=4.0)
    write_trial(folder, "p02_dc_600_r1", slow, sidecar("P02", "DC", 600), "parquet")
    write_trial(folder, "p03_unfinished", lap_log(ROUTE, extra_s=-100.0),
                sidecar("P03", "ePTGC", 800), "parquet")
    write_trial(folder, "bad_level", good, sidecar(method="MPC"), "parquet")
    write_trial(folder, "no_sidecar", good, None, "parquet")
    write_trial(folder, "no_steer", good.drop(columns="steer"), sidecar(), "csv")
    back = good.copy()
    back.loc[7, "t"] = 0.0
    write_trial(folder, "t_back", back, sidecar(), "csv")
    (folder / "not_gzip.csv.gz").write_text("t,x,y,steer\n")
    (folder / "not_gzip.json").write_text('{"participant": 1}')
    (folder / "empty.csv").write_bytes(b"")
    (folder / "empty.json").write_text("{}")
    (folder / "orphan.json").write_text("{}")
    (folder / "README.txt").write_text("notes")
    shutil.copy(bundled_protocol_path(), folder / "protocol.toml")
    return folder


def test_metrics_command(tmp_path: Path, capsys) -> None:
    logs = make_folder(tmp_path / "logs")
    out = tmp_path / "out" / "metrics.csv"
    assert main(["metrics", str(logs), "-o", str(out)]) == 0
    table = pd.read_csv(out, dtype=str, keep_default_na=False)
    assert list(table.columns) == COLUMNS
    files = list(table["file"])
    assert files == sorted(files)
    expected_files = {p.name for p in logs.iterdir()} - {"protocol.toml"}
    # every file shows up: trials by name, sidecars of trials through their trial's row
    shown = set(files) | {f.rsplit(".", 1)[0].removesuffix(".csv") + ".json" for f in files}
    assert expected_files <= shown
    by = table.set_index("file")
    assert by.loc["p01_dc_200_r1.parquet", "valid"] == "True"
    assert by.loc["p01_dc_0_r1.csv", "delay_ms"] == "0"
    assert by.loc["p02_ptgc_400_r2.csv.gz", "delay_ms"] == "400"
    assert float(by.loc["p01_dc_200_r1.parquet", "D2C"]) == pytest.approx(0.5 * ROUTE.length,
                                                                          rel=1e-3)
    assert by.loc["p02_dc_600_r1.parquet", "exclusion"] == "slow"
    assert by.loc["p03_unfinished.parquet", "exclusion"] == "unfinished"
    assert by.loc["p03_unfinished.parquet", "TCT"] == ""
    errors = by[by["exclusion"] == "error"]["message"].to_dict()
    assert set(errors) == {"bad_level.parquet", "no_sidecar.parquet", "no_steer.csv",
                           "t_back.csv", "not_gzip.csv.gz", "empty.csv", "orphan.json",
                           "README.txt"}
    assert "level 'MPC' is not in the protocol" in errors["bad_level.parquet"]
    assert "no_sidecar.json: no sidecar" in errors["no_sidecar.parquet"]
    assert "missing required column 'steer'" in errors["no_steer.csv"]
    assert "line 9: t goes back" in errors["t_back.csv"]
    assert "not a valid gzip file" in errors["not_gzip.csv.gz"]
    assert "empty file" in errors["empty.csv"]
    assert "sidecar without a trial log" in errors["orphan.json"]
    # messages name files relative to the logs folder, one line each
    assert all(str(tmp_path) not in m and "\n" not in m for m in table["message"])
    err = capsys.readouterr().err
    assert f"{len(table)} files: 3 valid" in err


def test_strict_and_usage_errors(tmp_path: Path, capsys) -> None:
    logs = make_folder(tmp_path / "logs")
    out = tmp_path / "m.csv"
    assert main(["metrics", str(logs), "-o", str(out), "--strict"]) == 1
    assert out.is_file()  # the table is still written
    capsys.readouterr()
    assert main(["metrics", str(tmp_path / "nope"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such folder" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["metrics", str(empty), "-o", str(out)]) == 2
    assert "protocol.toml: no such protocol file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(bundled_protocol_path().read_text() + "\n[extra]\nx = 1\n")
    assert main(["metrics", str(logs), "--protocol", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'extra'" in err
    with pytest.raises(SystemExit) as exc:
        main(["metrics", str(logs)])
    assert exc.value.code == 2
    capsys.readouterr()
    assert main(["metrics", str(logs), "-o", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["metrics", str(logs), "-o", str(blocker / "m.csv")]) == 2
    err = capsys.readouterr().err  # refused before the metrics are computed
    assert err.count("\n") == 1 and "cannot be created" in err and "not a folder" in err


def test_output_is_reproducible_and_independent_of_workers(tmp_path: Path, monkeypatch) -> None:
    logs = make_folder(tmp_path / "logs")
    rng = np.random.default_rng(7)
    for i in range(6):
        log = lap_log(ROUTE, speed_mps=8.0 + i)
        s = log["t"].to_numpy() * (8.0 + i)
        x, y = offset_points(ROUTE, s, rng.normal(0, 1.0, len(s)))
        write_trial(logs, f"rand_{i}", log.assign(x=x, y=y), sidecar(repetition=i % 3 + 1))
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    assert main(["metrics", str(logs), "-o", str(a), "--jobs", "1"]) == 0
    monkeypatch.setattr(trialstats.table, "PARALLEL_MIN_FILES", 2)
    assert main(["metrics", str(logs), "-o", str(b), "--jobs", "2"]) == 0
    moved = tmp_path / "elsewhere" / "logs"
    shutil.copytree(logs, moved)
    assert main(["metrics", str(moved), "-o", str(c)]) == 0
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()


def test_metrics_table_dtypes(tmp_path: Path) -> None:
    logs = make_folder(tmp_path / "logs")
    table = metrics_table(logs, protocol=STUDY)
    assert list(table.columns) == COLUMNS
    assert str(table["delay_ms"].dtype) == "Int64"
    assert table["valid"].dtype == bool
    assert str(table["rollover"].dtype) == "boolean"
    assert table["D2C"].dtype == np.float64
    valid = table[table["valid"]]
    assert set(valid["method"]) == {"DC", "PTGC"}


def test_extra_sidecar_keys_become_sorted_columns(tmp_path: Path) -> None:
    good = lap_log(ROUTE)
    write_trial(tmp_path, "a", good, sidecar(weather="wet", order=3))
    write_trial(tmp_path, "b", good, sidecar(participant="P02", order=1))
    table = metrics_table(tmp_path, protocol=STUDY)
    assert list(table.columns[:7]) == ["file", "participant", "method", "delay_ms",
                                       "repetition", "order", "weather"]
    assert table["weather"].isna().iloc[1]


def test_gzip_csv_and_parquet_give_the_same_metrics(tmp_path: Path) -> None:
    log = lap_log(ROUTE, offset=lambda s: np.sin(s / 9.0))
    write_trial(tmp_path, "a", log, sidecar(), "parquet")
    write_trial(tmp_path, "b", log, sidecar(), "csv")
    with gzip.open(tmp_path / "c.csv.gz", "wt") as fh:
        log.to_csv(fh, index=False)
    (tmp_path / "c.json").write_text((tmp_path / "a.json").read_text())
    table = metrics_table(tmp_path, protocol=STUDY)
    for col in ("D2C", "TCT", "SE", "avg_speed_kmh"):
        assert table[col].iloc[0] == pytest.approx(table[col].iloc[1], rel=1e-12)
        assert table[col].iloc[0] == pytest.approx(table[col].iloc[2], rel=1e-12)


def test_files_sharing_a_sidecar_and_duplicate_trials(tmp_path: Path) -> None:
    good = lap_log(ROUTE)
    write_trial(tmp_path, "a", good, sidecar(), "parquet")
    write_trial(tmp_path, "a", good, sidecar(), "csv")
    write_trial(tmp_path, "b", good, sidecar("P02", "DC", 400, 2), "parquet")
    write_trial(tmp_path, "b_copy", good, sidecar("P02", "DC", "400", 2), "parquet")
    write_trial(tmp_path, "c", good, sidecar("P02", "DC", 400, 3), "parquet")
    table = metrics_table(tmp_path, protocol=STUDY).set_index("file")
    assert list(table["exclusion"]) == ["error", "error", "error", "error", ""]
    assert "several trial logs share the sidecar a.json (a.csv, a.parquet)" in \
        table.loc["a.csv", "message"]
    assert "the same trial (participant=P02, method=DC, delay_ms=400, repetition=2) as " \
        "b_copy.parquet" in table.loc["b.parquet", "message"]
    assert table.loc["c.parquet", "valid"]


def test_sidecar_keys_named_like_table_columns_are_kept(tmp_path: Path) -> None:
    write_trial(tmp_path, "a", lap_log(ROUTE), sidecar(valid="yes", D2C=3))
    table = metrics_table(tmp_path, protocol=STUDY)
    assert table["sidecar_valid"].iloc[0] == "yes" and table["sidecar_D2C"].iloc[0] == 3
    assert bool(table["valid"].iloc[0])


def test_an_unforeseen_failure_is_an_error_row(tmp_path: Path, monkeypatch) -> None:
    write_trial(tmp_path, "a", lap_log(ROUTE), sidecar())
    write_trial(tmp_path, "b", lap_log(ROUTE), sidecar(repetition=2))

    def boom(*args, **kwargs):
        raise FloatingPointError("overflow in something")

    monkeypatch.setattr(trialstats.table, "base_metrics", boom)
    table = metrics_table(tmp_path, protocol=STUDY)
    assert list(table["exclusion"]) == ["error", "error"]
    assert table["message"].iloc[0] == ("a.parquet: cannot analyze (FloatingPointError: "
                                        "overflow in something)")

