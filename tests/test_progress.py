"""The progress bar: drawn on a terminal's stderr only, never in the way of the items."""

from __future__ import annotations

import io
import sys

from trialstats._progress import progress, progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_no_bar_and_every_item_when_stderr_is_not_a_terminal(monkeypatch) -> None:
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    with progress_bar(10, "x") as set_done:
        assert set_done is None
    assert list(progress(iter(range(5)), 5, "x")) == [0, 1, 2, 3, 4]
    assert sys.stderr.getvalue() == ""


def test_a_bar_on_a_terminal_and_every_item_still(monkeypatch) -> None:
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert list(progress(iter(range(5)), 5, "reading logs")) == [0, 1, 2, 3, 4]
    with progress_bar(4, "simulating") as set_done:
        assert set_done is not None
        set_done(2)
        set_done(4)
    assert "reading logs" in term.getvalue() and "simulating" in term.getvalue()


#: the start of a script run in a fresh process (earlier tests leave threads, dask's, in this
#: one): stderr a terminal (``term``), and the threads alive at every fork (``forks``)
_ON_A_TERMINAL = """\
import io, os, sys, threading

class Terminal(io.StringIO):
    def isatty(self):
        return True

forks = []
os.register_at_fork(before=lambda: forks.append([t.name for t in threading.enumerate()]))
term = Terminal()
sys.stderr = term
"""


def _run_on_a_terminal(body: str) -> str:
    """``body`` run after :data:`_ON_A_TERMINAL` in a fresh interpreter; its stdout."""
    import subprocess
    import textwrap

    res = subprocess.run([sys.executable, "-c", _ON_A_TERMINAL + textwrap.dedent(body)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


def test_on_a_terminal_the_workers_are_forked_before_the_bar_starts_its_thread() -> None:
    """rich redraws a bar from a thread of its own: the local workers are forked before it
    starts (with only this thread alive a fork copies no lock another thread holds, and the
    pool is not moved to a forkserver, trialstats._pool.worker_context)."""
    out = _run_on_a_terminal("""\
        from trialstats.compute import Compute, map_ordered
        got = list(map_ordered(pow, range(8), context=2, compute=Compute("local", 2),
                               show_progress=True, description="squares"))
        sys.stderr = sys.__stderr__
        print(got == [2**k for k in range(8)], forks, "squares" in term.getvalue())
        """)
    # the results, two workers forked from this thread alone, the bar drawn
    assert out == "True [['MainThread'], ['MainThread']] True", out


def test_a_status_line_on_a_terminal_only_and_no_thread_left(monkeypatch) -> None:
    import threading

    from trialstats._progress import status

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    with status("loading the kernels"):
        pass
    assert sys.stderr.getvalue() == ""
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    before = threading.enumerate()
    with status("loading the kernels"):
        assert threading.enumerate() == before  # no redrawing thread: a fork may follow
        assert "loading the kernels" in term.getvalue()  # drawn before the work
    assert threading.enumerate() == before


def test_simulate_on_a_terminal_says_it_loads_the_kernels_and_still_forks_its_workers(
        tmp_path) -> None:
    """The status line before the simulator's workers start leaves no thread behind, so they
    are forked (inheriting the loaded kernels) rather than started by a forkserver."""
    out = _run_on_a_terminal(f"""\
        from trialstats.protocol import bundled_protocol_path, load_protocol
        from trialstats.sim import kernels
        from trialstats.sim.parallel import simulate_to_dir
        simulate_to_dir(load_protocol(bundled_protocol_path()), {str(tmp_path / "logs")!r},
                        participants=1, repetitions=1, seed=3, jobs=2)
        sys.stderr = sys.__stderr__
        print(forks, ("compiled kernels" in term.getvalue()) == kernels.ENABLED)
        """)
    assert out == "[['MainThread'], ['MainThread']] True", out
