"""Mesh files (OBJ, PLY) through trimesh, with catpose errors and atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from catpose.errors import CorruptFileError, InputError, MissingFileError
from catpose.geometry.mesh import TriangleMesh
from catpose.io.atomic import atomic_path

__all__ = ["load_mesh", "save_mesh", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".ply")


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unsupported mesh format {suffix or '(none)'}; use .obj or .ply")
    return suffix


def load_mesh(path: str | os.PathLike, dtype: torch.dtype = torch.float32) -> TriangleMesh:
    """Read a triangle mesh from an OBJ or PLY file.

    Vertex order is kept (no merging or reordering); polygons are triangulated; a
    file holding several objects is concatenated into one mesh.

    Raises:
        MissingFileError: the file does not exist.
        CorruptFileError: it cannot be parsed, has no faces, has vertices that are not
            3D or not finite, or all its faces have zero area.
    """
    import trimesh

    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        loaded = trimesh.load(path, file_type=suffix[1:], force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds
        raise CorruptFileError(path, f"cannot read as {suffix[1:].upper()} ({exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise CorruptFileError(path, "contains no triangles")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:  # e.g. an OBJ of 2-component vertices
        raise CorruptFileError(
            path, f"vertices must have 3 coordinates, got an array of shape {vertices.shape}"
        )
    if not np.isfinite(vertices).all():
        raise CorruptFileError(path, "has NaN or infinite vertex coordinates")
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise CorruptFileError(path, "has face indices outside the vertex list")
    corners = vertices[faces]
    doubled_areas = np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    if not doubled_areas.sum() > 0:  # single zero-area faces are harmless; all of them is not
        raise CorruptFileError(path, "every face has zero area (a degenerate mesh)")
    return TriangleMesh(torch.as_tensor(vertices, dtype=dtype), torch.as_tensor(faces))


def save_mesh(path: str | os.PathLike, mesh: TriangleMesh) -> Path:
    """Write a mesh as OBJ or PLY (binary), atomically. Returns the path."""
    path = Path(path)
    suffix = _suffix(path)
    tm = mesh.to_trimesh()
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            data = tm.export(file_type="ply", encoding="binary")
        else:
            data = tm.export(file_type="obj", include_normals=False, include_texture=False)
        mode = "wb" if isinstance(data, bytes) else "w"
        with open(tmp, mode) as handle:
            handle.write(data)
    return path


def load_point_cloud(path: str | os.PathLike, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Read the vertices of a PLY point cloud (e.g. ``coarse/<instance>.ply``) as ``(N, 3)``.

    Raises:
        MissingFileError: the file does not exist.
        CorruptFileError: it cannot be parsed, is empty, or has non-finite points.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds
        raise CorruptFileError(path, f"cannot read as a PLY point cloud ({exc})") from exc
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise CorruptFileError(path, "contains no points")
    if not np.isfinite(vertices).all():
        raise CorruptFileError(path, "has NaN or infinite coordinates")
    return torch.as_tensor(vertices, dtype=dtype)


__all__ += ["load_point_cloud"]
