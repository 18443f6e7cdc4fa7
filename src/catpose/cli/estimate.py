"""``catpose estimate``: poses and sizes of the instances in one depth image."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["REFINE_CHOICES", "add_parser", "run"]

REFINE_CHOICES = ("none", "icp", "rc")
"""``--refine``: :data:`catpose.pipeline.REFINEMENTS`, spelt out so that ``--help`` and bad
arguments need no torch import (a test keeps the two equal)."""


def add_parser(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser(
        "estimate",
        help="estimate pose, metric size and shape of every instance in a depth image",
        description=(
            "Back-project the depth inside each instance of --mask, deform and register the "
            "category template with a trained model, and write the poses as JSON."
        ),
    )
    parser.add_argument(
        "--depth", type=Path, required=True, help="depth image: 16-bit PNG (mm) or EXR (m)"
    )
    parser.add_argument(
        "--mask",
        type=Path,
        required=True,
        help="instance mask PNG (ids 1..254; 0 and 255 background)",
    )
    parser.add_argument(
        "--intrinsics",
        default="nocs-real",
        help="nocs-real, nocs-camera or fx,fy,cx,cy[,width,height]",
    )
    parser.add_argument(
        "--category",
        required=True,
        help="category of the instances (bottle, bowl, camera, can, laptop, mug)",
    )
    parser.add_argument("--model", type=Path, required=True, help="training run folder (RUN)")
    parser.add_argument("--out", type=Path, required=True, help="result JSON")
    parser.add_argument(
        "--refine",
        choices=REFINE_CHOICES,
        default="icp",
        help="after registration: none, icp (ICP on the rendered visible points, Ours+ICP; "
        "the default: the best measured) or rc (render-and-compare through the model's "
        "renderer)",
    )
    parser.add_argument("--viz", type=Path, help="also write a box overlay PNG")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import json

    import numpy as np
    import torch

    from catpose import backend
    from catpose.errors import DegenerateInputError, InputError
    from catpose.geometry import Intrinsics
    from catpose.io.atomic import atomic_write_text, ensure_directory
    from catpose.io.depth import read_depth_image
    from catpose.io.nocs import read_nocs_mask
    from catpose.pipeline import MIN_OBSERVED_POINTS, PoseEstimator
    from catpose.shapes import category_info

    # Every input is checked before the model is loaded: a bad file fails in a second.
    info = category_info(args.category)
    depth = read_depth_image(args.depth)
    mask = read_nocs_mask(args.mask)
    text = args.intrinsics.strip()
    if len(text.split(",")) == 4:  # the image gives the size
        text = f"{text},{depth.shape[1]},{depth.shape[0]}"
    intrinsics = Intrinsics.parse(text)
    intrinsics.check_image(torch.from_numpy(depth), f"depth {args.depth}")
    if mask.shape != depth.shape:
        raise InputError(
            f"mask {args.mask} is {mask.shape[1]}x{mask.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]}"
        )
    ids = [int(i) for i in np.unique(mask) if i not in (0, 255)]  # both mean background
    if not ids:
        raise InputError(f"{args.mask}: no instance in the mask (only 0/255 background)")
    for instance in ids:
        count = int(((mask == instance) & (depth > 0)).sum())
        if count < MIN_OBSERVED_POINTS:
            raise DegenerateInputError(
                f"{args.mask}: instance {instance} has {count} pixels with depth; at least "
                f"{MIN_OBSERVED_POINTS} are needed to register the template"
            )
    ensure_directory(args.out.parent)
    backend.init()
    estimator = PoseEstimator.from_checkpoint(args.model, refine=args.refine)
    results, boxes = [], []
    for instance in ids:
        result = estimator.estimate(
            torch.from_numpy(depth), torch.from_numpy(mask == instance), intrinsics, info.name
        )
        results.append({"instance_id": instance, **result.to_dict()})
        srt, extents = result.box()
        boxes.append((srt, extents, (0, 220, 0)))
    from dataclasses import asdict

    atomic_write_text(
        args.out,
        json.dumps({"intrinsics": asdict(intrinsics), "instances": results}, indent=1) + "\n",
    )
    if args.viz is not None:
        from catpose.eval.plots import draw_boxes

        draw_boxes(depth, boxes, intrinsics, args.viz)
    for r in results:
        print(
            f"instance {r['instance_id']}: scale {r['scale']:.3f} m, size {np.round(r['size'], 3).tolist()} m, score {r['score']:.2f}"
        )
    return 0
