"""The experiment's design: which trials, in which order, with which seeds.

:func:`schedule` lays out the protocol's design: every factorial condition plus the baseline,
times the repetitions, in a seeded random order per participant. Each trial gets its own seed
(and its participant's), so its result does not depend on which other trials are simulated with
it.

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> trials = schedule(load_protocol(bundled_protocol_path()), participants=9, repetitions=3)
>>> len(trials), trials[0].participant, sorted({t.method for t in trials})
(432, 'P01', ['DC', 'PTGC', 'ePTGC'])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trialstats.errors import UsageError
from trialstats.protocol import Protocol

METHODS = ("DC", "PTGC", "ePTGC")


@dataclass(frozen=True)
class Trial:
    """One simulated trial: who, what condition, which repetition, when, which seed."""

    participant: str
    method: str
    delay_ms: float
    repetition: int
    order: int  # 1-based position in the participant's session
    n_trials: int  # trials in the participant's session
    seed: int
    person_seed: int

    @property
    def delay_label(self) -> int | float:
        """The delay in ms as file names and sidecars write it: 400, not 400.0."""
        return int(self.delay_ms) if float(self.delay_ms).is_integer() else self.delay_ms

    @property
    def stem(self) -> str:
        return (f"{self.participant}_t{self.order:02d}_{self.method}_{self.delay_label}ms"
                f"_r{self.repetition}")


def _design_keys(protocol: Protocol) -> tuple[str, str]:
    """The protocol's method and delay factors (by the analysis settings, else by name)."""
    design = protocol.design
    method = protocol.analysis.method_factor
    delay = protocol.analysis.delay_factor
    if method is None or delay is None or len(design.factors) != 2:
        raise UsageError(f"{protocol.path or '<protocol>'}: key 'design.factors': the simulator "
                         "needs exactly two factors, a method (levels among DC, PTGC, ePTGC, "
                         "with a reference) and a delay in ms")
    bad = [lv for lv in design.allowed_levels(method) if lv not in METHODS]
    if bad:
        raise UsageError(f"{protocol.path or '<protocol>'}: key 'design.factors' ({method}): "
                         f"the simulator knows the methods {list(METHODS)}, not {bad}")
    for lv in design.allowed_levels(delay):
        if isinstance(lv, str) or lv < 0:
            raise UsageError(f"{protocol.path or '<protocol>'}: key 'design.factors' ({delay}):"
                             f" expected delays in ms >= 0, got {lv!r}")
    return method, delay


def schedule(protocol: Protocol, participants: int = 9, repetitions: int = 3,
             seed: int = 0) -> list[Trial]:
    """Every participant's trials in a random order (seeded), participants in turn."""
    method_f, delay_f = _design_keys(protocol)
    design = protocol.design
    conditions = [(m, d) for m in design.factor(method_f).levels
                  for d in design.factor(delay_f).levels]
    if design.baseline is not None:
        conditions.append((design.baseline[method_f], design.baseline[delay_f]))
    root = np.random.SeedSequence(seed)
    people = root.spawn(participants)
    trials: list[Trial] = []
    for i, person in enumerate(people):
        order_seq, person_seq, *trial_seqs = person.spawn(2 + len(conditions) * repetitions)
        rng = np.random.default_rng(order_seq)
        cells = [(m, d, r) for r in range(1, repetitions + 1) for m, d in conditions]
        order = rng.permutation(len(cells))
        for pos, c in enumerate(order):
            m, d, r = cells[int(c)]
            trials.append(Trial(
                participant=f"P{i + 1:02d}", method=str(m), delay_ms=float(d), repetition=r,
                order=pos + 1, n_trials=len(cells),
                seed=int(trial_seqs[pos].generate_state(1)[0]),
                person_seed=int(person_seq.generate_state(1)[0])))
    return trials
