"""`trialstats anova`: CSV in, CSV out, one-line errors, exit codes."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest

from trialstats.cli import main

DATA = Path(__file__).parent / "data"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def test_published_F_and_pairwise_file(tmp_path: Path, capsys) -> None:
    out, pairs = tmp_path / "aov.csv", tmp_path / "pairs.csv"
    code, err = _run(capsys, "anova", str(DATA / "md_12_1.csv"), "--dv", "rt", "--subject",
                     "id", "--within", "angle", "noise", "-o", str(out), "--pairwise", str(pairs))
    assert code == 0 and err == ""
    aov = pd.read_csv(out)
    assert list(aov.columns[:3]) == ["metric", "transform", "source"]
    assert aov["F"].round(2).tolist() == [40.72, 33.77, 45.31]  # Maxwell & Delaney 12.1
    pw = pd.read_csv(pairs)
    assert len(pw) == 2 * 3 + 3 * 1 and set(pw["p_adjust"]) == {"holm"}


def test_several_dvs_one_block_each_and_byte_identical_reruns(tmp_path: Path, capsys) -> None:
    src = pd.read_csv(DATA / "md_12_1.csv")
    src["rt2"] = src["rt"] ** 1.5
    table = tmp_path / "t.csv"
    src.to_csv(table, index=False)
    args = ["anova", str(table), "--dv", "rt", "rt2", "--subject", "id", "--within", "angle",
            "noise", "--transform", "log", "--p-adjust", "bonferroni"]
    assert _run(capsys, *args, "-o", str(tmp_path / "a.csv"))[0] == 0
    assert _run(capsys, *args, "-o", str(tmp_path / "b.csv"))[0] == 0
    a = (tmp_path / "a.csv").read_bytes()
    assert a == (tmp_path / "b.csv").read_bytes()
    aov = pd.read_csv(tmp_path / "a.csv")
    assert aov["metric"].tolist() == ["rt"] * 3 + ["rt2"] * 3
    assert set(aov["transform"]) == {"log"}
    # log(rt ** 1.5) = 1.5 log(rt): the same F
    assert aov["F"][:3].tolist() == pytest.approx(aov["F"][3:].tolist(), rel=1e-9)


def test_removed_subjects_are_reported(tmp_path: Path, capsys) -> None:
    src = pd.read_csv(DATA / "md_12_1.csv")
    src = src[~((src["id"] == 4) & (src["angle"] == 8) & (src["noise"] == "present"))]
    table = tmp_path / "t.csv"
    src.to_csv(table, index=False)
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "noise", "-o", str(tmp_path / "a.csv"))
    assert code == 0
    assert "removed subject 4: rt: missing 1 of 6 cells: angle=8, noise=present" in err
    assert pd.read_csv(tmp_path / "a.csv")["df2"].tolist() == [16, 8, 16]


@pytest.mark.parametrize("argv,message", [
    (["--dv", "nope", "--subject", "id", "--within", "angle"], "no column 'nope'"),
    (["--dv", "rt", "--subject", "id", "--within", "angle", "--alpha", "2"], "--alpha"),
])
def test_usage_errors_exit_2_with_one_line(tmp_path: Path, capsys, argv, message) -> None:
    code, err = _run(capsys, "anova", str(DATA / "md_12_1.csv"), *argv, "-o",
                     str(tmp_path / "a.csv"))
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "a.csv").exists()


def test_bad_option_value_exits_2(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["anova", str(DATA / "md_12_1.csv"), "--dv", "rt", "--subject", "id", "--within",
              "angle", "--transform", "sqrt", "-o", str(tmp_path / "a.csv")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "invalid choice" in err and err.count("\n") == 1


def test_missing_file_is_a_usage_error(tmp_path: Path, capsys) -> None:
    code, err = _run(capsys, "anova", str(tmp_path / "none.csv"), "--dv", "rt", "--subject",
                     "id", "--within", "angle", "-o", str(tmp_path / "a.csv"))
    assert code == 2 and "none.csv: no such file" in err


def test_bad_values_exit_1_naming_file_and_row(tmp_path: Path, capsys) -> None:
    table = tmp_path / "t.csv"
    shutil.copy(DATA / "md_12_1.csv", table)
    text = table.read_text().splitlines()
    text[3] = text[3].rsplit(",", 1)[0] + ",fast"
    table.write_text("\n".join(text) + "\n")
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "noise", "-o", str(tmp_path / "a.csv"))
    assert code == 1 and err.count("\n") == 1
    assert f"{table}: column 'rt', data row 3: expected a finite number, got 'fast'" in err
    text[3] = text[3].rsplit(",", 1)[0] + ",inf"  # pandas reads inf as a number
    table.write_text("\n".join(text) + "\n")
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "noise", "-o", str(tmp_path / "a.csv"))
    assert code == 1 and err.count("\n") == 1
    assert f"{table}: column 'rt', data row 3: expected a finite number, got inf" in err
    src = pd.read_csv(DATA / "md_12_1.csv")
    src.loc[0, "rt"] = 0
    src.to_csv(table, index=False)
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "noise", "--transform", "log", "-o", str(tmp_path / "a.csv"))
    assert code == 1 and "rt: cannot log-transform: 1 of 60 values are <= 0" in err
    assert not (tmp_path / "a.csv").exists()


def test_outputs_may_not_overwrite_the_input(tmp_path: Path, capsys) -> None:
    table = tmp_path / "t.csv"
    shutil.copy(DATA / "md_12_1.csv", table)
    before = table.read_bytes()
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "-o", str(table))
    assert code == 2 and "overwrite the input" in err and table.read_bytes() == before


def test_empty_file_is_an_input_error(tmp_path: Path, capsys) -> None:
    table = tmp_path / "empty.csv"
    table.write_text("")
    code, err = _run(capsys, "anova", str(table), "--dv", "rt", "--subject", "id", "--within",
                     "angle", "-o", str(tmp_path / "a.csv"))
    assert code == 1 and f"{table}: cannot read as CSV" in err and err.count("\n") == 1


@pytest.mark.parametrize("option", ["-o", "--pairwise"])
def test_an_output_that_is_a_folder_is_a_usage_error(tmp_path: Path, capsys, option) -> None:
    folder = tmp_path / "out.csv"
    folder.mkdir()
    other = ["--pairwise", str(tmp_path / "p.csv")] if option == "-o" else [
        "-o", str(tmp_path / "a.csv")]
    code, err = _run(capsys, "anova", str(DATA / "md_12_1.csv"), "--dv", "rt", "--subject",
                     "id", "--within", "angle", option, str(folder), *other)
    assert code == 2 and f"{folder}: is a folder" in err and err.count("\n") == 1
    assert not (tmp_path / "a.csv").exists() and not (tmp_path / "p.csv").exists()


def test_homogeneity_option_decides_the_auto_transform(tmp_path: Path, capsys) -> None:
    import numpy as np
    from scipy import stats

    # 12 subjects x 4 skewed cells of one distribution: Levene rejects, Brown-Forsythe does not
    Y = np.exp(0.8 * np.random.default_rng(8).normal(size=(12, 4)))
    table = tmp_path / "t.csv"
    pd.DataFrame([{"s": i, "c": j, "y": Y[i, j]} for i in range(12) for j in range(4)]).to_csv(
        table, index=False)
    assert stats.levene(*Y.T, center="mean").pvalue < 0.05
    assert stats.levene(*Y.T, center="median").pvalue >= 0.05
    base = ["anova", str(table), "--dv", "y", "--subject", "s", "--within", "c",
            "--transform", "auto"]
    assert _run(capsys, *base, "-o", str(tmp_path / "bf.csv"))[0] == 0
    code, err = _run(capsys, *base, "--homogeneity", "levene", "-o", str(tmp_path / "lev.csv"))
    assert code == 0 and "transform log" in err
    assert pd.read_csv(tmp_path / "bf.csv")["transform"].tolist() == ["none"]
    assert pd.read_csv(tmp_path / "lev.csv")["transform"].tolist() == ["log"]
    with pytest.raises(SystemExit) as exc:
        main([*base, "--homogeneity", "bartlett", "-o", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--homogeneity" in err and err.count("\n") == 1
