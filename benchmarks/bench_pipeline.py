"""Time per object of the inference pipeline on CPU: deformation, registration (test-time
groups), rendering, ICP refinement, with the ICP baseline run in the same process as the
reference. Target (issue 7): at most 500 ms per object in all (paper: 727 ms on an RTX
2080Ti). Networks are built from a recipe (weights do not change the cost).

    .venv/bin/python benchmarks/bench_pipeline.py [--recipe training/cpu.yaml] [--repeats 5]
"""

from __future__ import annotations

import argparse

import torch
from timing import best_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="training/cpu.yaml")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    from catpose import backend
    from catpose.eval.baselines import icp_baseline
    from catpose.geometry import Intrinsics, Similarity, TriangleMesh, sample_surface
    from catpose.models import DeformNet, RegistrationNet
    from catpose.pipeline import PoseEstimator
    from catpose.refine import refine_with_icp
    from catpose.shapes import template
    from catpose.train.config import load_config

    torch.set_num_threads(args.threads)
    backend.init(threads=args.threads)
    config = load_config(args.recipe)
    torch.manual_seed(0)
    estimator = PoseEstimator(
        DeformNet(config.deform.model),
        RegistrationNet(config.register.model),
        config,
        refine="none",
    )
    intrinsics = Intrinsics.nocs_real()
    tpl = template("mug")
    pose = Similarity(torch.tensor(0.15, dtype=torch.float64),
                      torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=torch.float64),
                      torch.tensor([0.02, 0.03, 0.7], dtype=torch.float64))  # fmt: skip
    g = torch.Generator().manual_seed(0)
    observed = pose.apply(sample_surface(tpl.vertices.double(), tpl.faces, 4000, g))
    observed = observed[observed[:, 2] < pose.translation[2]][: config.data.num_points]
    n = config.data.num_points
    points = observed[torch.randint(observed.shape[0], (n,), generator=g)].float()[None]
    vertices = tpl.vertices.float()[None]
    with torch.no_grad():
        deformed = vertices + estimator.deform_net(vertices, points)
        mesh = TriangleMesh(deformed[0].double(), tpl.faces)
        mesh_points = sample_surface(deformed, tpl.faces, config.register.mesh_points, g)

    def deform():
        with torch.no_grad():
            estimator.deform_net(vertices, points)

    def register():
        with torch.no_grad():
            estimator.registration_net(
                mesh_points, points, generator=torch.Generator().manual_seed(0)
            )

    def render():
        estimator.visible_points(pose, mesh, observed, intrinsics)

    visible = estimator.visible_points(pose, mesh, observed, intrinsics)

    def refine():
        refine_with_icp(pose, visible, observed)

    def whole():
        estimator.estimate_points(observed, intrinsics, "mug")

    def baseline():
        icp_baseline(tpl, observed)

    rows = [("deformation", deform), ("registration", register), ("rendering", render),
            ("ICP refinement", refine), ("ours (deform+register+render+score)", whole),
            ("ICP baseline", baseline)]  # fmt: skip
    times = {name: best_time(fn, args.repeats) for name, fn in rows}
    reference = times["ICP baseline"]
    m = config.register.model
    print(f"recipe {config.name}: N={n}, M={config.register.mesh_points}, K={m.k}, test G={m.test_groups} x K_g={m.test_group_size}, "
          f"render window {config.register.render.window}px; {args.threads} threads, best of {args.repeats}")  # fmt: skip
    for name, seconds in times.items():
        print(f"{name:<40} {seconds * 1e3:8.1f} ms  {seconds / reference:6.2f}x ICP baseline")
    total = times["ours (deform+register+render+score)"] + times["ICP refinement"]
    print(
        f"{'ours+icp per object':<40} {total * 1e3:8.1f} ms  (target <= 500 ms: {'met' if total <= 0.5 else 'missed'})"
    )


if __name__ == "__main__":
    main()
