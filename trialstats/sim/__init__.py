"""The bundled teleoperation simulator (DC, PTGC, ePTGC under round-trip delay).

It stages the study's human-in-the-loop experiment in software and writes trial logs in the
format ``trialstats metrics`` reads; it talks to the rest of the toolkit only through those
files. Mechanisms and parameters: ``docs/simulator.md``. Modules: ``design`` (the schedule),
``runner`` (the batch loop), ``parallel`` (processes and files), ``vehicle``, ``network``,
``operator``, ``gaze``, ``guidance``, ``road``, ``writer``, ``config``; with numba, ``kernels``
(the compiled drop-ins) and ``fused`` (the vehicle's steps between two ticks in one call).

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> from trialstats.sim import simulate_to_dir
>>> simulate_to_dir(load_protocol(bundled_protocol_path()), "logs")  # doctest: +SKIP
'simulated 432 trials (423 finished, 9 rolled over, 0 unfinished) into logs'
"""

from trialstats.sim.config import SimConfig
from trialstats.sim.design import Trial, schedule
from trialstats.sim.parallel import simulate_to_dir
from trialstats.sim.runner import TrialResult, simulate_batch

__all__ = ["SimConfig", "Trial", "TrialResult", "schedule", "simulate_batch", "simulate_to_dir"]
