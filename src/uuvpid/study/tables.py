"""Markdown tables and the number formats of the written reports (``report.md``, ``seeds.md``).

Plain string helpers, no numpy: `markdown_table` lays out one GitHub-flavoured table, `fmt`,
`fmt_pm` and `fmt_spread` write one number, a mean ± std and a mean ± std [min, max], with
``n/a`` for a missing or non-finite value (a controller whose every episode diverged).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["fmt", "fmt_pm", "fmt_spread", "markdown_table"]

_RULES = {None: "---", "l": ":---", "c": ":---:", "r": "---:"}


def fmt(x, spec: str = ".3g") -> str:
    """``format(x, spec)``, or ``n/a`` for None, NaN or an infinity."""
    return "n/a" if x is None or not math.isfinite(x) else format(x, spec)


def fmt_pm(mean, std, spec: str) -> str:
    """``mean ± std`` in one format; ``n/a`` when the mean is missing (a missing std alone reads
    ``mean ± n/a``)."""
    if mean is None or not math.isfinite(mean):
        return "n/a"
    return f"{format(mean, spec)} ± {fmt(std, spec)}"


def fmt_spread(mean, std, lo, hi, spec: str) -> str:
    """``mean ± std [lo, hi]`` in one format (e.g. across training seeds)."""
    return f"{fmt_pm(mean, std, spec)} [{fmt(lo, spec)}, {fmt(hi, spec)}]"


def _row(cells: Sequence) -> str:
    # an empty cell is written "| |", not "|  |"
    return "|" + "".join(f" {c} |" if c != "" else " |" for c in map(str, cells))


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], align: Sequence | None = None) -> str:
    """A Markdown table, its lines joined by ``\\n`` (no trailing newline).

    Parameters
    ----------
    header : sequence of str
        The column titles, n of them.
    rows : sequence of sequences
        Each row's n cells, written with ``str`` (format numbers before, e.g. with `fmt`).
    align : sequence, optional
        Per column None (default), ``"l"``, ``"c"`` or ``"r"``.

    Raises
    ------
    ValueError
        When a row or ``align`` does not have n entries, or an alignment is unknown.
    """
    n = len(header)
    align = [None] * n if align is None else list(align)
    if len(align) != n:
        raise ValueError(f"align: {len(align)} entries for {n} columns")
    if any(a not in _RULES for a in align):
        raise ValueError(f"align: entries must be None, 'l', 'c' or 'r', got {align}")
    lines = [_row(header), "|" + "".join(f"{_RULES[a]}|" for a in align)]
    for i, r in enumerate(rows):
        if len(r) != n:
            raise ValueError(f"rows[{i}]: {len(r)} cells for {n} columns")
        lines.append(_row(r))
    return "\n".join(lines)
