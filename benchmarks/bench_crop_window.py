"""What one render-and-compare step's render costs against the pixels it renders.

Render-and-compare renders each object in a 64x64 crop (``ObjectCropRenderer``'s
window), one object at a time. This script times one differentiable crop render of a
posed template (``render(..., frame=pose)``: no BVH rebuild, the pose's gradient through
the renderer's silhouette-aware estimator) plus the backward pass of a weighted depth sum,
at windows of 64, 128 and 192 pixels a side, and prints each as a ratio to the 64x64 call
measured in the same run (each window timed alternately with it, best of ``--repeats``;
the 64x64 row, the window against itself, shows the run's noise).

A ratio near 1 at 4x or 9x the pixels says the step is bound by per-call overhead (Python,
torch and Dr.Jit operations and kernel launches), not by the pixels: several objects (or
hypotheses) rendered in one call of a larger window would then cost little more than
one. The last line prints that bound: four 64x64 calls against one call of 128x128. It
is a bound for the pixels only: four objects in one call also bring four meshes' faces
(the BVH) and silhouette edges (the edge samples), which this script does not add.

    .venv/bin/python benchmarks/bench_crop_window.py [--repeats 20] [--category mug]
"""

from __future__ import annotations

import argparse
import time

import torch

from catpose import backend
from catpose.geometry import Intrinsics, Similarity, axis_angle_to_matrix
from catpose.render import MitsubaDepthRenderer
from catpose.render.base import Window
from catpose.shapes import CATEGORIES, template

CAMERA = Intrinsics.nocs_real()
DISTANCE = 0.6
"""Camera-to-object distance (metres) of the posed template."""


def _step(renderer, vertices, faces, side: int, seed: list[int]):
    """One crop render + backward as a function: the template posed so that its
    projection spans ~70 % of a ``side x side`` window centred on the principal point."""
    scale = torch.tensor(0.7 * side * DISTANCE / CAMERA.fx, dtype=torch.float64)
    rotation = axis_angle_to_matrix(torch.tensor([0.5, 0.6, 0.0], dtype=torch.float64))
    x0 = int(round(CAMERA.cx)) - side // 2
    y0 = int(round(CAMERA.cy)) - side // 2
    window = Window(x0, y0, side, side)

    def run() -> None:
        translation = torch.tensor([0.0, 0.0, DISTANCE], dtype=torch.float64, requires_grad=True)
        frame = Similarity(scale, rotation, translation)
        seed[0] += 1
        out = renderer.render(vertices, faces, seed=seed[0], window=window, frame=frame)
        out.weighted_depth.sum().backward()

    return run


def _alternate(first, second, repeats: int) -> tuple[float, float]:
    """Best times of ``first`` and ``second`` called alternately (after a warm-up each)."""
    first(), second()
    best = [float("inf"), float("inf")]
    for _ in range(repeats):
        for index, fn in enumerate((first, second)):
            start = time.perf_counter()
            fn()
            best[index] = min(best[index], time.perf_counter() - start)
    return best[0], best[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed calls of each window")
    parser.add_argument(
        "--category", default="mug", choices=CATEGORIES, help="template to render (default: mug)"
    )
    args = parser.parse_args()
    info = backend.init()
    mesh = template(args.category)
    vertices, faces = mesh.vertices.double(), mesh.faces
    renderer = MitsubaDepthRenderer(CAMERA, spp=1)
    seed = [0]
    base = _step(renderer, vertices, faces, 64, seed)
    print(
        f"{args.category} template ({mesh.num_faces} faces), Mitsuba edge estimator, 1 spp; "
        f"backend {info.variant}, {info.threads} threads, torch serial as in render-and-compare"
    )
    print("window     pixels  best ms  ratio to 64x64 (same run, alternated)")
    best = {}
    with backend.serial_torch():
        for side in (64, 128, 192):
            t_base, best[side] = _alternate(
                base, _step(renderer, vertices, faces, side, seed), args.repeats
            )
            print(
                f"{side:3d}x{side:<3d} {side * side:9d} {1e3 * best[side]:8.2f}  {best[side] / t_base:.2f}"
            )
            if side == 128:
                four = 4 * t_base
    print(
        f"four 64x64 calls {1e3 * four:.2f} ms against one 128x128 call {1e3 * best[128]:.2f} ms: "
        f"{four / best[128]:.2f}x"
    )


if __name__ == "__main__":
    main()
