"""The report's content as data: sections of tables, figures and notes, rendered by one template."""

from __future__ import annotations

import base64
from dataclasses import dataclass, field

__all__ = ["Figure", "Section", "Table", "data_uri"]


def data_uri(data: bytes, mime: str) -> str:
    """``data:`` URI of ``data`` (images embedded in the HTML: no file beside it, no network)."""
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


@dataclass(frozen=True, kw_only=True)
class Table:
    """A table: ``header`` names the columns, each row has as many cells (strings)."""

    caption: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    numeric: bool = True  # right-align every column but the first

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.header):
                raise ValueError(f"table {self.caption!r}: row {row!r} has {len(row)} cells, header {len(self.header)}")


@dataclass(frozen=True, kw_only=True)
class Figure:
    """An embedded image (``src`` is a data URI) with its caption."""

    caption: str
    src: str
    alt: str
    wide: bool = False  # spans the page width


@dataclass(frozen=True, kw_only=True)
class Section:
    """One report section; ``missing`` lists what the section would show but the folder lacks."""

    id: str
    title: str
    intro: str = ""
    facts: tuple[tuple[str, str], ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[Figure, ...] = ()
    notes: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    subsections: tuple[Section, ...] = field(default_factory=tuple)
