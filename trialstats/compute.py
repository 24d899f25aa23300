"""Where the work runs: this machine's processes, a local dask cluster or a running scheduler.

One function, :func:`map_ordered`, runs ``func(context, item)`` for every item and yields the
results **in the order of the items**, whatever finishes first; the metrics table, the
simulator's folder writer, ``simulate-sweep`` and ``power`` use it with chunks of trials,
batches of trials, studies or (metric, participants) points as the items. Every task's
randomness is keyed by the task (the trial's seed, the study's seed, ``[seed, metric, n]``),
never by the worker it lands on, so the outputs are byte-identical on every scheduler and for
any number of workers (``docs/compute.md``).

Schedulers (``[compute] scheduler`` in the protocol, ``--scheduler`` on the commands):

* ``local``: forked worker processes of this machine (``workers`` of them), or this process;
* ``dask``: a :class:`distributed.LocalCluster` of ``workers`` single-threaded processes;
* an address such as ``tcp://10.0.0.5:8786``: a running ``dask.distributed`` scheduler (one
  started by hand, by dask-jobqueue on SLURM/PBS, or by a cloud service);
* in the Python API also a :class:`distributed.Client`.

``dask`` and ``distributed`` are the optional extra ``trialstats[dask]``.

>>> list(map_ordered(_scale, [1, 2, 3], context=10))
[10, 20, 30]
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from trialstats.errors import UsageError

T = TypeVar("T")
R = TypeVar("R")

#: ``[compute]`` keys of the protocol
COMPUTE_KEYS = ("scheduler", "workers", "chunk_size")
#: how long to try to reach a scheduler address before giving up
CONNECT_TIMEOUT = "10s"
INSTALL_HINT = "pip install 'trialstats[dask]' (or: pip install 'dask[distributed]')"
#: dask settings of the local cluster ``--scheduler dask`` starts (a running scheduler keeps
#: its own). dask's defaults poll more often than a cluster made for one command needs, with
#: its dashboard off: the event-loop health tick every 20 ms, the system monitor every 0.5 s,
#: the memory monitor every 0.1 s, and the workers' statistical profiler (every thread's stack
#: 100 times a second). Slower polls cost ~0.3 s less CPU per study of a small sweep
#: (bench_sweep.py's design, 20 studies on 2 workers: 37.4 s of CPU in two runs against 43-44 s
#: with the defaults; the profiler alone made no difference). The nanny's MALLOC_TRIM_THRESHOLD_
#: (hand freed memory back to the system at once) is unset too, as in that measurement.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "200ms",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


@dataclass(frozen=True)
class Compute:
    """How to run the parallel work. ``None`` fields take each command's default.

    ``scheduler``: ``local``, ``dask`` or a scheduler address (``tcp://host:port``; in the
    Python API also a ``distributed.Client``); ``workers``: worker processes (``local``,
    ``dask``; ignored for an address, whose cluster has its own); ``chunk_size``: items
    (trials, studies) per task.
    """

    scheduler: Any = "local"
    workers: int | None = None
    chunk_size: int | None = None

    def but(self, scheduler: Any = None, workers: int | None = None) -> Compute:
        """These settings with the command line's ``--scheduler`` / ``--jobs`` where given."""
        return Compute(self.scheduler if scheduler is None else check_scheduler(scheduler),
                       self.workers if workers is None else workers, self.chunk_size)

    @property
    def is_local(self) -> bool:
        return isinstance(self.scheduler, str) and self.scheduler == "local"


def check_scheduler(value: Any, where: str = "--scheduler") -> Any:
    """``value`` if it names a scheduler, else a one-line usage error.

    >>> check_scheduler("tcp://127.0.0.1:8786")
    'tcp://127.0.0.1:8786'
    >>> check_scheduler("cluster")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    trialstats.errors.UsageError: --scheduler: expected local, dask or a scheduler ... 'cluster'
    """
    if not isinstance(value, str):
        return value  # a distributed.Client (Python API)
    if value in ("local", "dask") or "://" in value:
        return value
    raise UsageError(f"{where}: expected local, dask or a scheduler address like "
                     f"tcp://host:8786, got {value!r}")


def parse_compute(raw: Any, where: str) -> Compute:
    """The protocol's ``[compute]`` table (absent: all defaults); errors name file and key."""
    if raw is None:
        return Compute()
    if not isinstance(raw, Mapping):
        raise UsageError(f"{where}: key 'compute': expected a table")
    unknown = sorted(set(raw) - set(COMPUTE_KEYS))
    if unknown:
        raise UsageError(f"{where}: unknown key 'compute.{unknown[0]}' (expected one of "
                         f"{', '.join(COMPUTE_KEYS)})")
    scheduler = raw.get("scheduler", "local")
    if not isinstance(scheduler, str):
        raise UsageError(f"{where}: key 'compute.scheduler': expected a string")
    scheduler = check_scheduler(scheduler, f"{where}: key 'compute.scheduler'")
    ints = {}
    for key in ("workers", "chunk_size"):
        value = raw.get(key)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool)
                                  or value < 1):
            raise UsageError(f"{where}: key 'compute.{key}': expected an integer >= 1")
        ints[key] = value
    return Compute(scheduler, ints["workers"], ints["chunk_size"])


def default_cores() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def chunked(items: Sequence[T], size: int) -> list[Sequence[T]]:
    """``items`` in consecutive chunks of ``size`` (the last may be shorter).

    >>> chunked([1, 2, 3, 4, 5], 2)
    [[1, 2], [3, 4], [5]]
    """
    return [items[i:i + size] for i in range(0, len(items), max(1, size))]


# -- progress from inside a task -------------------------------------------------------------
_LOCAL = threading.local()  # the running task's way of reporting progress (per thread)
_COUNTER: Any = None  # a forked worker's shared counter (local scheduler)


def tick(units: int = 1) -> None:
    """Report ``units`` of progress from inside a task (e.g. trials that just ended).

    Does nothing outside :func:`map_ordered`, so library code may always call it.
    """
    report = getattr(_LOCAL, "report", None)
    if report is not None:
        report(units)
    elif _COUNTER is not None:
        with _COUNTER.get_lock():
            _COUNTER.value += units


def _scale(context: int, item: int) -> int:  # the doctest's task
    return context * item


# -- local processes -------------------------------------------------------------------------
_CONTEXT: Any = None


def _init_local(context: Any, counter: Any) -> None:
    global _CONTEXT, _COUNTER
    _CONTEXT, _COUNTER = context, counter


def _run_local(func: Callable[[Any, Any], Any], item: Any) -> Any:
    return func(_CONTEXT, item)


def _run_dask(func: Callable[[Any, Any], Any], context: Any, item: Any, topic: str,
              index: int) -> tuple[Any, int]:
    """The task on a dask worker: its result and the units it ticked (the events that carry
    the ticks to the bar while it runs may arrive late; the count returned is exact)."""
    from distributed import get_worker

    worker = get_worker()
    ticked = [0]

    def report(k: int) -> None:
        ticked[0] += k
        # an event on the scheduler, which the client subscribes to
        worker.log_event(topic, [index, int(k)])

    _LOCAL.report = report
    try:
        return func(context, item), ticked[0]
    finally:
        _LOCAL.report = None


class _Bar:
    """Units done = units of the tasks finished + units ticked by tasks still running."""

    def __init__(self, set_done: Callable[[int], None] | None) -> None:
        self.set_done = set_done
        self.finished = 0
        self.ticked = 0
        self.lock = threading.Lock()
        #: dask: ticks per task still running (from events), and the tasks already counted
        self.live: dict[int, int] = {}
        self.counted: set[int] = set()

    def add_ticks(self, k: int) -> None:
        with self.lock:
            self.ticked += k

    def add_event(self, index: int, k: int) -> None:
        with self.lock:
            if index not in self.counted:  # a late event of a finished task: counted already
                self.live[index] = self.live.get(index, 0) + k

    def finish(self, index: int, ticks: int) -> None:
        with self.lock:
            self.live.pop(index, None)
            self.counted.add(index)
            self.finished += ticks

    def show(self, extra: int = 0) -> None:
        if self.set_done is not None:
            with self.lock:
                done = self.finished + self.ticked + sum(self.live.values())
            self.set_done(done + extra)


def map_ordered(func: Callable[[Any, T], R], items: Iterable[T], *, context: Any = None,
                compute: Compute | None = None, default_workers: int | None = None,
                units: Callable[[T], int] | None = None, total: int | None = None,
                description: str = "", show_progress: bool = False,
                alongside: Callable[[], object] | None = None) -> Iterator[R]:
    """``func(context, item)`` for every item, yielded in the items' order as soon as ready.

    ``context`` is sent to every worker once (the route, the protocol). ``compute`` says where
    (default: this machine, ``default_workers`` processes, else all cores; one worker: this
    process). At most a few tasks per worker are in flight, so results are never piled up
    (memory does not grow with the number of items). Progress: ``units(item)`` (default 1)
    counts when an item's task finishes and tasks may report more with :func:`tick`; the bar
    (total ``total``, default the sum of the units) is drawn on a terminal's stderr.
    ``func`` must be a module-level function (it is pickled to the workers).

    ``alongside``: work of this process that needs none of the results (``analyze`` imports
    its later stages there), run once in a thread of this process while the workers run:
    started when the first task is submitted (the local workers are forked by then, so no
    fork copies a lock the thread holds, such as a module's import lock) and waited for
    before the iteration ends. With one worker (this process) it is not run. Its errors are
    ignored: it is a head start, and whoever needs its result does the work again.
    """
    from trialstats._progress import progress_bar

    compute = compute or Compute()
    items = list(items)
    weight = units or (lambda _item: 1)
    if total is None:
        total = sum(weight(it) for it in items)
    side = _Alongside(alongside)
    with contextlib.ExitStack() as stack:
        bar = _Bar(None)
        shown: list[bool] = []

        def show_bar() -> None:
            if show_progress and not shown:
                shown.append(True)
                bar.set_done = stack.enter_context(progress_bar(total, description))

        def started() -> None:
            # once the first tasks are submitted: the local workers are forked by then, and
            # the bar (on a terminal, rich redraws it from a thread of its own) and the
            # alongside thread start after the fork, never beside it; a thread alive at the
            # fork would make the pool start from a forkserver instead (_pool.worker_context)
            show_bar()
            side.start()

        try:
            if compute.is_local:
                workers = compute.workers or default_workers or default_cores()
                if workers <= 1 or len(items) <= 1:
                    show_bar()
                    yield from _in_process(func, items, context, weight, bar)
                else:
                    yield from _local_pool(func, items, context, min(workers, len(items)),
                                           weight, bar, started)
            else:
                yield from _dask(func, items, context, compute, weight, bar, started)
        finally:
            side.join()


class _Alongside:
    """A function run once in a thread of this process (:func:`map_ordered`'s
    ``alongside``), from :meth:`start` until :meth:`join`."""

    def __init__(self, func: Callable[[], object] | None) -> None:
        self.func = func
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        if self.func is not None and self.thread is None:
            self.thread = threading.Thread(target=self._run, name="trialstats-alongside",
                                           daemon=True)
            self.thread.start()

    def _run(self) -> None:
        assert self.func is not None
        try:
            self.func()
        except Exception:  # a head start only: whoever needs the result does it again
            pass

    def join(self) -> None:
        if self.thread is not None:
            self.thread.join()


def _in_process(func: Callable[[Any, Any], Any], items: list[Any], context: Any,
                weight: Callable[[Any], int], bar: _Bar) -> Iterator[Any]:
    def report(k: int) -> None:
        bar.add_ticks(k)
        bar.show()

    previous = getattr(_LOCAL, "report", None)
    for item in items:
        _LOCAL.report = report
        try:
            result = func(context, item)
        finally:
            _LOCAL.report = previous
        bar.finished += weight(item)
        bar.show()
        yield result


def _local_pool(func: Callable[[Any, Any], Any], items: list[Any], context: Any, workers: int,
                weight: Callable[[Any], int], bar: _Bar,
                started: Callable[[], None]) -> Iterator[Any]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from trialstats._pool import stop_pool, worker_context

    # fork (where there is one) starts workers without importing everything again and hands
    # them the context without pickling it; a forkserver instead while other threads run
    # here (a dask client's, after a run on dask): a fork could copy a lock one of them holds
    ctx = worker_context()
    counter = (ctx or mp).Value("q", 0)
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_local,
                             initargs=(context, counter)) as pool:
        try:
            # with fork every worker is forked at the first submit (concurrent.futures)
            yield from _ordered(lambda _i, item: pool.submit(_run_local, func, item), items,
                                workers, weight, bar, lambda fs: wait(fs, 0.1, FIRST_COMPLETED),
                                lambda: counter.value, started=started)
        except BaseException:  # SIGTERM reaches only this process: end the workers now
            stop_pool(pool)
            raise


def _ordered(submit: Callable[[int, Any], Any], items: list[Any], workers: int,
             weight: Callable[[Any], int], bar: _Bar, wait_some: Callable[[list[Any]], Any],
             running_ticks: Callable[[], int], with_ticks: bool = False,
             started: Callable[[], None] | None = None) -> Iterator[Any]:
    """Keep ``3 * workers`` tasks in flight, yield their results in order. ``with_ticks``:
    a task's result is (result, units it ticked). ``started`` is called once the first
    tasks are submitted."""
    window = 3 * workers
    pending: collections.deque[tuple[int, Any, Any]] = collections.deque()
    todo = iter(enumerate(items))
    for index, item in todo:
        pending.append((index, item, submit(index, item)))
        if len(pending) >= window:
            break
    if started is not None:
        started()
    while pending:
        index, item, future = pending[0]
        while not future.done():
            wait_some([f for _, _, f in pending])
            bar.show(running_ticks())
        pending.popleft()
        result = future.result()  # a task's exception is raised here, in order
        if with_ticks:
            result, ticks = result
            bar.finish(index, ticks)
        with bar.lock:
            bar.finished += weight(item)
        bar.show(running_ticks())
        for nxt in todo:
            pending.append((*nxt, submit(*nxt)))
            break
        del future
        yield result


_TOPIC_COUNT = iter(range(1 << 62))


def _dask(func: Callable[[Any, Any], Any], items: list[Any], context: Any, compute: Compute,
          weight: Callable[[Any], int], bar: _Bar, started: Callable[[], None]) -> Iterator[Any]:
    try:
        import distributed
    except ImportError:
        raise UsageError(f"--scheduler {compute.scheduler}: dask.distributed is not installed; "
                         f"install it with {INSTALL_HINT}") from None
    with _client(compute, distributed) as client:
        topic = f"trialstats-progress-{os.getpid()}-{next(_TOPIC_COUNT)}"
        client.subscribe_topic(topic, lambda event: bar.add_event(*event[1]))
        try:
            # a list of one: scatter would send the parts of a tuple as separate objects;
            # hash=False: a key of its own, not one named by the content, which a previous run
            # with the same context may still be releasing on the scheduler (its tasks then
            # fail with "lost dependencies")
            shared = client.scatter([context], broadcast=True, hash=False)[0]
            n_workers = max(1, sum(client.nthreads().values()))

            def submit(index: int, item: Any) -> Any:
                # pure=False: two equal items are two tasks (and never merged)
                return client.submit(_run_dask, func, shared, item, topic, index, pure=False)

            def wait_some(futures: list[Any]) -> None:
                try:
                    distributed.wait(futures, timeout=0.1, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    pass

            yield from _ordered(submit, items, n_workers, weight, bar, wait_some,
                                lambda: 0, with_ticks=True, started=started)
        finally:
            client.unsubscribe_topic(topic)


class _client:
    """A Client for ``compute.scheduler``; a cluster or client made here is closed after."""

    def __init__(self, compute: Compute, distributed: Any) -> None:
        self.compute, self.distributed = compute, distributed
        self.owned: list[Any] = []

    def __enter__(self) -> Any:
        d, scheduler = self.distributed, self.compute.scheduler
        if isinstance(scheduler, d.Client):
            return scheduler
        if scheduler == "dask":
            import logging

            import dask.config

            from trialstats._scratch import scratch_folder

            # the workers keep their files in the scratch folder (dask's default: $TMPDIR):
            # one that cannot be used is a usage error here, not a worker failing to start
            scratch_folder()

            logging.getLogger("distributed").setLevel(logging.ERROR)
            # the workers are spawned with this configuration (the nanny hands it over)
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                cluster = d.LocalCluster(n_workers=self.compute.workers or default_cores(),
                                         threads_per_worker=1, processes=True,
                                         dashboard_address=None)
            self.owned.append(cluster)
            client = d.Client(cluster)
        else:
            try:
                client = d.Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise UsageError(f"--scheduler {scheduler}: cannot connect to a dask scheduler "
                                 f"there ({type(exc).__name__}: {exc})") from None
        self.owned.insert(0, client)
        return client

    def __exit__(self, *exc: object) -> None:
        for thing in self.owned:
            thing.close()


def auto_chunk(n: int, workers: int, per_worker: int = 32, lo: int = 16, hi: int = 64) -> int:
    """Items per task: several tasks per worker (they balance the load), within [lo, hi].

    >>> auto_chunk(2000, 2), auto_chunk(100, 1), auto_chunk(100_000, 2)
    (32, 16, 64)
    """
    return max(lo, min(hi, math.ceil(n / max(1, workers * per_worker))))
