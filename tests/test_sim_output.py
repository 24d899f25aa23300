"""The simulator's files: format, completeness, reproducibility, and the CLI's errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from trialstats.cli import main
from trialstats.logs import discover_trials, gaze_path, read_gaze, read_log, read_sidecar
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim import simulate_to_dir
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.runner import simulate_batch

#: a short time limit keeps these tests fast; the files are complete all the same
QUICK = "\n[simulator]\ntime_limit_s = 12.0\n"


@pytest.fixture(scope="module")
def quick_protocol(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("proto") / "quick.toml"
    path.write_text(bundled_protocol_path().read_text() + QUICK)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory, quick_protocol) -> Path:
    out = tmp_path_factory.mktemp("sim") / "logs"
    assert main(["simulate", "--protocol", str(quick_protocol), "--out", str(out),
                 "--participants", "2", "--repetitions", "1", "--seed", "7"]) == 0
    return out


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_one_log_sidecar_and_gaze_per_trial_and_the_protocol(logs, quick_protocol) -> None:
    trials = discover_trials(logs)
    assert len(trials) == 2 * 16
    assert (logs / "protocol.toml").read_text() == quick_protocol.read_text()
    proto = load_protocol(logs / "protocol.toml")
    cells = set()
    for trial in trials:
        log = read_log(trial)
        assert {"t", "x", "y", "steer", "speed", "throttle", "brake", "steer_applied", "roll",
                "rollover"} <= set(log.columns)
        np.testing.assert_allclose(np.diff(log["t"]), 0.05, atol=1e-9)  # 20 Hz
        side = read_sidecar(trial.with_name(trial.name.replace(".parquet", ".json")), proto)
        cells.add((side["participant"], side["method"], side["delay_ms"], side["repetition"]))
        assert side["trial_order"] in range(1, 17)
        gaze = read_gaze(gaze_path(trial))
        assert np.median(np.diff(gaze["t"])) == pytest.approx(1 / 90, abs=1e-5)
        inside = gaze[["gaze_x", "gaze_y"]].dropna()
        assert ((inside >= 0) & (inside <= 1)).all().all()
        assert gaze["t"].iloc[-1] == pytest.approx(log["t"].iloc[-1], abs=0.15)
    expected = {(p, m, d, 1) for p in ("P01", "P02")
                for m, d in [(m, d) for m in ("DC", "PTGC", "ePTGC")
                             for d in (200, 400, 600, 800, 1000)] + [("DC", 0)]}
    assert cells == expected


def test_same_seed_same_bytes_whatever_the_jobs(tmp_path, logs, quick_protocol) -> None:
    for jobs in ("1", "3"):  # one batch in this process; three batches of 10 or 11 trials
        again = tmp_path / f"again{jobs}"
        assert main(["simulate", "--protocol", str(quick_protocol), "--out", str(again),
                     "--participants", "2", "--repetitions", "1", "--seed", "7", "--jobs",
                     jobs]) == 0
        assert _files(again) == _files(logs)
    other = tmp_path / "other"
    assert main(["simulate", "--protocol", str(quick_protocol), "--out", str(other),
                 "--participants", "2", "--repetitions", "1", "--seed", "8"]) == 0
    assert _files(other) != _files(logs)


def test_each_participant_gets_every_condition_in_a_random_order() -> None:
    proto = load_protocol(bundled_protocol_path())
    trials = schedule(proto, participants=3, repetitions=2, seed=1)
    orders = {}
    for p in ("P01", "P02", "P03"):
        mine = [t for t in trials if t.participant == p]
        assert len(mine) == 32 and sorted(t.order for t in mine) == list(range(1, 33))
        orders[p] = [(t.method, t.delay_ms, t.repetition) for t in mine]
    assert len({tuple(o) for o in orders.values()}) == 3


def test_a_trial_does_not_depend_on_its_batch(quick_protocol) -> None:
    proto = load_protocol(quick_protocol)
    trials = schedule(proto, 1, 1, seed=3)
    together = simulate_batch(proto, trials)
    alone = simulate_batch(proto, [trials[5]])[0]
    for key in together[5].log:
        np.testing.assert_array_equal(together[5].log[key], alone.log[key])
    np.testing.assert_array_equal(together[5].gaze["gaze_x"], alone.gaze["gaze_x"])


@pytest.mark.slow  # an end-to-end run of seconds: python -m pytest -m slow
def test_intention_classifier_errs_but_informs(intention) -> None:
    # ePTGC's classifier reads the gaze, not the route: against the truth (the heading change
    # over the next 2 s of the *delayed* view it looks at; benchmarks/bench_sim_intention.py)
    # it must be right mostly, not always
    from trialstats.route import Route

    proto = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(proto)
    trials = [t for t in schedule(proto, 2, 1, seed=0) if t.method == "ePTGC"][:3]
    correct = total = 0
    for trial in trials:
        got, truth = intention.classes_and_truth(proto, route, trial)
        correct += sum(g == tr for g, tr in zip(got, truth, strict=True))
        total += len(got)
    accuracy = correct / total
    assert total > 500
    assert 0.6 < accuracy < 0.99


def test_cli_usage_errors_are_one_line_exit_2(tmp_path, capsys) -> None:
    assert main(["simulate", "--out", str(tmp_path / "x"), "--participants", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--participants" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(bundled_protocol_path().read_text() + "\n[simulator]\nk_far = true\n")
    assert main(["simulate", "--protocol", str(bad), "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml" in err and "simulator.k_far" in err
    assert not (tmp_path / "y").exists()
    assert main(["simulate", "--protocol", str(tmp_path / "none.toml"), "--out",
                 str(tmp_path / "z")]) == 2
    assert "none.toml" in capsys.readouterr().err


def test_cli_never_replaces_a_file_or_a_foreign_folder(tmp_path, capsys) -> None:
    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep me")
    assert main(["simulate", "--out", str(a_file), "--participants", "1"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert a_file.read_text() == "keep me"
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("keep me too")
    assert main(["simulate", "--out", str(foreign), "--participants", "1"]) == 2
    assert "refusing to replace" in capsys.readouterr().err
    assert (foreign / "chapter1.tex").read_text() == "keep me too"


def test_sidecar_is_plain_json(logs) -> None:
    side = json.loads(next(logs.glob("*.json")).read_text())
    assert set(side) == {"participant", "method", "delay_ms", "repetition", "trial_order",
                         "sim_seed"}


def test_jitter_and_loss_run_and_delay_the_commands(tmp_path) -> None:
    # with jitter and loss the commands reach the actuator later on average, never earlier
    text = bundled_protocol_path().read_text() + "\n[simulator]\ntime_limit_s = 8.0\n"
    plain = tmp_path / "plain.toml"
    plain.write_text(text)
    noisy = tmp_path / "noisy.toml"
    noisy.write_text(text + "jitter_ms = 40.0\nloss = 0.1\n")
    lags = {}
    for path in (plain, noisy):
        proto = load_protocol(path)
        trial = next(t for t in schedule(proto, 1, 1, seed=2)
                     if t.method == "DC" and t.delay_ms == 400)
        log = simulate_batch(proto, [trial])[0].log
        steer, applied = log["steer"], log["steer_applied"]
        # the lag (in 20 Hz samples) that best aligns the actuator with the operator
        errs = [np.abs(applied[k:] - steer[: len(steer) - k]).mean() for k in range(1, 20)]
        lags[path.stem] = 1 + int(np.argmin(errs))
    assert lags["plain"] * 0.05 == pytest.approx(0.2 + 0.1, abs=0.06)  # uplink + actuator
    assert lags["noisy"] >= lags["plain"]


def _rolly(tmp_path, roll_deg: float) -> tuple:
    """A 15-s study in which some of one participant's 16 trials roll over early."""
    path = tmp_path / "rolly.toml"
    path.write_text(bundled_protocol_path().read_text()
                    + f"\n[simulator]\ntime_limit_s = 15.0\nrollover_roll_deg = {roll_deg}\n")
    proto = load_protocol(path)
    return proto, schedule(proto, 1, 1, seed=3)


@pytest.mark.slow  # an end-to-end run of seconds: python -m pytest -m slow
def test_a_trial_does_not_depend_on_its_batch_when_the_batch_is_compacted(tmp_path) -> None:
    # early rollovers end some trials, so the runner cuts the batch down to the running rows
    # (runner._Batch.take); the survivors must still match their runs alone, row for row
    from trialstats.sim import runner

    # (1.2 deg: 10 of the 16 roll over, enough for two cuts)
    proto, trials = _rolly(tmp_path, 1.2)
    cuts: list[int] = []
    original = runner._Batch.take

    def spy(self, keep):
        cuts.append(len(self.rows.ids))
        original(self, keep)

    runner._Batch.take = spy
    try:
        together = simulate_batch(proto, trials)
    finally:
        runner._Batch.take = original
    assert cuts, "no compaction happened: the test no longer checks it"
    rolled = [r.rolled_over for r in together]
    assert 0 < sum(rolled) < len(trials)
    for i in [rolled.index(True), *[j for j, r in enumerate(rolled) if not r][:3]]:
        alone = simulate_batch(proto, [trials[i]])[0]
        assert alone.rolled_over == together[i].rolled_over
        for key in alone.log:
            np.testing.assert_array_equal(together[i].log[key], alone.log[key], err_msg=key)
        np.testing.assert_array_equal(together[i].gaze["gaze_y"], alone.gaze["gaze_y"])


def test_progress_counts_every_trial_once(tmp_path) -> None:
    # some trials roll over early, the rest run into the time limit: each is reported once
    proto, trials = _rolly(tmp_path, 1.6)
    ended: list[int] = []
    results = simulate_batch(proto, trials, progress=ended.append)
    assert 0 < sum(r.rolled_over for r in results) < len(trials)
    assert sum(ended) == len(trials)


def test_the_progress_clock_moves_while_a_batch_runs() -> None:
    # simulate's bar counts a batch's simulated seconds as they pass (trials end only late
    # in a run): 1 per second, and the seconds left when the batch ends early
    proto = load_protocol(bundled_protocol_path())
    cfg = dataclasses.replace(SimConfig.from_protocol(proto), time_limit_s=6.5)
    trials = schedule(proto, 1, 1, seed=0)[:3]
    ticks: list[int] = []
    simulate_batch(proto, trials, cfg, clock=ticks.append)
    assert ticks == [1] * 7  # 6 whole seconds, then the last half second
    ticks = []
    simulate_batch(proto, trials, dataclasses.replace(cfg, rollover_roll_deg=0.01),
                   clock=ticks.append)  # every trial rolls over within the first second
    assert sum(ticks) == 7 and ticks[-1] > 1


@pytest.mark.parametrize("jobs", [1, 2])
def test_the_bar_moves_per_simulated_second_then_per_trial_written(monkeypatch, tmp_path,
                                                                   quick_protocol,
                                                                   jobs) -> None:
    import trialstats._progress as prog

    seen: list[int] = []
    totals: list[int] = []

    class Bar:
        def __enter__(self):
            return seen.append

        def __exit__(self, *exc):
            return False

    def bar(total, description=""):
        totals.append(total)
        return Bar()

    monkeypatch.setattr(prog, "progress_bar", bar)
    simulate_to_dir(load_protocol(quick_protocol), tmp_path / "logs", participants=1,
                    repetitions=1, seed=3, jobs=jobs, show_progress=True)
    # 12 s per batch (the quick protocol's time limit) and 16 trials written
    assert totals == [jobs * 12 + 16]
    assert seen == sorted(seen) and seen[-1] == totals[0]
    if jobs == 1:  # in this process every count is seen: each second of the batch
        assert seen[:12] == list(range(1, 13))


def test_parquet_bytes_are_pyarrows_own_conversion() -> None:
    """The writer builds its Arrow arrays over the numpy memory (no pandas import); the
    bytes are those of ``pa.table`` on the same columns (pyarrow's own conversion), NaN
    stored as a value, not a null."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    from trialstats.sim import writer

    rng = np.random.default_rng(5)
    gaze = {"t": np.arange(40) / 90, "gaze_x": rng.random(40), "gaze_y": rng.random(40)}
    gaze["gaze_x"][[3, 17]] = np.nan
    log = {c: rng.normal(size=25) for c in ("t", *writer.LOG_DECIMALS)}
    log["rollover"] = np.arange(25) > 20
    for columns in (writer.gaze_columns(gaze), writer.log_columns(log),
                    # a strided column (a view of the runner's sample-major store)
                    {"t": np.arange(30.0)[::3], "x": np.ones(10, dtype=np.float32)}):
        ours = writer._parquet_bytes(columns)
        buf = io.BytesIO()
        floats = [k for k, v in columns.items() if v.dtype.kind == "f"]
        pq.write_table(pa.table(columns), buf, compression="zstd",
                       compression_level=writer.ZSTD_LEVEL,
                       use_dictionary=[k for k in columns if k in writer.DICTIONARY] or False,
                       use_byte_stream_split=[k for k in floats if k not in writer.DICTIONARY]
                       or False, write_statistics=False, store_schema=False)
        assert ours == buf.getvalue()
    back = pq.read_table(io.BytesIO(writer._parquet_bytes(writer.gaze_columns(gaze))))
    assert back.column("gaze_x").null_count == 0
    assert np.isnan(back.column("gaze_x").to_numpy()[[3, 17]]).all()


def test_simulating_does_not_import_pandas(tmp_path) -> None:
    """``trialstats simulate`` needs nothing of pandas (its import was a quarter of a second
    in every worker): a fresh interpreter simulates and writes a trial without it."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from trialstats.protocol import bundled_protocol_path, load_protocol\n"
            "from trialstats.sim import simulate_to_dir\n"
            "from pathlib import Path\n"
            "p = Path(sys.argv[1]) / 'short.toml'\n"
            "p.write_text(bundled_protocol_path().read_text()"
            " + '\\n[simulator]\\ntime_limit_s = 2.0\\n')\n"
            "simulate_to_dir(load_protocol(p), Path(sys.argv[1]) / 'out', participants=1,"
            " repetitions=1, jobs=1, show_progress=False)\n"
            "print('pandas' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, check=True)
    assert done.stdout.strip() == "False"
    assert len(list((tmp_path / "out").glob("*.gaze.parquet"))) == 16
