"""Terminal tables that never cut values: in a narrow terminal (80 columns) cells wrap or fold.

rich's default column overflow is an ellipsis ("0.3…"); ``no_cut`` switches every column to
``fold`` so that a value is always printed whole (over two lines if it must).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.table import Table

__all__ = ["no_cut"]


def no_cut(table: Table) -> Table:
    """``table`` with every column set to wrap/fold instead of cutting; returns the same table."""
    for column in table.columns:
        column.overflow = "fold"
        column.no_wrap = False
    return table
