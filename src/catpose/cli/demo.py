"""``catpose demo``: render the mug template at a pose with Mitsuba and write its depth.

Until the end-to-end pipeline lands this is the smallest real job exercising the
whole stack: the backend (libLLVM check, variant, threads), the geometry core
(NOCS normalisation, a similarity pose, back-projection) and Mitsuba ray casting,
with a self-check of the result against trimesh.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["add_parser", "run"]


def add_parser(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser(
        "demo",
        help="render the mug template with Mitsuba and write its depth image",
        description=(
            "Render the mug template (NOCS object frame) at a known pose with Mitsuba's LLVM "
            "backend and write the depth image (16-bit PNG in mm, float EXR in m), a preview, "
            "the posed mesh and the pose, then check the depth against trimesh ray casting."
        ),
    )
    parser.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="output folder (default: runs/demo)"
    )
    parser.add_argument(
        "--intrinsics", default="nocs-real", help="nocs-real | nocs-camera | fx,fy,cx,cy[,w,h]"
    )
    parser.add_argument(
        "--distance", type=float, default=0.6, help="object distance from the camera in m"
    )
    parser.add_argument(
        "--size", type=float, default=0.15, help="metric bounding-box diagonal in m"
    )
    parser.add_argument(
        "--samples-per-axis", type=int, default=2, help="n for n x n rays per pixel"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from catpose import backend
    from catpose.errors import InputError
    from catpose.geometry import (
        Intrinsics,
        Similarity,
        axis_angle_to_matrix,
        backproject,
        save_mesh,
    )
    from catpose.io.atomic import atomic_write_text, ensure_directory
    from catpose.io.exr import write_depth_exr
    from catpose.io.images import write_depth_png, write_depth_preview
    from catpose.render import raycast_depth
    from catpose.shapes import template

    if args.distance <= 0 or args.size <= 0:
        raise InputError("--distance and --size must be positive")
    out = ensure_directory(args.out)
    intrinsics = Intrinsics.parse(args.intrinsics)
    started = time.perf_counter()
    info = backend.init()
    print(
        f"backend: Mitsuba {info.mitsuba_version} ({info.variant}), Dr.Jit {info.drjit_version}, "
        f"{info.threads} threads, libLLVM {info.libllvm.major if info.libllvm else '-'}"
    )
    mesh = template("mug")
    # Upright on a table seen from 35 degrees above, turned 40 degrees about its axis:
    # object +y (up) maps to camera (0, -cos e, -sin e), i.e. up in the image.
    elevation, yaw = math.radians(35.0), math.radians(40.0)
    rotation = axis_angle_to_matrix(
        torch.tensor([math.pi + elevation, 0.0, 0.0])
    ) @ axis_angle_to_matrix(torch.tensor([0.0, yaw, 0.0]))
    pose = Similarity(torch.tensor(args.size), rotation, torch.tensor([0.02, 0.03, args.distance]))
    posed = pose.apply(mesh.vertices)
    print(
        f"mesh: mug template, {mesh.num_vertices} vertices, {mesh.num_faces} faces, "
        f"pose s={args.size:.3f} m, t=({0.02:.2f}, {0.03:.2f}, {args.distance:.2f}) m"
    )
    render_start = time.perf_counter()
    result = raycast_depth(posed, mesh.faces, intrinsics, samples_per_axis=args.samples_per_axis)
    render_ms = 1e3 * (time.perf_counter() - render_start)
    depth = result.depth.numpy()
    covered = depth > 0
    if not covered.any():
        raise InputError("the object is out of view; change --distance or --intrinsics")
    print(
        f"render: {intrinsics.width}x{intrinsics.height}, {args.samples_per_axis**2} rays/pixel, "
        f"{int(covered.sum())} pixels hit, "
        f"depth {depth[covered].min():.4f}-{depth[covered].max():.4f} m, "
        f"{render_ms:.0f} ms (including the BVH build)"
    )

    # Self-check: back-projected pixels must lie on the posed mesh (trimesh proximity).
    full = (result.coverage >= 1.0) & (result.depth > 0)
    points = backproject(result.depth, intrinsics, mask=full)
    posed_mesh = mesh.with_vertices(posed)
    import trimesh

    _, distance, _ = trimesh.proximity.closest_point(
        posed_mesh.to_trimesh(), points.double().numpy()
    )
    print(
        f"check: {len(points)} fully covered pixels back-projected; distance to the mesh "
        f"median {1e3 * np.median(distance):.3f} mm, 99th percentile "
        f"{1e3 * np.percentile(distance, 99):.3f} mm "
        f"(pixels straddling a depth edge average two surfaces)"
    )

    write_depth_png(out / "depth.png", depth)
    write_depth_exr(out / "depth.exr", depth)
    write_depth_preview(out / "depth_preview.png", depth)
    save_mesh(out / "mesh.obj", mesh)
    record = {
        "intrinsics": {
            "fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy,
            "width": intrinsics.width, "height": intrinsics.height,
        },
        "sRT": pose.matrix().tolist(),
        "mesh": "mesh.obj",
        "pixels_hit": int(covered.sum()),
        "max_backprojection_error_m": float(distance.max()),
    }  # fmt: skip
    atomic_write_text(out / "pose.json", json.dumps(record, indent=2) + "\n")
    print(
        f"wrote {out}/depth.png (uint16 mm), depth.exr (float32 m), depth_preview.png, "
        f"mesh.obj (object frame), pose.json (sRT object->camera) in "
        f"{time.perf_counter() - started:.1f} s"
    )
    return 0
