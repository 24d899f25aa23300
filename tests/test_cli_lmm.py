"""`trialstats lmm`: CSV in, CSV out (the columns of analyze's lmm.csv), one-line errors."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from trialstats.cli import main

DATA = Path(__file__).parent / "data"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def test_kenward_roger_tables_match_R(tmp_path: Path, capsys) -> None:
    out, emm, pairs = tmp_path / "o.csv", tmp_path / "e.csv", tmp_path / "p.csv"
    args = ["lmm", str(DATA / "lmm_missing.csv"), "--dv", "y", "--subject", "subject",
            "--within", "method", "delay_ms", "--random", "rm_anova", "--ddf", "kenward-roger",
            "-o", str(out), "--emmeans", str(emm), "--pairwise", str(pairs)]
    code, err = _run(capsys, *args)
    assert code == 0 and err == ""
    got = pd.read_csv(out)
    assert list(got.columns) == ["metric", "transform", "ddf", "source", "F", "df1", "df2", "p"]
    ref = pd.read_csv(DATA / "lmm_reference_anova.csv")
    ref = ref[(ref["dataset"] == "missing") & (ref["model"] == "rm_anova")
              & (ref["ddf"] == "Kenward-Roger")]
    assert got["df2"].to_numpy() == pytest.approx(ref["df2"].to_numpy(), rel=1e-4)
    assert got["F"].to_numpy() == pytest.approx(ref["F"].to_numpy(), rel=1e-4)
    assert len(pd.read_csv(emm)) == 15 and len(pd.read_csv(pairs)) == 15
    first = out.read_bytes()
    assert _run(capsys, *args)[0] == 0 and out.read_bytes() == first  # byte-identical


def test_singular_fit_is_said_on_stderr(tmp_path: Path, capsys) -> None:
    data = pd.read_csv(DATA / "lmm_slopes.csv")
    table = tmp_path / "two.csv"
    data[data["subject"].isin(["s01", "s02"])].to_csv(table, index=False)
    code, err = _run(capsys, "lmm", str(table), "--dv", "y", "--subject", "subject",
                     "--within", "method", "delay_ms", "--random-slopes", "method",
                     "-o", str(tmp_path / "o.csv"))
    assert code == 0 and "random slopes were dropped" in err


@pytest.mark.parametrize(("extra", "expect"), [
    (["--dv", "nope"], "no column 'nope'"),
    (["--dv", "y", "--random-slopes", "speed"], "random_slopes"),
])
def test_errors_are_one_line(tmp_path: Path, capsys, extra, expect) -> None:
    code, err = _run(capsys, "lmm", str(DATA / "lmm_missing.csv"), "--subject", "subject",
                     "--within", "method", "delay_ms", *extra, "-o", str(tmp_path / "o.csv"))
    assert code == 2 and expect in err and err.count("\n") == 1
    code, err = _run(capsys, "lmm", str(DATA / "lmm_missing.csv"), "--dv", "repetition",
                     "--subject", "subject", "--within", "method", "delay_ms", "--transform",
                     "log", "-o", str(DATA / "lmm_missing.csv"))
    assert code == 2 and "overwrite the input" in err
