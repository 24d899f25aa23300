"""trialstats.inputs: input resolution and output-location checks of every command."""

from __future__ import annotations

import doctest

import trialstats.inputs


def test_docstring_examples() -> None:
    result = doctest.testmod(trialstats.inputs, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
