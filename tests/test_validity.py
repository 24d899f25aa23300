"""The validity filter: each rule at its boundary, several reasons, re-applying to a table."""

from __future__ import annotations

import io
import math

import pandas as pd
import pytest

from trialstats.protocol import Validity
from trialstats.validity import apply_validity, exclusion_message, exclusion_reasons

NAN = math.nan


def metrics(**kw):
    base = {"D2C": 900.0, "TCT": 60.0, "SE": 20.0, "avg_speed_kmh": 37.0,
            "max_offroad_s": 0.0, "rollover": False}
    return {**base, **kw}


@pytest.mark.parametrize(("offroad", "excluded"), [(4.9, False), (4.999, False), (5.0, True),
                                                   (5.1, True)])
def test_offroad_boundary(offroad: float, excluded: bool) -> None:
    assert exclusion_reasons(metrics(max_offroad_s=offroad)) == (["offroad"] if excluded else [])


@pytest.mark.parametrize(("kmh", "excluded"), [(17.9, True), (17.999, True), (18.0, False),
                                               (18.1, False)])
def test_speed_boundary(kmh: float, excluded: bool) -> None:
    assert exclusion_reasons(metrics(avg_speed_kmh=kmh)) == (["slow"] if excluded else [])


def test_thresholds_come_from_the_protocol() -> None:
    strict = Validity(max_offroad_s=2.0, min_avg_speed_kmh=40.0, rollover=False)
    assert exclusion_reasons(metrics(max_offroad_s=3.0), strict) == ["offroad", "slow"]
    assert exclusion_reasons(metrics(rollover=True), strict) == ["slow"]
    assert exclusion_reasons(metrics(rollover=True)) == ["rollover"]


def test_unfinished_is_not_also_slow() -> None:
    m = metrics(D2C=NAN, TCT=NAN, SE=NAN, avg_speed_kmh=NAN, max_offroad_s=6.0, rollover=True)
    assert exclusion_reasons(m) == ["offroad", "rollover", "unfinished"]


def test_messages() -> None:
    m = metrics(max_offroad_s=6.0, avg_speed_kmh=12.5)
    msg = exclusion_message(m, exclusion_reasons(m))
    assert msg == ("off the road for 6 s in one go (limit 5 s); average speed 12.5 km/h "
                   "(minimum 18 km/h)")
    assert exclusion_message(metrics(), []) == ""


def test_apply_validity_recomputes_and_keeps_errors() -> None:
    table = pd.DataFrame([
        {"file": "a.csv", **metrics(avg_speed_kmh=20.0), "valid": True, "exclusion": "",
         "message": ""},
        {"file": "b.csv", **metrics(max_offroad_s=3.0), "valid": True, "exclusion": "",
         "message": ""},
        {"file": "c.csv", "D2C": NAN, "TCT": NAN, "SE": NAN, "avg_speed_kmh": NAN,
         "max_offroad_s": NAN, "rollover": pd.NA, "valid": False, "exclusion": "error",
         "message": "c.csv: empty file"},
    ])
    out = apply_validity(table, Validity(max_offroad_s=2.5, min_avg_speed_kmh=25.0))
    assert list(out["exclusion"]) == ["slow", "offroad", "error"]
    assert list(out["valid"]) == [False, False, False]
    assert out["message"].iloc[2] == "c.csv: empty file"
    back = apply_validity(out)  # the defaults again
    assert list(back["valid"]) == [True, True, False]
    assert list(table["exclusion"]) == ["", "", "error"]  # input untouched


def test_apply_validity_reads_flags_of_a_table_read_as_text() -> None:
    # a metrics CSV read with dtype=str holds "False": not a rollover (bool("False") is True)
    text = ("file,TCT,avg_speed_kmh,max_offroad_s,rollover,valid,exclusion,message\n"
            "a.csv,60,30,0,False,True,,\nb.csv,60,30,0,True,False,rollover,x\n"
            "c.csv,60,30,0,,True,,\n")
    table = pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False)
    assert apply_validity(table)["exclusion"].tolist() == ["", "rollover", ""]

