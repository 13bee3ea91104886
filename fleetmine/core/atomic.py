"""Outputs that appear whole or not at all (CONVENTIONS.md 11): write to a temporary name beside
the final path, rename when the writing finished, remove the temporary file on any error."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["replaced_when_done"]


@contextmanager
def replaced_when_done(path: str | os.PathLike[str], *, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (parent folders created); on a normal exit it
    replaces ``path``, on an exception it is removed and ``path`` is left as it was. ``suffix``
    keeps an extension that a writer needs (``.png`` for matplotlib)."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.partial-{os.getpid()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
