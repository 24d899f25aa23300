"""The communication network: one FIFO queue per direction, vectorized over a batch of trials.

The study's network is a first-in-first-out pipeline whose length sets the delay (paper IV-A).
Here every packet gets an arrival time ``send + delay (+ jitter)``; arrival times are made
monotone with a running maximum, so a late packet holds back the ones behind it and nothing ever
overtakes (FIFO order). A receiver uses the newest packet that has arrived and was not lost.
Packets live in a ring buffer, so the memory is the queue's length, not the trial's.

>>> import numpy as np
>>> link = FifoLink(n=1, capacity=8, fields={"v": ()})
>>> for k in range(4):
...     link.send(t_send=0.1 * k, delay=np.array([0.2]), jitter=np.zeros(1),
...               lost=np.zeros(1, bool), v=np.array([float(k)]))
>>> link.receive(0.35)                  # packets 0 (0.2 s) and 1 (0.3 s) have arrived
array([ True])
>>> link.latest("v")
array([1.])
"""

from __future__ import annotations

import numpy as np

from trialstats.sim import kernels

_NO_JITTER = np.zeros(0)  # the kernel's "no jitter"


class FifoLink:
    """A batch of ``n`` FIFO queues carrying packets with the given fields.

    ``fields`` maps a name to the per-packet shape (``()`` for a scalar). ``capacity`` must exceed
    the number of packets in flight (delay / send period plus a margin). The scalar fields
    share one array (field, queue, slot), the others one (queue, slot, value), so that
    :meth:`receive` is one compiled loop with numba (:mod:`trialstats.sim.kernels`).
    """

    def __init__(self, n: int, capacity: int, fields: dict[str, tuple[int, ...]]) -> None:
        self.n = n
        self.capacity = capacity
        self._scalar = [name for name, shape in fields.items() if shape == ()]
        self._vector: dict[str, tuple[int, int, tuple[int, ...]]] = {}
        width = 0
        for name, shape in fields.items():
            if shape != ():
                size = int(np.prod(shape))
                self._vector[name] = (width, width + size, shape)
                width += size
        self.sbuf = np.zeros((len(self._scalar), n, capacity))
        self.vbuf = np.zeros((n, capacity, width))
        # the newest good packet's values, copied out so a full ring can never overwrite them
        self.scur = np.zeros((len(self._scalar), n))
        self.vcur = np.zeros((n, width))
        self._index = {name: i for i, name in enumerate(self._scalar)}
        self.arrival = np.full((n, capacity), np.inf)
        self.lost = np.zeros((n, capacity), dtype=bool)
        self.sent = 0  # packets sent so far (the same count in every queue of the batch)
        self.last_arrival = np.full(n, -np.inf)
        self.next = np.zeros(n, dtype=np.int64)  # index of the first packet not yet arrived
        self.good = np.full(n, -1, dtype=np.int64)  # newest arrived packet that was not lost
        self._rows = np.arange(n)
        self._due = np.inf  # no packet can arrive before this time

    def take(self, keep: np.ndarray) -> None:
        """Keep only the queues ``keep`` (the runner drops trials that have ended)."""
        # (contiguous, as the compiled loops that read them are compiled for)
        self.sbuf = np.ascontiguousarray(self.sbuf[:, keep])
        self.scur = np.ascontiguousarray(self.scur[:, keep])
        self.vbuf, self.vcur = self.vbuf[keep], self.vcur[keep]
        self.arrival, self.lost = self.arrival[keep], self.lost[keep]
        self.last_arrival, self.next, self.good = (self.last_arrival[keep], self.next[keep],
                                                   self.good[keep])
        n = len(keep)
        self.n = n
        self._rows = np.arange(n)
        self._due = -np.inf  # re-derived at the next receive

    def send(self, t_send: float, delay: np.ndarray, jitter: np.ndarray | None,
             lost: np.ndarray | bool, **values: np.ndarray | float) -> None:
        """Enqueue one packet per queue; ``|jitter|`` (s) adds to ``delay`` (None: no jitter).
        ``lost`` and the values may be scalars, the same for every queue."""
        k = self.sent
        slot = k % self.capacity
        if self.sent - int(self.next.min()) >= self.capacity:
            raise RuntimeError("FifoLink capacity exceeded: raise it (a bug, not a user error)")
        if kernels.ENABLED:
            arrival = np.empty(self.n)
            first = kernels.fifo_arrival(t_send, kernels.rows(delay, self.n),
                                         _NO_JITTER if jitter is None
                                         else kernels.rows(jitter, self.n),
                                         self.last_arrival, arrival)
            self._due = min(self._due, first)
        else:
            arrival = t_send + delay
            if jitter is not None:  # (adding zeros would not change a positive time)
                arrival = arrival + np.abs(jitter)
            arrival = np.maximum(arrival, self.last_arrival)
            self.last_arrival = arrival
            self._due = min(self._due, float(arrival.min()))
        self.arrival[:, slot] = arrival
        self.lost[:, slot] = lost
        for name, v in values.items():
            if name in self._index:
                self.sbuf[self._index[name], :, slot] = v
            else:
                lo, hi, _ = self._vector[name]
                self.vbuf[:, slot, lo:hi] = np.reshape(v, (self.n, hi - lo))
        self.sent += 1

    def receive(self, t: float) -> np.ndarray:
        """Take in every packet that has arrived by time ``t``; True where a new one came."""
        if t + 1e-9 < self._due:  # fast path: nothing can have arrived yet
            return np.zeros(self.n, dtype=bool)
        if kernels.ENABLED:
            fresh = np.empty(self.n, dtype=bool)
            self._due = kernels.fifo_receive(self.arrival, self.lost, self.next, self.good,
                                             self.sent, t, self.sbuf, self.scur, self.vbuf,
                                             self.vcur, fresh)
            return fresh
        before = self.good.copy()
        while True:
            pending = self.next < self.sent
            slot = self.next % self.capacity
            arrived = pending & (self.arrival[self._rows, slot] <= t + 1e-9)
            if not arrived.any():
                break
            ok = arrived & ~self.lost[self._rows, slot]
            if ok.any():
                rows = self._rows[ok]
                self.scur[:, rows] = self.sbuf[:, rows, slot[ok]]
                self.vcur[rows] = self.vbuf[rows, slot[ok]]
            self.good = np.where(ok, self.next, self.good)
            self.next = self.next + arrived
        pending = self.next < self.sent
        slot = self.next % self.capacity
        self._due = float(self.arrival[self._rows, slot][pending].min()) if pending.any() \
            else np.inf
        return self.good != before

    def latest(self, name: str) -> np.ndarray:
        """The field ``name`` of the newest good packet per queue (zeros before the first)."""
        if name in self._index:
            return self.scur[self._index[name]]
        lo, hi, shape = self._vector[name]
        return self.vcur[:, lo:hi].reshape(self.n, *shape)

    def scalar_index(self, name: str) -> int:
        """Where the scalar field ``name`` is in :attr:`sbuf` and :attr:`scur` (axis 0)."""
        return self._index[name]

    def vector_offset(self, name: str) -> int:
        """Where the vector field ``name`` starts in :attr:`vbuf` and :attr:`vcur` (last axis)."""
        return self._vector[name][0]

    def field_indices(self, names: tuple[str, ...]) -> np.ndarray:
        """:meth:`scalar_index` of each of ``names`` (int64)."""
        return np.array([self._index[name] for name in names], dtype=np.int64)

    @property
    def has_packet(self) -> np.ndarray:
        return self.good >= 0
