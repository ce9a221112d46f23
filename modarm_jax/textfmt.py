"""Plain-text and markdown tables for the CLI, search results and reports."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["format_table"]


def format_table(rows: Sequence[Sequence], sep: str = "  ", md: bool = False) -> str:
    """Left-aligned columns; the first row is the header, underlined with dashes."""
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for k, r in enumerate(rows):
        cells = [str(c).ljust(w) for c, w in zip(r, widths, strict=True)]
        lines.append(("| " + " | ".join(cells) + " |") if md else sep.join(cells).rstrip())
        if k == 0:
            dash = ["-" * w for w in widths]
            lines.append(("| " + " | ".join(dash) + " |") if md else sep.join(dash))
    return "\n".join(lines)
