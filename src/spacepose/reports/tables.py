"""Markdown tables for reports: numbers formatted to a fixed number of digits, best cells in bold."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np


def format_number(value: Any, digits: int = 3) -> str:
    """Fixed-point with ``digits`` decimals for floats ("n/a" for NaN or None); others as str."""
    if value is None:
        return "n/a"
    if isinstance(value, (float, np.floating)):
        return "n/a" if not math.isfinite(float(value)) else f"{float(value):.{digits}f}"
    return str(value)


def markdown_table(
    headers: Sequence[str],
    rows: Sequence[Sequence[Any]],
    digits: Sequence[int] | int = 3,
    bold: dict[tuple[int, int], bool] | None = None,
) -> str:
    """A GitHub markdown table. ``digits`` per column (or one for all); ``bold`` marks (row, col)."""
    if isinstance(digits, int):
        digits = [digits] * len(headers)
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r, row in enumerate(rows):
        cells = []
        for c, value in enumerate(row):
            text = format_number(value, digits[c])
            if bold and bold.get((r, c)) and text != "n/a":
                text = f"**{text}**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def best_cells(rows: Sequence[Sequence[Any]], columns: dict[int, str]) -> dict[tuple[int, int], bool]:
    """Mark the best finite value per column: ``columns`` maps a column index to "max" or "min"."""
    marks: dict[tuple[int, int], bool] = {}
    for c, rule in columns.items():
        values = [float(r[c]) if r[c] is not None else float("nan") for r in rows]
        finite = [v for v in values if math.isfinite(v)]
        if not finite:
            continue
        best = max(finite) if rule == "max" else min(finite)
        for r, v in enumerate(values):
            if v == best:
                marks[(r, c)] = True
    return marks

