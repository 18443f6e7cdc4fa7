"""JSON files with catpose errors naming the path."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from catpose.errors import CorruptFileError, MissingFileError

__all__ = ["read_json"]


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file; :class:`MissingFileError` / :class:`CorruptFileError` otherwise."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CorruptFileError(path, f"cannot read as UTF-8 text ({exc})") from exc
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise CorruptFileError(path, f"not valid JSON ({exc})") from exc
