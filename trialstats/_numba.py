"""numba, an optional extra (``pip install 'trialstats[fast]'``), for the compiled kernels of
the simulator (:mod:`trialstats.sim.kernels`) and of the route projection
(:mod:`trialstats._route_kernels`): one switch and one way to fail for both.

With the environment variable ``TRIALSTATS_NUMBA`` set to ``0``, ``false``, ``no`` or ``off``,
or without numba, :func:`load` gives None and the callers run their numpy code (the same
results, slower). A numba that is installed but fails to load (e.g. llvmlite's library) gives
a warning and the same fallback: a broken install must not stop the command.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any

#: the values of ``TRIALSTATS_NUMBA`` that switch the kernels off
OFF_VALUES = ("0", "false", "no", "off")


def load(what: str) -> Any:
    """The numba module, or None (switched off, not installed, or failing to load: then one
    warning says that ``what`` runs its numpy code)."""
    if os.environ.get("TRIALSTATS_NUMBA", "1").strip().lower() in OFF_VALUES:
        return None
    try:
        import numba
    except ImportError:  # pragma: no cover - depends on the environment
        return None
    except Exception as exc:  # pragma: no cover - e.g. llvmlite's library fails to load
        warnings.warn(f"trialstats: numba could not be loaded ({type(exc).__name__}: {exc}); "
                      f"{what} runs its numpy code (the same results, slower)",
                      RuntimeWarning, stacklevel=3)
        return None
    return numba


def njit_cached(numba: Any, func: Callable[..., Any]) -> Callable[..., Any] | None:
    """``func`` compiled by numba with its disk cache (beside the module, or numba's per-user
    folder), without fast-math and with numpy's error model; None where numba finds no
    writable folder to cache it in (numba raises RuntimeError then), for the caller to
    decide: compile at every run, or run the numpy code."""
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(func)
    except RuntimeError:
        return None
