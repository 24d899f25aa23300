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
