"""BOP scenewise datasets (``scene_camera.json``, ``scene_gt.json``, ``depth/``, ``mask_visib/``).

Units on disk: ``cam_t_m2c`` in millimetres, depth PNG values times ``depth_scale``
give millimetres; returned in metres. Rotations are row-major 3x3, OpenCV frame.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from catpose.errors import CorruptFileError
from catpose.geometry import Intrinsics
from catpose.io.images import read_depth_png, read_png
from catpose.io.jsonfile import read_json

__all__ = ["BopObject", "BopFrame", "read_bop_scene", "read_bop_depth", "read_bop_mask"]


@dataclass(frozen=True)
class BopObject:
    """One annotated object: model id, 4x4 model->camera pose (metres), its index in the frame."""

    obj_id: int
    pose: np.ndarray
    index: int


@dataclass(frozen=True)
class BopFrame:
    """A frame of a scene: id, intrinsics, depth scale (mm per unit) and objects."""

    image_id: int
    intrinsics: Intrinsics
    depth_scale: float
    objects: list[BopObject]


def read_bop_scene(
    scene_dir: str | os.PathLike, width: int = 640, height: int = 480
) -> list[BopFrame]:
    """All frames of a BOP scene folder, sorted by image id."""
    scene_dir = Path(scene_dir)
    camera_path, truth_path = scene_dir / "scene_camera.json", scene_dir / "scene_gt.json"
    cameras, truths = read_json(camera_path), read_json(truth_path)
    for path, data in ((camera_path, cameras), (truth_path, truths)):
        if not isinstance(data, dict) or not all(
            isinstance(key, str) and key.isdigit() for key in data
        ):
            raise CorruptFileError(path, "expected an object keyed by image ids (digits)")
    frames = []
    for key in sorted(cameras, key=int):
        cam = cameras[key]
        try:
            k = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)
            scale = float(cam.get("depth_scale", 1.0))
            intrinsics = Intrinsics.from_matrix(k, width, height)
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise CorruptFileError(camera_path, f"frame {key}: {exc!r}") from None
        if not (np.isfinite(scale) and scale > 0):
            raise CorruptFileError(camera_path, f"frame {key}: depth_scale must be positive")
        try:
            objects = []
            for index, entry in enumerate(truths.get(key, [])):
                pose = np.eye(4)
                pose[:3, :3] = np.asarray(entry["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
                pose[:3, 3] = np.asarray(entry["cam_t_m2c"], dtype=np.float64).reshape(3) / 1000.0
                objects.append(BopObject(int(entry["obj_id"]), pose, index))
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise CorruptFileError(truth_path, f"frame {key}: {exc!r}") from None
        frames.append(BopFrame(int(key), intrinsics, scale, objects))
    return frames


def read_bop_depth(scene_dir: str | os.PathLike, frame: BopFrame) -> np.ndarray:
    """The frame's depth in metres (``depth/NNNNNN.png`` times ``depth_scale`` mm)."""
    return read_depth_png(
        Path(scene_dir) / "depth" / f"{frame.image_id:06d}.png", frame.depth_scale
    )


def read_bop_mask(scene_dir: str | os.PathLike, frame: BopFrame, obj: BopObject) -> np.ndarray:
    """The visible mask of one object (``mask_visib/NNNNNN_KKKKKK.png``) as bool."""
    return (
        read_png(Path(scene_dir) / "mask_visib" / f"{frame.image_id:06d}_{obj.index:06d}.png") > 0
    )
