"""Out-of-core ``metrics`` (trialstats.table.write_metrics): a protocol whose measure needs other
trials' values (steering entropy's baseline alpha) is streamed in two passes over the spool and
gives the bytes of the in-memory table; the route's own files in the folder are no trials."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from logmaker import lap_log, offset_points, sidecar, write_trial
from test_cli_metrics import ROUTE

import trialstats.table
from trialstats.cli import main
from trialstats.compute import Compute
from trialstats.protocol import bundled_protocol_path, parse_protocol
from trialstats.table import metrics_table, table_to_csv, write_metrics

#: the study's protocol with steering entropy (alpha from the baseline DC / 0 ms) twice: over the
#: whole lap and over the curves only (two second-pass measures, each its own pools)
ENTROPY_TEXT = bundled_protocol_path().read_text(encoding="utf-8").replace(
    'SE = { transform = "none" }',
    'SE = { transform = "none" }\nsteering_entropy = {}\n'
    'SE_curves = { metric = "steering_entropy", roi = "curves" }')


def _entropy_folder(folder: Path) -> Path:
    """Subjects with and without baseline trials, an integer subject 1 beside the string "1"
    (two participants for alpha, one for the duplicate check), an invalid (too slow) baseline
    trial, a duplicated baseline trial, a trial too short for any prediction error, and a bad
    file: everything the second pass and the duplicate marks have to agree on."""
    rng = np.random.default_rng(11)
    trials = [("A", "DC", 0, 1, 1.0, 10.0), ("A", "DC", 0, 2, 1.5, 10.0),
              ("A", "PTGC", 400, 1, 4.0, 10.0), ("A", "ePTGC", 800, 1, 2.0, 10.0),
              ("B", "DC", 0, 1, 2.0, 10.0), ("B", "DC", 200, 1, 0.5, 10.0),
              ("C", "PTGC", 200, 1, 1.0, 10.0),  # C has no baseline trial
              ("D", "DC", 0, 1, 1.0, 3.0),  # D's only baseline trial is too slow: invalid
              ("D", "DC", 600, 1, 1.0, 10.0),
              (1, "DC", 0, 1, 3.0, 10.0), ("1", "PTGC", 600, 1, 1.0, 10.0),
              ("B", "DC", 0, 1, 0.2, 10.0)]  # the same trial as B's first: both are errors
    for i, (subj, method, delay, rep, sigma, speed) in enumerate(trials):
        log = lap_log(ROUTE, speed_mps=speed)
        t = log["t"].to_numpy()
        # a random walk of the steering angle: the prediction errors scale with sigma
        steer = np.cumsum(rng.normal(0.0, sigma, len(t)))
        s = t * speed
        x, y = offset_points(ROUTE, s, 0.3 * np.sin(s / 30.0))
        write_trial(folder / f"g{i % 3}", f"t{i:02d}_{subj}_{method}_{delay}",
                    log.assign(x=x, y=y, steer=steer), sidecar(subj, method, delay, rep))
    write_trial(folder, "short", lap_log(ROUTE).iloc[:3], sidecar("A", "DC", 0, 3))
    (folder / "broken.csv").write_text("t,x\n1,2\n")
    (folder / "protocol.toml").write_text(ENTROPY_TEXT)
    return folder


@pytest.fixture(scope="module")
def entropy_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    folder = _entropy_folder(tmp_path_factory.mktemp("entropy") / "logs")
    return folder, parse_protocol(ENTROPY_TEXT, str(folder / "protocol.toml"))


@pytest.mark.parametrize(("block", "chunk"), [(2, 1), (5, 3), (8192, None)])
def test_a_baseline_measure_is_streamed_to_the_bytes_of_the_table(
        entropy_logs, tmp_path, monkeypatch, block, chunk) -> None:
    logs, proto = entropy_logs

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("write_metrics built the table in memory")

    want = table_to_csv(metrics_table(logs, protocol=proto, jobs=1))
    monkeypatch.setattr(trialstats.table, "WRITE_BLOCK", block)
    monkeypatch.setattr(trialstats.table, "metrics_table", forbidden)
    monkeypatch.setattr(trialstats.measures.plan.MeasurePlan, "finish_rows", forbidden)
    out = tmp_path / "m.csv"
    counts = write_metrics(logs, proto, out, compute=Compute("local", 1, chunk_size=chunk))
    assert out.read_text(encoding="utf-8") == want
    table = pd.read_csv(out, keep_default_na=False, na_values=[""])
    assert counts == {"files": len(table), "valid": int(table["valid"].sum()),
                      "errors": int((table["exclusion"] == "error").sum())}


def test_the_streamed_entropy_is_the_closed_form_of_the_subjects_alpha(entropy_logs,
                                                                       tmp_path) -> None:
    """Independent of the code under test: alpha from numpy alone over the errors of the
    subject's valid baseline trials (second-order Taylor prediction on the 0.15 s grid), then
    the nine-bin entropy; the duplicated baseline trials (errors) and the slow one (invalid)
    must not count, the integer subject 1 is not the string "1"."""
    logs, proto = entropy_logs
    out = tmp_path / "m.csv"
    write_metrics(logs, proto, out, compute=Compute("local", 1, chunk_size=2))
    table = pd.read_csv(out, keep_default_na=False, na_values=[""]).set_index("file")

    def errors(rel: str) -> np.ndarray:
        log = pd.read_parquet(logs / rel)
        speed = float(log["speed"].iloc[0])
        log = log[log["t"] <= ROUTE.length / speed]  # cut at the finish
        grid = np.arange(log["t"].iloc[0], log["t"].iloc[-1] + 1e-9, 0.15)
        th = np.interp(grid, log["t"], log["steer"])
        return th[3:] - (2.5 * th[2:-1] - 2.0 * th[1:-2] + 0.5 * th[:-3])

    def entropy(err: np.ndarray, alpha: float) -> float:
        edges = alpha * np.array([-5, -2.5, -1, -0.5, 0.5, 1, 2.5, 5])
        p = np.bincount(np.searchsorted(edges, err), minlength=9) / len(err)
        p = p[p > 0]
        return float(-np.sum(p * np.log(p)) / np.log(9))

    alpha_a = float(np.percentile(np.abs(np.concatenate(
        [errors("g0/t00_A_DC_0.parquet"), errors("g1/t01_A_DC_0.parquet")])), 90))
    row = table.loc["g2/t02_A_PTGC_400.parquet"]
    assert row["steering_entropy"] == pytest.approx(
        entropy(errors("g2/t02_A_PTGC_400.parquet"), alpha_a), abs=0.02)
    # B's baseline trials are both duplicates (errors): B has no alpha
    assert "the same trial" in table.loc["g1/t04_B_DC_0.parquet", "message"]
    b = table.loc["g2/t05_B_DC_200.parquet"]
    assert math.isnan(b["steering_entropy"]) and bool(b["valid"])
    assert ("steering_entropy: no valid baseline trial (method = DC, delay_ms = 0) of "
            "participant B") in b["message"]
    # D's baseline trial is invalid (too slow)
    assert not bool(table.loc["g1/t07_D_DC_0.parquet", "valid"])
    assert "participant D to take alpha" in table.loc["g2/t08_D_DC_600.parquet", "message"]
    # the string "1" has no baseline trial; the integer 1 has one
    assert "participant 1 to take alpha" in table.loc["g1/t10_1_PTGC_600.parquet", "message"]
    assert not math.isnan(table.loc["g0/t09_1_DC_0.parquet", "steering_entropy"])
    assert table.loc["broken.csv", "exclusion"] == "error"


def test_the_entropy_table_is_the_same_on_two_workers_and_as_parquet(entropy_logs,
                                                                     tmp_path) -> None:
    logs, proto = entropy_logs
    one, two = tmp_path / "one.csv", tmp_path / "two.csv"
    assert main(["metrics", str(logs), "-o", str(one), "-j", "1"]) == 0
    write_metrics(logs, proto, two, compute=Compute("local", 2, chunk_size=2))
    assert one.read_bytes() == two.read_bytes()
    assert main(["metrics", str(logs), "-o", str(tmp_path / "m.parquet")]) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "m.parquet"),
                                  metrics_table(logs, protocol=proto), check_exact=True)


def test_route_files_in_the_folder_are_no_trials_also_behind_a_symbolic_link(tmp_path) -> None:
    """The route's centreline CSV beside the protocol, and a link to it under another name in
    a subfolder, are inputs of the protocol: no rows (only files of a route file's name and
    symbolic links are resolved, but those are)."""
    text = bundled_protocol_path().read_text(encoding="utf-8")
    start, end = text.index("segments = ["), text.index("[validity]")
    text = text[:start] + 'centerline_csv = "route.csv"\n\n' + text[end:]
    logs = tmp_path / "logs"
    logs.mkdir()
    pd.DataFrame({"x": ROUTE.xy[:, 0], "y": ROUTE.xy[:, 1]}).to_csv(logs / "route.csv",
                                                                     index=False)
    (logs / "protocol.toml").write_text(text)
    (logs / "sub").mkdir()
    (logs / "sub" / "line.csv").symlink_to(logs / "route.csv")
    write_trial(logs, "p01", lap_log(ROUTE), sidecar())
    out = tmp_path / "m.csv"
    assert main(["metrics", str(logs), "-o", str(out)]) == 0
    assert list(pd.read_csv(out)["file"]) == ["p01.parquet"]
