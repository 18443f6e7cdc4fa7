"""Time per object of the inference pipeline on CPU: deformation, registration (test-time
groups), rendering, ICP refinement, with the ICP baseline run in the same process as the
reference. Target (issue 7): at most 500 ms per object in all (paper: 727 ms on an RTX
2080Ti). Networks are built from a recipe (weights do not change the cost).

    .venv/bin/python benchmarks/bench_pipeline.py [--recipe training/cpu.yaml] [--repeats 5]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from timing import best_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="training/cpu.yaml")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-startup", action="store_true", help="skip the start-up timing")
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

    refined = {
        name: PoseEstimator(estimator.deform_net, estimator.registration_net, config, refine=name)
        for name in ("icp", "select", "rc")
    }

    def whole_with(name):
        return lambda: refined[name].estimate_points(observed, intrinsics, "mug")

    rows = [("deformation", deform), ("registration", register), ("rendering", render),
            ("ICP refinement", refine), ("ours (deform+register+render+score)", whole),
            ("ours+icp (whole estimate)", whole_with("icp")),
            ("ours+select (whole estimate, mug: 4 starts)", whole_with("select")),
            ("ours+rc (whole estimate)", whole_with("rc")),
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
    rc = times["ours+rc (whole estimate)"]
    print(
        f"{'ours+rc per object':<40} {rc * 1e3:8.1f} ms  (target <= 300 ms: {'met' if rc <= 0.3 else 'missed'}; "
        "untrained networks on a synthetic mug: the Adam steps stop when the loss stalls, so "
        "the evaluation's s/object on real scenes is the number that counts)"
    )
    if not args.no_startup:
        _startup(config, estimator, args.threads)


def _startup(config, estimator, threads: int) -> None:
    """``catpose estimate`` start-up: a whole process on a demo-sized frame (imports,
    model load, kernel compiles; with Dr.Jit's kernel cache empty and warm; ``--refine
    none``, so that the frame's own work is small), and inside one process the model
    load and the first frame against the same frame again: the process's wall time less
    the second frame is its start-up."""
    import os
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    from catpose.pipeline import PoseEstimator
    from catpose.train.checkpoints import save_checkpoint
    from catpose.train.config import config_to_dict

    root = Path(__file__).resolve().parents[1]
    data = root / "benchmarks" / ".data" / "startup"
    if not (data / "0000_meta.txt").is_file():
        cli = str(Path(sys.executable).with_name("catpose"))
        subprocess.run(
            [cli, "synth", "--spec", str(root / "scenes" / "demo.yaml"), "--out", str(data),
             "--num-scenes", "1", "--seed", "515151", "--quiet"],
            check=True,
        )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        (run / "register").mkdir(parents=True)
        save_checkpoint(
            run / "register" / "best.ckpt",
            {"stage": "register", "model": estimator.registration_net.state_dict(),
             "deform_model": estimator.deform_net.state_dict(), "config": config_to_dict(config)},
        )  # fmt: skip
        command = [
            str(Path(sys.executable).with_name("catpose")), "estimate",
            "--depth", str(data / "0000_depth.png"), "--mask", str(data / "0000_mask.png"),
            "--meta", str(data / "0000_meta.txt"), "--intrinsics", "295.5,295.1,160.3,121.1,320,240",
            "--model", str(run), "--out", str(Path(tmp) / "poses.json"), "--refine", "none",
        ]  # fmt: skip
        objects = sum(
            1 for line in (data / "0000_meta.txt").read_text().splitlines() if line.strip()
        )
        env = dict(os.environ, CATPOSE_THREADS=str(threads))
        walls = {}
        for label, home in (
            ("empty kernel cache", Path(tmp) / "home"),
            ("warm kernel cache", None),
        ):
            if home is not None:
                home.mkdir()
            run_env = env if home is None else dict(env, HOME=str(home))
            start = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True, env=run_env)
            walls[label] = time.perf_counter() - start
        start = time.perf_counter()
        loaded = PoseEstimator.from_checkpoint(run, refine="none")
        load = time.perf_counter() - start
    from catpose.geometry import Intrinsics
    from catpose.instances import assign_categories
    from catpose.io.images import read_depth_png
    from catpose.io.nocs import read_nocs_mask, read_nocs_meta

    depth = torch.from_numpy(read_depth_png(data / "0000_depth.png"))
    mask = torch.from_numpy(read_nocs_mask(data / "0000_mask.png"))
    intrinsics = Intrinsics.parse("295.5,295.1,160.3,121.1,320,240")
    ids = [int(i) for i in np.unique(mask.numpy()) if 0 < i < 255]
    meta = read_nocs_meta(data / "0000_meta.txt")
    categories = assign_categories(ids, meta=meta).categories
    times = []
    for _ in range(2):
        start = time.perf_counter()
        loaded.estimate_frame(depth, mask, intrinsics, categories)
        times.append(time.perf_counter() - start)
    print(
        f"catpose estimate start-up ({objects} objects, --refine none): in one process the "
        f"model load {1e3 * load:.0f} ms, the first frame {times[0]:.2f} s, the same frame "
        f"again {times[1]:.2f} s"
    )
    for label, wall in walls.items():
        print(
            f"  whole process, {label}: {wall:.2f} s, of which start-up (imports, load, "
            f"compiles) {wall - times[1]:.2f} s"
        )


if __name__ == "__main__":
    main()
