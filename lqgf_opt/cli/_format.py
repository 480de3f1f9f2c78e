"""Number columns for the command-line tables: decimal points line up.

A column is formatted with one number of decimals for all its entries,
chosen so that its largest entry shows ``digits`` significant digits; the
strings are then padded so that the decimal points fall in one place.
Columns whose range no fixed format can show (huge, or tiny against the
largest entry) fall back to scientific notation with aligned points.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

__all__ = ["align_points", "column_decimals", "number_column", "percent_column"]

#: Beyond these magnitudes a fixed-point column is unreadable; use 1.234e+20.
_FIXED_MAX = 1e12
_MAX_DECIMALS = 12


def align_points(cells: Sequence[str]) -> list[str]:
    """Pad strings so their decimal points (or number ends) share one column.

    The point of a cell is its first ``.``; a cell without one (``12``,
    ``nan``, ``1e-09``) aligns the end of its leading number part with the
    points of the others.  Every returned string has the same length.

    Examples
    --------
    >>> align_points(["1.5", "-10.25", "3", "7.5%"])
    ['  1.5 ', '-10.25', '  3   ', '  7.5%']
    """
    def point(cell: str) -> int:
        dot = cell.find(".")
        if dot >= 0:
            return dot
        i = 1 if cell[:1] in "+-" else 0
        while i < len(cell) and (cell[i].isdigit() or cell[i].isalpha() and cell[i] not in "eE%"):
            i += 1
        return i

    pts = [point(c) for c in cells]
    left = max(pts, default=0)
    padded = [" " * (left - p) + c for c, p in zip(cells, pts)]
    width = max((len(c) for c in padded), default=0)
    return [c.ljust(width) for c in padded]


def _decimals(values: Iterable[float], digits: int) -> int | None:
    """Decimals that give the largest |value| ``digits`` significant digits; None: use e-notation."""
    finite = [abs(v) for v in values if math.isfinite(v)]
    top = max(finite, default=0.0)
    if top == 0.0:
        return min(digits - 1, _MAX_DECIMALS)
    if top >= _FIXED_MAX:
        return None
    dec = digits - 1 - math.floor(math.log10(top))
    if dec > _MAX_DECIMALS:
        return None
    return max(dec, 0)


def number_column(values: Sequence[float], digits: int = 8, *, decimals: int | None = None) -> list[str]:
    """Format ``values`` as one column with aligned decimal points.

    Parameters
    ----------
    values : sequence of float
    digits : int
        Significant digits of the largest entry (default 8).
    decimals : int, optional
        Force this many decimals instead (used to share a format between columns).

    Returns
    -------
    list of str
        Equal-length strings.

    Examples
    --------
    >>> number_column([1836.625033, 2292.263972, 1.1e-12], digits=7)
    ['1836.625', '2292.264', '   0.000']
    """
    dec = _decimals(values, digits) if decimals is None else decimals
    if dec is None:
        cells = [f"{v:.{digits - 1}e}" for v in values]
    else:
        cells = [f"{v:.{dec}f}" for v in values]
    # "-0.000" reads as a sign that is not there
    return align_points([_unsigned_zero(c) for c in cells])


def _unsigned_zero(cell: str) -> str:
    """``-0.000`` reads as a sign that is not there: drop it when every shown digit is 0."""
    if cell.startswith("-") and not any(ch in "123456789" for ch in cell.split("e")[0]):
        return cell[1:]
    return cell


def column_decimals(values: Sequence[float], digits: int = 8) -> int | None:
    """The decimals :func:`number_column` would use (None: scientific notation)."""
    return _decimals(values, digits)


def percent_column(values: Sequence[float], decimals: int = 3) -> list[str]:
    """Percentages with a fixed number of decimals and aligned points, e.g. ``' 19.877%'``."""
    return align_points([_unsigned_zero(f"{v:.{decimals}f}%") if math.isfinite(v) else "n/a" for v in values])


def table(headers: Sequence[str], columns: Sequence[Sequence[str]], indent: str = "  ",
          gap: str = "  ") -> list[str]:
    """Lines of a table: the first column left-aligned, the others right-aligned under their headers.

    ``columns`` holds already formatted cells (e.g. from :func:`number_column`,
    whose cells have one length per column, so points stay aligned).

    Examples
    --------
    >>> table(["policy", "cost"], [["a", "bb"], number_column([1.5, 10.25], 4)])
    ['  policy   cost', '  a        1.50', '  bb      10.25']
    """
    widths = [max([len(h)] + [len(c) for c in col]) for h, col in zip(headers, columns)]
    def row(cells):
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:])]
        return (indent + gap.join([first, *rest])).rstrip()
    out = [row(list(headers))]
    for i in range(len(columns[0]) if columns else 0):
        out.append(row([col[i] for col in columns]))
    return out
