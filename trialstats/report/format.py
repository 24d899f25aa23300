"""Number formatting for the report: fixed rules, so the same numbers always print the same way.

APA style: p with three decimals and no leading zero (``p < .001`` below .001), F and t with
two decimals, effect sizes that cannot exceed 1 without a leading zero.

>>> fmt_p(0.0004), fmt_p(0.0234), fmt_num(-0.0001, 2), fmt_unit(0.75)
('< .001', '.023', '0.00', '.75')
>>> apa_f(1.5123, 12.098, 23.409, 0.00001, 0.7512)
'F(1.51, 12.10) = 23.41, p < .001, partial eta squared = .75'
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

DASH = "–"  # shown for a value that is not defined (NaN)


def _finite(x: object) -> bool:
    try:
        return math.isfinite(float(x))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def fmt_num(x: object, decimals: int = 2) -> str:
    """``x`` with ``decimals`` decimals; NaN as a dash; never ``-0.00``."""
    if not _finite(x):
        return DASH
    text = f"{float(x):.{decimals}f}"  # type: ignore[arg-type]
    if text.startswith("-") and float(text) == 0:
        text = text[1:]
    return text


def fmt_unit(x: object, decimals: int = 2) -> str:
    """A value in [-1, 1] (eta squared, epsilon) without its leading zero: ``.75``."""
    text = fmt_num(x, decimals)
    if text.startswith("0."):
        return text[1:]
    if text.startswith("-0."):
        return "-" + text[2:]
    return text


def fmt_p(p: object) -> str:
    """A p value as in APA tables: ``< .001`` or three decimals without the leading zero."""
    if not _finite(p):
        return DASH
    if float(p) < 0.001:  # type: ignore[arg-type]
        return "< .001"
    return fmt_unit(p, 3)


def p_phrase(p: object) -> str:
    """``p < .001`` or ``p = .023`` for running text."""
    text = fmt_p(p)
    if text == DASH:
        return "p undefined"
    return f"p {text}" if text.startswith("<") else f"p = {text}"


def fmt_pct(x: object) -> str:
    """A fraction as a whole percentage: 0.412 -> ``41``."""
    if not _finite(x):
        return DASH
    return fmt_num(100.0 * float(x), 0)  # type: ignore[arg-type]


def decimals_for(values: Iterable[Any]) -> int:
    """Decimals that give about three significant figures at the typical size of ``values``.

    >>> decimals_for([1520.0, 2100.0]), decimals_for([85.2, 90.1]), decimals_for([0.31])
    (0, 1, 3)
    """
    finite = [abs(float(v)) for v in values if _finite(v) and float(v) != 0]
    if not finite:
        return 2
    finite.sort()
    typical = finite[len(finite) // 2]
    return int(min(max(2 - math.floor(math.log10(typical)), 0), 4))


def apa_f(df1: float, df2: float, f: float, p: float, eta2_p: float) -> str:
    """An F test in APA style, with the (possibly corrected, hence fractional) dfs."""
    return (f"F({fmt_num(df1, 2)}, {fmt_num(df2, 2)}) = {fmt_num(f, 2)}, {p_phrase(p)}, "
            f"partial eta squared = {fmt_unit(eta2_p, 2)}")


