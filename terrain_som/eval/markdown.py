"""Markdown tables of the evaluation reports (``report.md``, the BorealTC table)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def markdown_table(
    header: Sequence[str], rows: Iterable[Sequence[str]], align: Sequence[str] | None = None
) -> list[str]:
    """Lines of a Markdown table: the header, the rule, one line per row of cells.

    ``align`` gives each column's rule (``'---'`` left, ``'---:'`` right; default left).
    """
    rule = align if align is not None else ['---'] * len(header)
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join(rule) + '|']
    return lines + ['| ' + ' | '.join(row) + ' |' for row in rows]
