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
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorruptFileError(path, f"not valid JSON ({exc})") from exc
