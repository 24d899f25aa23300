"""Simulation sweeps: many simulated studies, one analysed summary row each.

A study is one run of the simulator for a set of ``[simulator]`` parameters and a seed
(:func:`simulate_study`: :func:`~trialstats.sim.simulate_to_dir` into a temporary folder,
:func:`~trialstats.table.metrics_table`, :func:`~trialstats.pipeline.protocol_analysis`, the
folder deleted). :func:`run_sweep` runs the grid of parameters x seeds as tasks of
:func:`trialstats.compute.map_ordered` and returns :func:`summary_row` of each, in grid order,
so the table is the same on every scheduler. ``trialstats simulate-sweep`` is its command.

>>> parse_set(["caution=0.5,1", "lag_s=0.2"])
{'caution': [0.5, 1.0], 'lag_s': [0.2]}
>>> parse_seeds("0:3"), parse_seeds("4,2")
([0, 1, 2], [4, 2])
"""

from __future__ import annotations

import dataclasses
import itertools
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trialstats._scratch import scratch, scratch_folder
from trialstats.compute import Compute
from trialstats.errors import InputError, UsageError
from trialstats.protocol import Protocol

if TYPE_CHECKING:
    import pandas as pd

    from trialstats.stats.analysis import AnalysisResult


def parse_set(items: Sequence[str]) -> dict[str, list[float]]:
    """``KEY=V1,V2,...`` items (``--set``) as key -> values, in the order given."""
    out: dict[str, list[float]] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        try:
            if not key or not eq:
                raise ValueError
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise UsageError(f"--set {item}: expected KEY=NUMBER or KEY=NUMBER,NUMBER,...") \
                from None
        if key in out:
            raise UsageError(f"--set {item}: {key} is set twice")
        out[key] = values
    return out


def parse_seeds(text: str) -> list[int]:
    """``LO:HI`` -> LO, ..., HI - 1 (as Python's ``range``); ``3,7,9`` -> those seeds."""
    try:
        if ":" in text:
            lo, hi = (int(p) for p in text.split(":"))
            seeds = list(range(lo, hi))
        else:
            seeds = [int(p) for p in text.split(",")]
    except ValueError:
        raise UsageError(f"--seeds {text}: expected LO:HI (seeds LO to HI-1) or a list like "
                         "0,1,2") from None
    if not seeds or min(seeds) < 0:
        raise UsageError(f"--seeds {text}: expected at least one seed, each >= 0")
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text}: a seed is listed twice")
    return seeds


def protocol_with(protocol: Protocol, overrides: Mapping[str, float]) -> Protocol:
    """``protocol`` with ``overrides`` in its ``[simulator]`` table (as if written there;
    checked when the simulator reads them, :meth:`SimConfig.from_protocol`)."""
    return dataclasses.replace(protocol, simulator={**protocol.simulator, **overrides})


def simulate_study(protocol: Protocol, seed: int, folder: str | Path, participants: int = 9,
                   repetitions: int = 3, jobs: int | None = None
                   ) -> tuple[pd.DataFrame, AnalysisResult]:
    """Simulate one study into ``folder`` and analyze it as ``trialstats analyze`` does:
    (metrics table, AnalysisResult). ``jobs`` processes on this machine (default: the
    commands' defaults). An :class:`InputError` when the data cannot support the analysis."""
    from trialstats.pipeline import protocol_analysis
    from trialstats.sim.parallel import simulate_to_dir
    from trialstats.table import metrics_table

    compute = Compute("local", jobs)
    simulate_to_dir(protocol, folder, participants=participants, repetitions=repetitions,
                    seed=seed, compute=compute, show_progress=False)
    table = metrics_table(folder, protocol=protocol, compute=compute)
    valid = table[table["valid"].astype(bool)].reset_index(drop=True)
    if valid.empty:
        raise InputError(f"no valid trials among {len(table)}")
    return table, protocol_analysis(valid, protocol)


def summary_row(table: pd.DataFrame, res: AnalysisResult | None,
                protocol: Protocol) -> dict[str, Any]:
    """One study in a row: trials, valid share, per metric its transform and each ANOVA
    effect's p, Greenhouse-Geisser p and partial eta squared, and the mean normalized score
    (Eq. 9-10) of each compared method over the delays (per metric and overall)."""
    n = len(table)
    n_valid = int(table["valid"].astype(bool).sum())
    row: dict[str, Any] = {"trials": n, "valid": n_valid,
                           "valid_share": n_valid / n if n else float("nan")}
    if res is None:
        return row
    for rec in res.anova.itertuples(index=False):
        row.setdefault(f"{rec.metric}_transform", rec.transform)
        for stat in ("p", "p_gg", "eta2_p"):
            row[f"{rec.metric}_{rec.source}_{stat}"] = float(getattr(rec, stat))
    method = protocol.analysis.method_factor
    if method is not None and len(res.scores):
        for m in [*protocol.metrics, "overall"]:
            col = f"P_{m}"
            if col not in res.scores.columns:
                continue
            means = res.scores.groupby(method, sort=False, observed=True)[col].mean()
            for level, value in means.items():
                row[f"{m}_score_{level}"] = float(value)
    return row


def _study(context: tuple[Protocol, int, int, Path | None],
           item: tuple[int, dict[str, float], int]) -> dict[str, Any]:
    """One study of a sweep: its parameters, seed and :func:`summary_row`."""
    base, participants, repetitions, logs_root = context
    index, overrides, seed = item
    proto = protocol_with(base, overrides)
    head: dict[str, Any] = {"study": index, **overrides, "seed": seed,
                            "participants": participants, "repetitions": repetitions}
    # the study's logs live in the scratch folder ($TMPDIR) while it is analysed: the machine
    # failing it (full, unwritable) is a one-line usage error naming it, not a traceback
    what = "a sweep study's temporary logs folder"
    with scratch(what) as where:
        holder = tempfile.TemporaryDirectory(prefix="trialstats-study-", dir=where)
    try:
        folder = Path(holder.name) / "logs"
        with scratch(what):
            # one process per study: the studies are the parallel tasks
            try:
                table, res = simulate_study(proto, seed, folder, participants, repetitions,
                                            jobs=1)
                error = ""
            except InputError as exc:  # the data cannot support the analysis: say so
                from trialstats.table import metrics_table

                table, res = metrics_table(folder, protocol=proto, jobs=1), None
                error = str(exc)
        if logs_root is not None:  # (the output folder: not the scratch folder's fault)
            shutil.copytree(folder, logs_root / f"study_{index:05d}")
    finally:
        with scratch(what):
            holder.cleanup()
    return {**head, **summary_row(table, res, proto), "error": error}


def run_sweep(protocol: Protocol, grid: Mapping[str, Sequence[float]], seeds: Sequence[int],
          participants: int = 9, repetitions: int = 3, compute: Compute | None = None,
          logs_dir: str | Path | None = None, show_progress: bool = False) -> pd.DataFrame:
    """Every combination of the ``grid`` values (first key slowest) x ``seeds``, simulated
    and analysed; one :func:`summary_row` per study, with its parameters and seed, in that
    order. Each study's trials are seeded by the study's seed (as ``trialstats simulate
    --seed``), so the rows do not depend on ``compute``. With ``logs_dir``, each study's logs
    are kept in ``logs_dir/study_NNNNN/`` (the workers must see that folder)."""
    import pandas as pd

    from trialstats.compute import map_ordered
    from trialstats.sim.config import SimConfig

    scratch_folder()  # an unusable TMPDIR is a usage error before any study runs
    keys = list(grid)
    combos = [dict(zip(keys, values, strict=True))
              for values in itertools.product(*(grid[k] for k in keys))]
    for combo in combos:  # a bad parameter is a usage error before any study runs
        SimConfig.from_protocol(protocol_with(protocol, combo))
    items = [(i, combo, seed) for i, (combo, seed) in
             enumerate(itertools.product(combos, seeds))]
    context = (protocol, participants, repetitions, None if logs_dir is None else Path(logs_dir))
    rows = list(map_ordered(_study, items, context=context, compute=compute or protocol.compute,
                            default_workers=None, description="simulated studies",
                            show_progress=show_progress))
    table = pd.DataFrame(rows)
    # the per-study message last, whichever study was the first to have all columns
    return table[[c for c in table.columns if c != "error"] + ["error"]]
