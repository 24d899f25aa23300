"""The registry of measures: what a ``[metrics]`` entry's ``metric = "<kind>"`` can name.

Each :class:`Measure` states its unit, a one-sentence definition with its reference and J2944
options (the report prints it), its parameters with their defaults, the names of its further
results (``<key>_<what>`` columns), the direction in which it is better (for the normalized
scores; None: no direction, no score) and what it needs beyond the trial log (the gaze
companion, or the subject's baseline trials). The numbers come from the pure functions of
:mod:`trialstats.measures.core` and :mod:`trialstats.metrics`; computing them for a trial is
:mod:`trialstats.measures.plan`'s job. This module imports nothing heavy: the protocol parser
checks ``[metrics]`` against it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Param:
    """A parameter of a measure: its name, default (None: required or derived) and type.

    ``kind`` is one of ``positive`` (a number > 0), ``nonneg`` (>= 0), ``point`` ([x, y]),
    ``rect`` ([x0, y0, x1, y1], x0 < x1, y0 < y1), ``levels`` (a table factor -> level).
    """

    name: str
    default: Any
    kind: str
    doc: str


@dataclass(frozen=True)
class Measure:
    kind: str
    unit: str
    #: one sentence: the definition, its reference and the options J2944 asks to state;
    #: ``{name}`` fields are filled with the parameters (and ``{lane}``: the lane width)
    sentence: str
    params: tuple[Param, ...] = ()
    #: names of the further results, written as ``<key>_<name>`` columns
    extra: tuple[str, ...] = ()
    direction: str | None = None
    #: "log" (the trial log), "gaze" (its gaze companion), "baseline" (the subject's baseline
    #: trials too: a second pass over the table)
    needs: str = "log"

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)


_VEHICLE = Param("vehicle_width_m", 0.0, "nonneg",
                 "vehicle width (m); 0 = the logged reference point itself")
_LANE = Param("lane_width_m", None, "positive", "lane width (m); default: the route's width_m")

MEASURES: dict[str, Measure] = {m.kind: m for m in (
    Measure("D2C", "m²", "D2C, the deviation to the centreline, is the area between the driven "
            "path and the route centreline, integral |e| ds along the centreline from the start "
            "to the finish (Zhang et al., Section IV-C), in m²", direction="lower"),
    Measure("TCT", "s", "TCT, the task completion time, is the time from the first sample to "
            "the finish line, interpolated between samples (Zhang et al., Section IV-C), in s; "
            "over a region, the time spent in it", direction="lower"),
    Measure("SE", "deg", "SE, the steering effort, is the time-weighted mean of the absolute "
            "steering angle from the start to the finish (Zhang et al., Section IV-C), in deg",
            direction="lower"),
    Measure("MLP", "m", "MLP is the time-weighted mean lateral position of the logged vehicle "
            "position relative to the centreline, positive to the left (SAE J2944 10.1.2), "
            "in m"),
    Measure("SDLP", "m", "SDLP is the time-weighted standard deviation of lateral position of "
            "the logged vehicle position relative to the centreline with N - 1 (SAE J2944 "
            "10.1.3), in m", direction="lower"),
    Measure("lane_departures", "", "lane_departures counts the episodes with any part of a "
            "vehicle {vehicle_width_m:g} m wide beyond an edge of the {lane:g} m lane, start "
            "and end interpolated between samples (SAE J2944 lane exceedance), with their total "
            "time as the _time_s column",
            params=(_VEHICLE, _LANE), extra=("time_s",), direction="lower"),
    Measure("offroad_time", "s", "offroad_time is the total time with the logged position "
            "beyond the road edge (|e| > half the road width), interpolated between samples, "
            "in s", direction="lower"),
    Measure("SRR", "1/min", "SRR, the steering reversal rate, counts the reversals larger than "
            "{gap_deg:g} deg between stationary points of the steering angle low-pass filtered "
            "at {cutoff_hz:g} Hz by a 2nd-order Butterworth filter forwards and backwards, per "
            "minute (Markkula & Engström 2006, as in SAE J2944)",
            params=(Param("cutoff_hz", 0.6, "positive", "low-pass cut-off (Hz)"),
                    Param("gap_deg", 3.0, "positive", "smallest reversal (deg)"),
                    Param("resample_hz", None, "positive",
                          "resampling rate (Hz); default: the log's median rate"))),
    Measure("steering_entropy", "", "steering_entropy is the entropy (log base 9) of the "
            "errors of a 2nd-order Taylor prediction of the steering angle resampled every "
            "0.15 s, in nine bins with edges at ±0.5, ±1, ±2.5 and ±5 alpha, alpha the 90th "
            "percentile of the absolute errors of the same subject's {baseline_text} trials "
            "pooled (Nakayama et al. 1999)",
            params=(Param("baseline", None, "levels",
                          "the condition alpha comes from; default: design.baseline"),),
            direction="lower", needs="baseline"),
    Measure("TLC", "s", "TLC is the median over the samples of the first-order time to line "
            "crossing, the distance from the side of a {vehicle_width_m:g} m wide vehicle to "
            "the {lane:g} m lane's edge it moves towards divided by the lateral speed (van "
            "Winsum et al. 2000), samples without lateral motion left out, with the minimum as "
            "the _min column, in s", params=(_VEHICLE, _LANE), extra=("min",),
            direction="higher"),
    Measure("steering_rate", "deg/s", "steering_rate is the time-weighted mean absolute "
            "steering rate |d steer / dt|, the angle linear between samples, unfiltered, "
            "in deg/s"),
    Measure("speed_mean", "km/h", "speed_mean is the time-weighted mean speed from the logged "
            "positions (path length over time), in km/h"),
    Measure("speed_sd", "km/h", "speed_sd is the time-weighted standard deviation (N - 1) of "
            "the speed of each interval between samples from the logged positions, in km/h"),
    Measure("gaze_valid", "", "gaze_valid is the share of gaze samples of the gaze companion "
            "with both coordinates present", needs="gaze"),
    Measure("gaze_sd_x", "screen", "gaze_sd_x is the horizontal gaze dispersion, the standard "
            "deviation (N - 1) of the valid gaze samples' x in screen widths", needs="gaze"),
    Measure("gaze_sd_y", "screen", "gaze_sd_y is the vertical gaze dispersion, the standard "
            "deviation (N - 1) of the valid gaze samples' y in screen heights", needs="gaze"),
    Measure("PRC", "%", "PRC, percent road centre, is the share of valid gaze samples within "
            "{radius:g} screen units of the road-centre point ({centre_text}) (after Victor et "
            "al. 2005, on samples), in %",
            params=(Param("radius", 0.1, "positive", "circle radius (screen units)"),
                    Param("centre", (0.5, 0.5), "point", "road-centre point (screen units)")),
            needs="gaze"),
    Measure("gaze_dwell", "", "{key} is the dwell share, the share of valid gaze samples inside "
            "the screen rectangle {aoi_text}",
            params=(Param("aoi", None, "rect", "[x0, y0, x1, y1] in screen units (required)"),),
            needs="gaze"),
    Measure("fixations", "", "fixations counts the fixations found by the I-VT classifier "
            "(Salvucci & Goldberg 2000; velocity below {velocity_threshold:g} screen units/s "
            "for at least {min_duration_s:g} s), with their mean duration as the "
            "_mean_duration_s column",
            params=(Param("velocity_threshold", 1.0, "positive", "screen units per s"),
                    Param("min_duration_s", 0.1, "positive", "shortest fixation (s)")),
            extra=("mean_duration_s",), needs="gaze"),
)}

#: keys of a [metrics] entry that are not parameters of its measure
COMMON_KEYS = ("metric", "transform", "direction", "weight", "roi", "roi_length_m")


def known_kinds() -> str:
    """The registered kinds, for error messages."""
    return ", ".join(MEASURES)
