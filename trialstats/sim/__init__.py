"""The bundled teleoperation simulator (DC, PTGC, ePTGC under round-trip delay).

It stages the study's human-in-the-loop experiment in software and writes trial logs in the
format ``trialstats metrics`` reads; it talks to the rest of the toolkit only through those
files. Mechanisms and parameters: ``docs/simulator.md``.

>>> from trialstats.sim import simulate_to_dir  # doctest: +SKIP
>>> simulate_to_dir(load_protocol(bundled_protocol_path()), "logs/")  # doctest: +SKIP
'simulated 432 trials (... finished, ... rolled over) into logs/'
"""

from trialstats.sim.config import SimConfig
from trialstats.sim.runner import (
           Trial,
           TrialResult,
           run_trials,
           schedule,
           simulate_batch,
           simulate_to_dir,
)

__all__ = ["SimConfig", "Trial", "TrialResult", "run_trials", "schedule", "simulate_batch",
           "simulate_to_dir"]
