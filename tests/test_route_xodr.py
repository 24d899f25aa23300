"""OpenDRIVE routes through the protocol: the ``[route] xodr`` keys, the Route they build, and
``trialstats analyze`` on logs driven along a lane of a map.

Known answers: the loop map's lane centre is two straights and two half circles whose radius
is the reference arc's plus half the lane width (closed form), and the synthetic logs' D2C, TCT
and SE are the values they were generated with.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xodrmaker as X

from trialstats.cli import main
from trialstats.errors import UsageError
from trialstats.protocol import LanePathEntry, load_protocol
from trialstats.route import Route
from trialstats.synth import (
    MetricTruth,
    WithinDesign,
    cell_means,
    compound_symmetry,
    simulate_trials,
    write_trial_logs,
)

DESIGN = """name = "lanes"
[design]
subject = "participant"
repetition = "repetition"
factors = [ { name = "assist", levels = ["off", "on"], reference = "off" } ]
"""


def write_protocol(folder: Path, route: str, xodr: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if xodr is not None:
        (folder / "map.xodr").write_text(xodr, encoding="utf-8")
    path = folder / "protocol.toml"
    path.write_text(DESIGN + "[route]\n" + route, encoding="utf-8")
    return path


def test_protocol_keys(tmp_path: Path) -> None:
    path = write_protocol(tmp_path, 'xodr = "map.xodr"\npath = [ { road = 1, lane = -1, '
                          's = [0.0, 50.0] }, { road = 10, lane = -1 } ]\n', X.junction_map())
    spec = load_protocol(path).route
    assert spec.xodr == tmp_path / "map.xodr" and spec.width_m is None
    assert spec.lane_path == (LanePathEntry("1", -1, (0.0, 50.0)), LanePathEntry("10", -1))


@pytest.mark.parametrize(("route", "message"), [
    ('xodr = "none.xodr"\npath = [ { road = 1, lane = -1 } ]',
     r"key 'route\.xodr': expected an existing OpenDRIVE file"),
    ('xodr = "map.xodr"', r"needs both 'route\.xodr' and 'route\.path'"),
    ('xodr = "map.xodr"\npath = []', r"key 'route\.path': expected a non-empty list"),
    ('xodr = "map.xodr"\npath = [ { road = 1 } ]', r"key 'route\.path\[0\]': expected a table"),
    ('xodr = "map.xodr"\npath = [ { road = 1, lane = 0 } ]',
     r"key 'route\.path\[0\]\.lane': expected a non-zero integer"),
    ('xodr = "map.xodr"\npath = [ { road = 1, lane = -1, s = [5, 2] } ]',
     r"key 'route\.path\[0\]\.s': expected \[from, to\] with 0 <= from < to"),
    ('xodr = "map.xodr"\npath = [ { road = 1, lane = -1, lanes = 2 } ]',
     r"unknown key 'route\.path\[0\]\.lanes'"),
    ('xodr = "map.xodr"\nsegments = [ { straight = 10.0 } ]\npath = [ { road = 1, lane = -1 } ]',
     r"key 'route\.segments' cannot be combined with 'route\.xodr'"),
    ('xodr = "map.xodr"\npath = [ { road = 1, lane = -1 } ]\nwidth_m = -3',
     r"key 'route\.width_m': expected a number > 0"),
])
def test_protocol_errors(tmp_path: Path, route: str, message: str) -> None:
    path = write_protocol(tmp_path, route + "\n", X.junction_map())
    with pytest.raises(UsageError, match=message):
        load_protocol(path)


def test_route_from_a_junction_map(tmp_path: Path) -> None:
    path = write_protocol(tmp_path, 'xodr = "map.xodr"\npath = [ { road = 1, lane = -1 }, '
                          '{ road = 10, lane = -1 }, { road = 2, lane = -1 } ]\n',
                          X.junction_map())
    route = Route.from_protocol(load_protocol(path))
    assert not route.closed
    assert route.width_m == pytest.approx(3.25)  # the lanes' width (test_opendrive)
    # points on the lane centre project onto it with e = 0
    s, e = route.project_path(route.xy[::7, 0], route.xy[::7, 1])
    assert np.abs(e).max() < 1e-9 and s == pytest.approx(route.s[::7], abs=1e-9)
    # width_m overrides the lanes' width
    path.write_text(path.read_text() + "width_m = 8.0\n")
    assert Route.from_protocol(load_protocol(path)).width_m == 8.0


def test_route_error_names_the_map_and_stops_before_any_trial(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_protocol(tmp_path / "logs", 'xodr = "map.xodr"\npath = [ { road = 1, lane = -1 }'
                          ', { road = 2, lane = -1 } ]\n', X.junction_map())
    with pytest.raises(UsageError, match=rf"^{tmp_path}/logs/map\.xodr: route\.path\[1\]"):
        Route.from_protocol(load_protocol(path))
    # the CLI: one line, exit 2, no output folder
    assert main(["metrics", str(tmp_path / "logs"), "--out", str(tmp_path / "m.csv")]) == 2
    assert not (tmp_path / "m.csv").exists()
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert "map.xodr: route.path[1] (road 2, lane -1) does not follow route.path[0]" in err


LOOP_RADIUS, LOOP_STRAIGHT = 30.0, 60.0
LOOP_ROUTE = 'xodr = "map.xodr"\npath = [ { road = 1, lane = -1 }, { road = 2, lane = -1 } ]\n'


def test_closed_loop_of_two_roads(tmp_path: Path) -> None:
    path = write_protocol(tmp_path, LOOP_ROUTE, X.loop_map(LOOP_RADIUS, LOOP_STRAIGHT))
    route = Route.from_protocol(load_protocol(path))
    assert route.closed
    # lane -1 lies outside the left turns: radius 30 + 3.5 / 2
    r = LOOP_RADIUS + 1.75
    assert route.length == pytest.approx(2 * LOOP_STRAIGHT + 2 * math.pi * r, abs=2e-3)
    assert len(route.curves) == 2
    # the lane centre's own curvature: 1 / r on both half circles
    assert all(c.radius == pytest.approx(r, rel=1e-9) for c in route.curves)
    assert route.curvature_at(np.array([10.0, 100.0])) == pytest.approx([0.0, 1 / r], rel=1e-9)
    # driven the other way round (lane 1, against s): right turns inside, radius 30 - 1.75
    write_protocol(tmp_path, 'xodr = "map.xodr"\npath = [ { road = 2, lane = 1 }, '
                   '{ road = 1, lane = 1 } ]\n')
    back = Route.from_protocol(load_protocol(path))
    assert back.closed and [c.direction for c in back.curves] == ["right", "right"]
    assert all(c.radius == pytest.approx(28.25, rel=1e-9) for c in back.curves)
    assert back.length == pytest.approx(2 * LOOP_STRAIGHT + 2 * math.pi * 28.25, abs=2e-3)
    assert [c.angle_deg for c in route.curves] == pytest.approx([180.0, 180.0], abs=0.5)
    assert route.width_m == pytest.approx(3.5)
    with pytest.raises(UsageError, match=r"route\.closed = true, but the lane centre"):
        write_protocol(tmp_path, 'xodr = "map.xodr"\nclosed = true\npath = [ { road = 1, '
                       'lane = -1 } ]\n')
        Route.from_protocol(load_protocol(path))


@pytest.mark.slow  # an end-to-end run of seconds: python -m pytest -m slow
def test_analyze_logs_driven_along_a_map_lane(tmp_path: Path) -> None:
    protocol = load_protocol(write_protocol(tmp_path / "proto", LOOP_ROUTE,
                                            X.loop_map(LOOP_RADIUS, LOOP_STRAIGHT)))
    design = WithinDesign.from_protocol(protocol)

    def truth(base: float, effect: float, sd: float) -> MetricTruth:
        mu = cell_means(design, base, main={"assist": np.array([effect, -effect])})
        return MetricTruth(mu, compound_symmetry(len(mu), sd, sd / 2), trial_sd=sd / 2)

    truths = {"D2C": truth(90.0, 10.0, 5.0), "TCT": truth(40.0, 2.0, 1.0),
              "SE": truth(10.0, 1.0, 0.5)}
    table = simulate_trials(design, truths, n_subjects=6, repetitions=2, seed=3)
    logs = tmp_path / "logs"
    written = write_trial_logs(table, protocol=protocol, folder=logs, seed=3)
    # the writer copies the map beside the protocol's copy, which names it relative to itself
    assert (logs / "map.xodr").read_text() == X.loop_map(LOOP_RADIUS, LOOP_STRAIGHT)
    assert main(["analyze", str(logs), "--out", str(tmp_path / "out")]) == 0
    metrics = pd.read_csv(tmp_path / "out" / "metrics.csv")
    # the map in the logs folder is an input of the protocol, not a trial: no row
    assert len(metrics) == len(written) == 24 and metrics["valid"].all()
    assert "map.xodr" not in set(metrics["file"])
    merged = metrics.merge(written, on="file", suffixes=("", "_true"))
    for name in ("D2C", "TCT", "SE"):
        assert merged[name].to_numpy() == pytest.approx(merged[f"{name}_true"].to_numpy(),
                                                        rel=1e-5)
    assert (tmp_path / "out" / "figures" / "route.png").is_file()
    anova = pd.read_csv(tmp_path / "out" / "anova.csv")
    assert set(anova["metric"]) >= {"D2C", "TCT", "SE"}


def test_the_worked_example_of_docs_protocol_md(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    section = text[text.index("### A route on an OpenDRIVE map"):]
    toml = section[section.index("```toml\n") + 8:]
    toml = toml[:toml.index("```")]
    xml = section[section.index("```xml\n") + 7:]
    xml = xml[:xml.index("```")]
    path = write_protocol(tmp_path, toml.removeprefix("[route]\n"), xml)
    route = Route.from_protocol(load_protocol(path))
    # the numbers the docs quote, from the closed form written there
    assert route.xy[0] == pytest.approx([0.0, -1.75], abs=1e-12)
    assert route.xy[-1] == pytest.approx([61.75, 50.0], abs=1e-12)
    assert route.length == pytest.approx(40 + 21.75 * math.pi / 2 + 30, abs=1e-3)
    assert round(route.length, 2) == 104.16
    assert route.width_m == 3.5 and not route.closed
    (curve,) = route.curves
    assert curve.radius == pytest.approx(21.75, rel=1e-9) and curve.direction == "left"


def test_a_centreline_csv_in_the_logs_folder_is_not_a_trial(tmp_path: Path) -> None:
    from trialstats.table import metrics_table

    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "centre.csv").write_text("x,y\n0,0\n50,0\n100,0\n")
    path = logs / "protocol.toml"
    path.write_text(DESIGN + '[route]\nwidth_m = 4.0\ncenterline_csv = "centre.csv"\n')
    table = metrics_table(logs, protocol=load_protocol(path), jobs=1)
    assert table.empty  # before, centre.csv was read as a trial log and excluded as an error


def test_simulated_logs_carry_the_map_their_protocol_names(tmp_path: Path) -> None:
    from trialstats.sim.writer import write_protocol as write_sim_protocol

    protocol = load_protocol(write_protocol(tmp_path / "proto", LOOP_ROUTE, X.loop_map()))
    write_sim_protocol(tmp_path / "sim", protocol)
    copied = load_protocol(tmp_path / "sim" / "protocol.toml")
    assert copied.route.xodr == tmp_path / "sim" / "map.xodr"
    assert (tmp_path / "sim" / "map.xodr").read_text() == X.loop_map()


def test_a_lane_that_tapers_to_nothing_needs_width_m(tmp_path: Path) -> None:
    # lane -2 narrows from 3.5 m to 0 over s = 50 ... 100 (3.5 - 3 * 3.5 ds^2 / 50^2 + ...)
    r = X.RoadMaker(1, 0.0, 0.0, 0.0).line(100.0)
    taper = X.width(0.0, 3.5) + X.width(50.0, 3.5, 0.0, -3 * 3.5 / 50 ** 2, 2 * 3.5 / 50 ** 3)
    r.lanes_xml = X.section(0.0, "", X.lane(-1, X.width(0.0, 3.5)) + X.lane(-2, taper))
    route = 'xodr = "map.xodr"\npath = [ { road = 1, lane = -2 } ]\n'
    path = write_protocol(tmp_path, route, X.document(r.xml()))
    with pytest.raises(UsageError, match=r"map\.xodr: route\.path\[0\] \(road 1, lane -2\) at "
                       r"s = 100: the lane centre is 0.00 m from the edge of the drivable lanes, "
                       r"so the road width for the off-road rule would be 0.00 m \(under 1 m\)"):
        Route.from_protocol(load_protocol(path))
    write_protocol(tmp_path, route + "width_m = 3.5\n")
    assert Route.from_protocol(load_protocol(path)).width_m == 3.5
    write_protocol(tmp_path, route.replace("-2 }", "-2, s = [0.0, 50.0] }"))
    assert Route.from_protocol(load_protocol(path)).width_m == pytest.approx(3.5)
