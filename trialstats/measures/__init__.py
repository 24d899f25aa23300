"""Driving-performance measures: a registry of pure functions behind the ``[metrics]`` table.

- :mod:`~trialstats.measures.registry`: what ``metric = "<kind>"`` can name, with its
  parameters, unit, direction and one-sentence definition;
- :mod:`~trialstats.measures.core`: the measures as pure functions on a trial's arrays;
- :mod:`~trialstats.measures.regions`: route regions (``roi``) on the arc length;
- :mod:`~trialstats.measures.plan`: a protocol's measures computed for a trial, and the second
  pass over the table that measures needing other trials (steering entropy) take.
"""

from trialstats.measures.registry import MEASURES, Measure, Param

__all__ = ["MEASURES", "Measure", "Param"]
