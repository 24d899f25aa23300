"""Where the work runs (trialstats.compute): the same outputs, byte for byte, on this process,
this machine's worker processes and a dask cluster (in-process, loopback only); the streamed
metrics table equals the in-memory one; the protocol's [compute] table is checked."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from logmaker import lap_log, offset_points, sidecar, write_trial
from test_cli_metrics import ROUTE, STUDY, make_folder

import trialstats.table
from trialstats.cli import main
from trialstats.compute import Compute, map_ordered, parse_compute, tick
from trialstats.errors import UsageError
from trialstats.protocol import bundled_protocol_path, parse_protocol
from trialstats.table import metrics_table, table_to_csv, write_metrics


def _slow_square(context: int, item: int) -> int:
    import time

    tick(2)
    time.sleep(0.002 * (7 - item % 7))  # later items often finish first
    return context + item * item


@pytest.fixture(scope="module")
def cluster():
    """An in-process dask cluster (threads, inproc:// transport: no network at all)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as c, distributed.Client(c) as client:
        yield client


def test_results_come_in_the_order_of_the_items_everywhere(cluster) -> None:
    want = [5 + i * i for i in range(20)]
    assert list(map_ordered(_slow_square, range(20), context=5)) == want
    assert list(map_ordered(_slow_square, range(20), context=5,
                            compute=Compute("local", 3))) == want
    assert list(map_ordered(_slow_square, range(20), context=5,
                            compute=Compute(cluster))) == want
    assert list(map_ordered(_slow_square, range(20), context=5,
                            compute=Compute(cluster.scheduler.address))) == want


@pytest.mark.parametrize("where", ["process", "local", "dask"])
def test_progress_counts_every_unit_once(monkeypatch, cluster, where) -> None:
    import trialstats._progress as prog

    seen: list[int] = []

    class Bar:
        def __enter__(self):
            return seen.append

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(prog, "progress_bar", lambda total, description="": Bar())
    compute = {"process": Compute("local", 1), "local": Compute("local", 2),
               "dask": Compute(cluster)}[where]
    list(map_ordered(_slow_square, range(6), context=0, units=lambda i: 1, total=18,
                     compute=compute, show_progress=True))
    # each item: 2 ticked while it runs + 1 when it finishes; never more, never backwards
    # (dask: events that arrive after their task was gathered are not counted twice)
    assert seen[-1] == 18 and seen == sorted(seen)


@pytest.mark.parametrize("where", ["process", "local", "dask"])
def test_alongside_runs_once_in_a_thread_while_the_workers_work(cluster, where) -> None:
    """``alongside`` runs once, in another thread of this process, after the local workers
    are forked (so no worker is forked while it holds a lock), and is over when the results
    are; with this process as the only worker it is not run; its errors are ignored."""
    import multiprocessing as mp
    import threading

    calls: list[tuple[str, int]] = []

    def alongside() -> None:
        import time

        calls.append((threading.current_thread().name, len(mp.active_children())))
        time.sleep(0.05)  # still running while results come in: waited for at the end
        calls.append(("done", 0))
        raise RuntimeError("a head start only")

    compute = {"process": Compute("local", 1), "local": Compute("local", 2),
               "dask": Compute(cluster)}[where]
    want = [i * i for i in range(8)]
    got = list(map_ordered(_slow_square, range(8), context=0, compute=compute,
                           alongside=alongside))
    assert got == want
    if where == "process":
        assert calls == []
    else:
        assert len(calls) == 2 and calls[0][0] != threading.main_thread().name
        if where == "local":
            assert calls[0][1] >= 2  # both workers existed when it ran


def test_long_lived_heap_freezes_at_settle_and_leaves_a_callers_freeze_alone() -> None:
    import gc

    from trialstats._pool import long_lived_heap

    assert gc.get_freeze_count() == 0
    with long_lived_heap() as settle:
        assert gc.get_freeze_count() == 0
        kept = [[] for _ in range(100)]
        settle()
        frozen = gc.get_freeze_count()
        assert frozen >= len(kept)
        # nested: the outer block owns the freeze (the count only falls, as frozen objects
        # of other threads are freed, unless someone freezes more)
        with long_lived_heap() as inner:
            inner()
            assert 0 < gc.get_freeze_count() <= frozen
        assert 0 < gc.get_freeze_count() <= frozen
    assert gc.get_freeze_count() == 0
    gc.freeze()  # a caller's own
    try:
        mine = gc.get_freeze_count()
        with long_lived_heap() as settle:
            settle()
        assert 0 < gc.get_freeze_count() <= mine
    finally:
        gc.unfreeze()


def test_the_dask_scheduler_without_dask_says_how_to_install_it(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(UsageError, match=r"pip install 'trialstats\[dask\]'"):
        list(map_ordered(_slow_square, [1, 2], context=0, compute=Compute("dask", 2)))


def test_an_address_without_a_scheduler_is_a_one_line_usage_error(tmp_path, monkeypatch,
                                                                   capsys) -> None:
    import trialstats.compute

    pytest.importorskip("distributed")

    monkeypatch.setattr(trialstats.compute, "CONNECT_TIMEOUT", "1s")
    logs = make_folder(tmp_path / "logs")
    code = main(["metrics", str(logs), "-o", str(tmp_path / "m.csv"),
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "tcp://127.0.0.1:9: cannot connect to a dask scheduler" in err


@pytest.mark.parametrize(("text", "message"), [
    ('[compute]\nscheduler = "cluster"\n', "compute.scheduler"),
    ("[compute]\nworkers = 0\n", "compute.workers': expected an integer >= 1"),
    ("[compute]\nchunk_size = 1.5\n", "compute.chunk_size"),
    ("[compute]\nthreads = 2\n", "unknown key 'compute.threads'"),
    ("compute = 3\n", "key 'compute': expected a table"),
])
def test_bad_compute_tables_name_the_key(text, message) -> None:
    base = bundled_protocol_path().read_text(encoding="utf-8")
    with pytest.raises(UsageError, match=message):
        parse_protocol(text + base if text.startswith("compute") else base + "\n" + text,
                       "p.toml")


def test_the_compute_table_and_the_command_line_over_it() -> None:
    base = bundled_protocol_path().read_text(encoding="utf-8")
    proto = parse_protocol(base + '\n[compute]\nscheduler = "tcp://127.0.0.1:8786"\n'
                           "workers = 4\nchunk_size = 64\n", "p.toml")
    assert proto.compute == Compute("tcp://127.0.0.1:8786", 4, 64)
    assert proto.compute.but(scheduler="local") == Compute("local", 4, 64)
    assert parse_compute(None, "p.toml") == Compute()


@pytest.mark.parametrize("module", ["trialstats.compute", "trialstats.sweep",
                                    "trialstats.sim.parallel"])
def test_doctests(module) -> None:
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module),
                             optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


def _messy(folder: Path) -> Path:
    """make_folder's good and bad files, random paths, extra sidecar keys of several types
    (present in some rows only) and a duplicate trial."""
    logs = make_folder(folder)
    rng = np.random.default_rng(3)
    for i in range(9):
        log = lap_log(ROUTE, speed_mps=8.0 + i % 4)
        s = log["t"].to_numpy() * (8.0 + i % 4)
        x, y = offset_points(ROUTE, s, rng.normal(0, 1.0, len(s)))
        extra = {"site": "lab"} if i % 2 else {"age": 20 + i, "score": 0.5 * i}
        write_trial(logs / f"sub{i % 3}", f"rand_{i}", log.assign(x=x, y=y),
                    sidecar(f"P{10 + i}", repetition=i % 3 + 1, **extra))
    write_trial(logs, "zz_copy_of_rand_0", lap_log(ROUTE), sidecar("P10", repetition=1))
    return logs


@pytest.mark.parametrize("block", [2, 5, 8192])
def test_the_streamed_table_is_the_table(tmp_path, monkeypatch, block) -> None:
    logs = _messy(tmp_path / "logs")
    monkeypatch.setattr(trialstats.table, "WRITE_BLOCK", block)
    out = tmp_path / "m.csv"
    counts = write_metrics(logs, STUDY, out, compute=Compute("local", 1, chunk_size=3))
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    assert out.read_bytes() == table_to_csv(table).encode()
    assert "duplicate" not in out.read_text() and "the same trial" in out.read_text()
    assert {"age", "score", "site"} <= set(table.columns)
    assert counts == {"files": len(table), "valid": int(table["valid"].sum()),
                      "errors": int((table["exclusion"] == "error").sum())}


def test_parquet_output_holds_the_same_table(tmp_path) -> None:
    logs = _messy(tmp_path / "logs")
    assert main(["metrics", str(logs), "-o", str(tmp_path / "m.parquet")]) == 0
    back = pd.read_parquet(tmp_path / "m.parquet")
    # the same columns, types and values as the table in memory (pandas' own reader)
    pd.testing.assert_frame_equal(back, metrics_table(logs, protocol=STUDY), check_exact=True)


def test_metrics_on_dask_is_byte_identical_to_local(tmp_path, cluster) -> None:
    logs = _messy(tmp_path / "logs")
    local, dask = tmp_path / "local.csv", tmp_path / "dask.csv"
    assert main(["metrics", str(logs), "-o", str(local), "-j", "1"]) == 0
    for chunk in (1, 4, None):
        write_metrics(logs, STUDY, dask, compute=Compute(cluster, chunk_size=chunk))
        assert dask.read_bytes() == local.read_bytes()
    assert main(["metrics", str(logs), "-o", str(dask), "--scheduler",
                 cluster.scheduler.address]) == 0
    assert dask.read_bytes() == local.read_bytes()


@pytest.mark.slow
def test_simulate_on_dask_writes_the_same_files(tmp_path, cluster) -> None:
    from trialstats.sim.parallel import simulate_to_dir

    local, dask = tmp_path / "local", tmp_path / "dask"
    simulate_to_dir(STUDY, local, participants=1, repetitions=1, seed=4, jobs=1)
    simulate_to_dir(STUDY, dask, participants=1, repetitions=1, seed=4,
                    compute=Compute(cluster, chunk_size=5))
    names = sorted(p.name for p in local.iterdir())
    assert names == sorted(p.name for p in dask.iterdir()) and len(names) == 3 * 16 + 1
    for name in names:
        assert (local / name).read_bytes() == (dask / name).read_bytes(), name


def test_power_on_dask_is_the_same_table(cluster) -> None:
    from test_power import EFFECTS, PROTOCOL

    from trialstats.power import power_curve
    from trialstats.synth.effects import load_effects
    from trialstats.synth.model import WithinDesign

    design = WithinDesign.from_protocol(PROTOCOL)
    truths = load_effects(EFFECTS, PROTOCOL)
    kw = {"sims": 200, "seed": 3, "method": "method", "reference": "DC", "delay": "delay_ms",
          "n_subjects": [6, 9]}
    local = power_curve(design, truths, **kw)
    dask = power_curve(design, truths, compute=Compute(cluster), **kw)
    assert table_to_csv(local) == table_to_csv(dask)


@pytest.mark.slow
def test_a_tiny_sweep_on_a_dask_cluster_is_the_local_sweep_byte_for_byte(tmp_path,
                                                                          cluster) -> None:
    # seed 3: one study analysed (caution 0.5) and one a row with the reason (with the
    # simulator of issue 13's eleventh pass; seed 1 before it, seed 4 before the sixth)
    args = ["simulate-sweep", "--set", "caution=0.5,1", "--seeds", "3:4", "--participants", "3",
            "--repetitions", "1"]
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert main([*args, "--out", str(local), "-j", "1"]) == 0
    assert main([*args, "--out", str(dask), "--scheduler", cluster.scheduler.address]) == 0
    text = (local / "sweep.csv").read_bytes()
    assert text == (dask / "sweep.csv").read_bytes()
    table = pd.read_csv(local / "sweep.csv")
    assert list(table["caution"]) == [0.5, 1.0] and list(table["seed"]) == [3, 3]
    # with 3 participants and 1 repetition an invalid trial can leave too few complete
    # participants: such a study is a row with the reason and no statistics
    analysed = table["error"].isna()
    assert analysed.any() and table.loc[analysed, "TCT_delay_ms_p"].between(0, 1).all()
    assert table.loc[~analysed, "TCT_delay_ms_p"].isna().all()


@pytest.mark.slow
def test_a_sweep_study_is_what_simulate_and_analyze_give(tmp_path) -> None:
    """A study of seed S has the files of 'trialstats simulate --seed S' and its row the
    analysis 'trialstats analyze' runs on them."""
    from trialstats.pipeline import protocol_analysis

    sweep_dir, logs = tmp_path / "sweep", tmp_path / "logs"
    # two repetitions: a study with one has a subject without a cell wherever a trial is
    # invalid, too few subjects left for the analysis
    common = ["--participants", "3", "--repetitions", "2", "-j", "1"]
    assert main(["simulate-sweep", "--seeds", "1", "--out", str(sweep_dir), "--logs",
                 *common]) == 0
    assert main(["simulate", "--seed", "1", "--out", str(logs), *common]) == 0
    kept = sweep_dir / "logs" / "study_00000"
    names = sorted(p.name for p in logs.iterdir())
    assert names == sorted(p.name for p in kept.iterdir())
    assert all((logs / n).read_bytes() == (kept / n).read_bytes() for n in names)
    metrics = metrics_table(logs, protocol=STUDY, jobs=1)
    res = protocol_analysis(metrics[metrics["valid"]].reset_index(drop=True), STUDY)
    row = pd.read_csv(sweep_dir / "sweep.csv").iloc[0]
    assert row["trials"] == len(metrics) == 96
    assert row["valid_share"] == metrics["valid"].mean()
    aov = res.anova.set_index(["metric", "source"])
    for metric in ("D2C", "TCT", "SE"):
        assert row[f"{metric}_method:delay_ms_p"] == aov.loc[(metric, "method:delay_ms"), "p"]
        assert row[f"{metric}_delay_ms_eta2_p"] == aov.loc[(metric, "delay_ms"), "eta2_p"]
    scores = res.scores.groupby("method", observed=True)["P_overall"].mean()
    assert row["overall_score_ePTGC"] == pytest.approx(scores["ePTGC"], rel=1e-15)


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "caution"], "--set caution: expected KEY=NUMBER"),
    (["--set", "nonsense=1"], "unknown key 'simulator.nonsense'"),
    (["--seeds", "5:5"], "--seeds 5:5: expected at least one seed"),
])
def test_sweep_usage_errors_are_one_line(tmp_path, capsys, args, message) -> None:
    assert main(["simulate-sweep", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_a_sweep_out_under_a_file_is_refused_before_any_study(tmp_path, capsys) -> None:
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    out = blocker / "sweep"
    assert main(["simulate-sweep", "--seeds", "0:3", "--participants", "0", "--out",
                 str(out)]) == 2  # the design size first, then the location
    assert "--participants: expected an integer >= 1" in capsys.readouterr().err
    assert main(["simulate-sweep", "--seeds", "0:3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot be created" in err and "is a file, not a folder" in err and "\n" not in err
    assert not out.exists()


def test_a_baseline_measure_on_dask_is_byte_identical_to_local(tmp_path, cluster) -> None:
    """Steering entropy's second pass on rows gathered from dask workers (their pending parts
    travel with the rows)."""
    from test_fleet import ENTROPY_TEXT, _entropy_folder

    logs = _entropy_folder(tmp_path / "logs")
    proto = parse_protocol(ENTROPY_TEXT, str(logs / "protocol.toml"))
    local, dask = tmp_path / "local.csv", tmp_path / "dask.csv"
    write_metrics(logs, proto, local, compute=Compute("local", 1))
    write_metrics(logs, proto, dask, compute=Compute(cluster, chunk_size=2))
    assert dask.read_bytes() == local.read_bytes()
    assert "steering_entropy" in local.read_text().splitlines()[0]


#: threading.active_count() in this process at every fork while _FORKS is armed
_FORKS: list[int] = []
_ARMED: list[bool] = []
os.register_at_fork(before=lambda: _ARMED and _FORKS.append(threading.active_count()))


def test_analyze_on_dask_forks_nothing_beside_its_threads_and_writes_the_same_bytes(
        tmp_path, cluster) -> None:
    """The in-process cluster's scheduler, workers and client loop are threads of this
    process, as a dask client's are after 'analyze --scheduler dask': no figure worker may be
    forked beside them (a lock one holds would stay held in the child). The outputs are those
    of a plain local run, in a process of its own (figure workers forked there)."""
    from test_pipeline import make_logs

    from trialstats.pipeline import analyze

    logs = make_logs(tmp_path / "logs")
    local = tmp_path / "local"
    proc = subprocess.run([sys.executable, "-m", "trialstats.cli", "analyze", str(logs),
                           "--out", str(local), "-j", "2"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert threading.active_count() > 1  # the cluster's threads
    _FORKS.clear()
    _ARMED.append(True)
    try:
        res = analyze(logs, out=tmp_path / "dask", jobs=2, scheduler=cluster.scheduler.address)
    finally:
        _ARMED.clear()
    assert _FORKS == []  # (a fork with only this thread alive would show as [1, ...])
    assert len([p for p in res.outputs if p.startswith("figures/")]) >= 6  # drawn by workers
    names = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(res.out).as_posix() for p in res.out.rglob("*")
                           if p.is_file())
    for name in names:
        assert (local / name).read_bytes() == (res.out / name).read_bytes(), name


def test_workers_are_forked_when_no_other_thread_runs_and_never_beside_one() -> None:
    from trialstats._pool import worker_context

    code = ("import threading, time\n"
            "from trialstats._pool import worker_context\n"
            "first = worker_context().get_start_method()\n"
            "threading.Thread(target=time.sleep, args=(2,), daemon=True).start()\n"
            "print(first, worker_context().get_start_method())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out == ["fork", "forkserver"]
    assert threading.active_count() == 1 or worker_context().get_start_method() != "fork"
