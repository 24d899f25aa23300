"""Protocol files: the study's protocol, defaults, and one-line errors naming file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from trialstats.errors import UsageError
from trialstats.protocol import Validity, bundled_protocol_path, load_protocol, parse_protocol

REPO = Path(__file__).resolve().parents[1]
MINIMAL = """\
[design]
subject = "driver"
repetition = "run"
factors = [{ name = "method", levels = ["A", "B"] }]
[route]
width_m = 4.0
segments = [{ straight = 100.0 }]
"""


def test_bundled_copy_is_identical() -> None:
    assert bundled_protocol_path().read_bytes() == (REPO / "protocols" / "eptgc.toml").read_bytes()


def test_study_protocol() -> None:
    p = load_protocol(REPO / "protocols" / "eptgc.toml")
    assert p.name == "eptgc"
    assert p.design.subject == "participant" and p.design.repetition == "repetition"
    assert p.design.factor_names == ["method", "delay_ms"]
    assert p.design.factor("method").levels == ("DC", "PTGC", "ePTGC")
    assert p.design.factor("method").reference == "DC"
    assert p.design.factor("delay_ms").levels == (200, 400, 600, 800, 1000)
    assert p.design.baseline == {"method": "DC", "delay_ms": 0}
    assert p.design.allowed_levels("delay_ms") == (200, 400, 600, 800, 1000, 0)
    assert p.design.allowed_levels("method") == ("DC", "PTGC", "ePTGC")
    assert p.validity == Validity(5.0, 18.0, True, None)
    assert p.metric("D2C").transform == "auto"
    assert p.analysis.method_factor == "method" and p.analysis.delay_factor == "delay_ms"
    assert p.route.width_m == 7.0 and p.route.closed is True
    assert p.path == (REPO / "protocols" / "eptgc.toml").resolve()


def test_defaults_of_a_minimal_protocol() -> None:
    p = parse_protocol(MINIMAL, "min.toml")
    assert p.name == "min"
    assert p.validity == Validity()
    assert p.validity.max_offroad_s == 5.0 and p.validity.min_avg_speed_kmh == 18.0
    assert p.validity.rollover is True and p.validity.rollover_roll_deg is None
    assert {m.transform for m in p.metrics.values()} == {"none"}
    assert p.analysis.alpha == 0.05 and p.analysis.p_adjust == "holm"
    assert p.analysis.homogeneity == "brown_forsythe"
    assert p.analysis.method_factor is None  # no factor has a reference level
    assert p.design.baseline is None
    assert p.route.start == (0.0, 0.0) and p.route.heading_deg == 0.0


def test_a_metrics_table_selects_the_metrics_and_shares_the_weight() -> None:
    assert list(parse_protocol(MINIMAL, "m.toml").metrics) == ["D2C", "TCT", "SE"]
    p = parse_protocol(MINIMAL + "[metrics]\nSE = {}\nTCT = { transform = 'log' }\n", "m.toml")
    assert list(p.metrics) == ["TCT", "SE"]  # in the canonical order, not the file's
    assert p.metrics["TCT"].transform == "log" and p.metrics["SE"].weight == 0.5
    with pytest.raises(UsageError, match=r"m.toml: key 'metrics': expected at least one"):
        parse_protocol(MINIMAL + "[metrics]\n", "m.toml")


def test_rollover_roll_threshold() -> None:
    p = parse_protocol(MINIMAL + "[validity]\nrollover_roll_deg = 60.0\n", "x.toml")
    assert p.validity.rollover_roll_deg == 60.0


@pytest.mark.parametrize(("text", "expected"), [
    ("colour = 1\n" + MINIMAL, r"unknown key 'colour'"),
    (MINIMAL.replace('run"', 'run"\nblock = 2'), r"unknown key 'design.block'"),
    (MINIMAL + "[validity]\nmax_offroad = 5\n", r"unknown key 'validity.max_offroad'"),
    (MINIMAL + "[metrics]\nD2C = { transform = 'sqrt' }\n", r"'metrics.D2C.transform'"),
    (MINIMAL + "[metrics]\nRMS = { transform = 'log' }\n",
     r"'metrics.RMS': 'RMS' is not a measure.*known: D2C, TCT, SE, MLP"),
    (MINIMAL + "[analysis]\nalpha = 1.5\n", r"'analysis.alpha'"),
    (MINIMAL + "[analysis]\np_adjust = 'tukey'\n", r"'analysis.p_adjust'"),
    (MINIMAL + "[analysis]\nhomogeneity = 'bartlett'\n",
     r"'analysis.homogeneity': expected one of 'brown_forsythe', 'levene'; got 'bartlett'"),
    (MINIMAL + "[validity]\nmax_offroad_s = -1\n", r"'validity.max_offroad_s': expected a "
                                                   r"number > 0"),
    (MINIMAL + "[validity]\nrollover = 'yes'\n", r"'validity.rollover': expected true or false"),
    (MINIMAL.replace("width_m = 4.0", "width_m = 'wide'"), r"'route.width_m': expected a number"),
    (MINIMAL.replace("width_m = 4.0\n", ""), r"missing required key 'route.width_m'"),
    (MINIMAL.split("[route]")[0], r"missing required table \[route\]"),
    (MINIMAL.replace('["A", "B"]', '["A"]'), r"'design.factors\[0\].levels'"),
    (MINIMAL.replace('["A", "B"]', '["A", "A"]'), r"distinct levels"),
    (MINIMAL.replace("straight = 100.0", "straight = 100.0, arc_radius = 5"),
     r"'route.segments\[0\]'"),
    (MINIMAL.replace("{ straight = 100.0 }", "{ arc_radius = 5.0, angle_deg = 0.0 }"),
     r"non-zero angle"),
    (MINIMAL.replace('levels = ["A", "B"] }', 'levels = ["A", "B"], reference = "C" }'),
     r"'design.factors\[0\].reference'"),
    (MINIMAL.replace('run"', 'run"\nbaseline = { colour = "A" }'), r"'design.baseline'"),
    (MINIMAL.replace('run"', 'run"\nbaseline = { method = "B" }'),
     r"'design.baseline': expected a condition outside the factorial .* \{method = 'B'\} is a "
     r"cell"),
    (MINIMAL + "[route.extra]\n", r"unknown key 'route.extra'"),
    ("[design\n", r"not valid TOML"),
    (MINIMAL.replace('["A", "B"]', '["A", nan]'), r"a finite number"),
    (MINIMAL.replace('["A", "B"]', '["A", " "]'), r"a non-empty string"),
])
def test_errors_name_file_and_key(text: str, expected: str) -> None:
    with pytest.raises(UsageError, match=expected) as exc:
        parse_protocol(text, "study.toml")
    msg = str(exc.value)
    assert msg.startswith("study.toml: ") and "\n" not in msg


def test_segments_and_csv_are_exclusive(tmp_path: Path) -> None:
    text = MINIMAL.replace("segments", 'centerline_csv = "c.csv"\nsegments')
    with pytest.raises(UsageError, match="exactly one of 'segments', 'centerline_csv' or 'xodr'"):
        parse_protocol(text, "p.toml", tmp_path)
    text = MINIMAL.replace("segments = [{ straight = 100.0 }]", 'centerline_csv = "c.csv"')
    with pytest.raises(UsageError, match=r"'route.centerline_csv': expected an existing file"):
        parse_protocol(text, "p.toml", tmp_path)
    (tmp_path / "c.csv").write_text("x,y\n0,0\n10,0\n")
    assert parse_protocol(text, "p.toml", tmp_path).route.centerline_csv == tmp_path / "c.csv"


def test_missing_protocol_file(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no such protocol file"):
        load_protocol(tmp_path / "none.toml")



def test_every_public_name_resolves_and_the_subpackages_are_exported() -> None:
    import trialstats
    import trialstats.stats
    import trialstats.synth

    for name in trialstats.__all__:
        assert getattr(trialstats, name) is not None
    missing = [n for n in (*trialstats.stats.__all__, *trialstats.synth.__all__)
               if n != "STATISTICS" and n not in trialstats.__all__]
    assert missing == []
    assert trialstats.MetricSpec is trialstats.protocol.MetricSpec  # run_analysis needs it
