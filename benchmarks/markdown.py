"""Reading the Markdown tables of the generated reports (the reports' own writers make them)."""

from __future__ import annotations

__all__ = ["cells", "table_at"]


def cells(line: str) -> list[str]:
    """The stripped cells of one table line ``| a | b |``: ``["a", "b"]``."""
    return [c.strip() for c in line.strip().strip("|").split("|")]


def table_at(lines: list[str], start: int) -> tuple[list[str], list[list[str]]]:
    """The header's cells and the body rows' cells of the first table at or after line ``start``.

    Raises:
        ValueError: no table starts at or after ``start``.
    """
    first = next((j for j in range(start, len(lines)) if lines[j].startswith("|")), None)
    if first is None:
        raise ValueError(f"no Markdown table at or after line {start + 1}")
    rows = []
    for line in lines[first + 2:]:  # past the header and its |---| line
        if not line.startswith("|"):
            break
        rows.append(cells(line))
    return cells(lines[first]), rows
