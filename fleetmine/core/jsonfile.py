"""Small JSON files that a stage reads back (summaries, ledgers of gathered results, annotation
files): one reader, so that every stage names the file and the problem the same way."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["read_json_object"]


def read_json_object(path: str | os.PathLike[str], error: type[Exception], what: str) -> dict[str, Any]:
    """The JSON object held in ``path``.

    Raises ``error`` (the calling stage's error class) naming the file and ``what`` it should be
    when the file cannot be read, is not JSON, or holds something other than an object."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise error(f"{str(path)!r} does not read as JSON ({what}): {err}") from err
    if not isinstance(data, dict):
        raise error(f"{str(path)!r} holds a JSON {type(data).__name__}, not {what} (a JSON object).")
    return data
