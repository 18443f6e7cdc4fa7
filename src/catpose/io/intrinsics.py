"""Camera intrinsics named on a command line: a preset, a list of numbers or a JSON file.

The JSON file holds an object with ``fx, fy, cx, cy, width, height``, at its top level
or under an ``"intrinsics"`` key: ``catpose synth``'s ``FRAME_gt.json`` and ``catpose
estimate``'s own result JSON are both such files, so a frame of a synthetic folder, or
an image estimated before, can be estimated again with the camera it was taken with.
"""

from __future__ import annotations

import os
from pathlib import Path

from catpose.errors import CorruptFileError, InputError
from catpose.geometry.camera import Intrinsics
from catpose.io.jsonfile import read_json

__all__ = ["INTRINSICS_KEYS", "intrinsics_argument", "read_intrinsics"]

INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height")
"""The keys of an intrinsics object (pixels; the pixel-centre convention of
:mod:`catpose.geometry.camera`)."""


def read_intrinsics(path: str | os.PathLike) -> Intrinsics:
    """The intrinsics held by a JSON file.

    Args:
        path: A JSON file with an object of :data:`INTRINSICS_KEYS`, at its top level
            or under ``"intrinsics"`` (other keys are ignored).

    Returns:
        The :class:`~catpose.geometry.Intrinsics`.

    Raises:
        MissingFileError: No such file.
        CorruptFileError: Not JSON, no intrinsics object, a key missing, or a value that
            is not a valid focal length, principal point or image size.
    """
    path = Path(path)
    data = read_json(path)
    if isinstance(data, dict) and isinstance(data.get("intrinsics"), dict):
        data = data["intrinsics"]
    if not isinstance(data, dict):
        raise CorruptFileError(path, "expected a JSON object of camera intrinsics")
    missing = [key for key in INTRINSICS_KEYS if key not in data]
    if missing:
        raise CorruptFileError(
            path,
            f"intrinsics need {', '.join(INTRINSICS_KEYS)} (at the top level or under "
            f"'intrinsics'); missing {', '.join(missing)}",
        )
    values = {key: data[key] for key in INTRINSICS_KEYS}
    for key in ("width", "height"):  # 640.0 from another writer is still 640
        value = values[key]
        if isinstance(value, float) and value.is_integer():
            values[key] = int(value)
    try:
        return Intrinsics(**values)
    except InputError as exc:
        raise CorruptFileError(path, str(exc)) from None


def intrinsics_argument(text: str, image_size: tuple[int, int] | None = None) -> Intrinsics:
    """The intrinsics a command-line value names.

    Args:
        text: ``nocs-real``, ``nocs-camera``, ``fx,fy,cx,cy[,width,height]`` (see
            :meth:`~catpose.geometry.Intrinsics.parse`) or the path of a JSON file
            (:func:`read_intrinsics`; a value ending in ``.json`` is always a path).
        image_size: ``(width, height)`` of the image the camera took, the size of a
            ``fx,fy,cx,cy`` value (without it :meth:`~catpose.geometry.Intrinsics.parse`'s
            default, 640x480).

    Raises:
        InputError: A malformed preset or list of numbers.
        MissingFileError, CorruptFileError: As :func:`read_intrinsics`.
    """
    stripped = text.strip()
    if stripped.lower().endswith(".json") or Path(stripped).is_file():
        return read_intrinsics(stripped)
    if image_size is not None and len(stripped.split(",")) == 4:
        stripped = f"{stripped},{int(image_size[0])},{int(image_size[1])}"
    return Intrinsics.parse(stripped)
