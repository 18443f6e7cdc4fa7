"""Forward+backward time and peak memory of the networks on CPU, with ratios to a
baseline run in the same process.

Workload (issue 5): batch B = 8, N = 1024 observed points, a V = 2048-vertex template
(DeformNet) and M = 1024 mesh points (RegistrationNet, training-mode groups). Baseline:
a PointNet of the same widths (shared MLP 3-128-256-512 + max pool) on the same points,
forward+backward. Each network runs in its own subprocess so its peak RSS is its own.
Target: every network fits in 4 GB.

    .venv/bin/python benchmarks/bench_models.py [--repeats 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys

import torch
from timing import best_time


def _workload(name: str, batch: int) -> tuple[torch.nn.Module, callable]:
    from catpose.models import DeformNet, RegistrationNet, template_points

    g = torch.Generator().manual_seed(0)
    observed = 0.15 * torch.rand(batch, 1024, 3, generator=g) + torch.tensor([0.0, 0.0, 0.7])
    if name == "deform":
        net = DeformNet().train()
        vertices = template_points("mug", 2048)[None].expand(batch, -1, -1).contiguous()

        def step():
            net.zero_grad(set_to_none=True)
            net(vertices, observed).square().mean().backward()

    elif name == "register":
        net = RegistrationNet().train()
        mesh = template_points("mug", 1024)[None].expand(batch, -1, -1).contiguous()

        def step():
            net.zero_grad(set_to_none=True)
            out = net(mesh, observed)
            moved = out.similarity.apply(out.mesh_points)
            (out.weights * ((moved - out.observed_points) ** 2).sum(-1)).mean().backward()

    elif name == "register-infer":  # one object, test-time groups
        net = RegistrationNet().eval()
        mesh = template_points("mug", 1024)[None]

        def step():
            with torch.no_grad():
                net(mesh, observed[:1])

    else:  # the PointNet baseline
        net = torch.nn.Sequential(
            torch.nn.Linear(3, 128),
            torch.nn.ReLU(),
            torch.nn.Linear(128, 256),
            torch.nn.ReLU(),
            torch.nn.Linear(256, 512),
        )

        def step():
            net.zero_grad(set_to_none=True)
            net(observed).amax(dim=1).square().mean().backward()

    return net, step


def _child(name: str, batch: int, repeats: int, threads: int) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net, step = _workload(name, batch)
    seconds = best_time(step, repeats)
    baseline = best_time(_workload("baseline", batch)[1], repeats)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    params = sum(p.numel() for p in net.parameters())
    print(
        json.dumps(
            {
                "name": name,
                "s": seconds,
                "baseline_s": baseline,
                "peak_mib": peak_mib,
                "params": params,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child, args.batch, args.repeats, args.threads)
        return
    print(
        f"B={args.batch}, N=1024, V=2048 (DeformNet), M=1024 (RegistrationNet); "
        f"{args.threads} threads, best of {args.repeats}"
    )
    print(f"{'network':<16} {'fwd+bwd':>9} {'x PointNet':>11} {'peak RSS':>10} {'params':>9}")
    for name in ("deform", "register", "register-infer"):
        out = (
            subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--child",
                    name,
                    "--batch",
                    str(args.batch),
                    "--repeats",
                    str(args.repeats),
                    "--threads",
                    str(args.threads),
                ],
                check=True,
                capture_output=True,
                text=True,
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        row = json.loads(out)
        label = "fwd (B=1)" if name == "register-infer" else ""
        print(
            f"{name:<16} {row['s'] * 1e3:7.0f}ms {row['s'] / row['baseline_s']:10.1f}x "
            f"{row['peak_mib']:8.0f}MiB {row['params'] / 1e6:8.2f}M {label}"
        )
    print("target: peak RSS < 4096 MiB per network")


if __name__ == "__main__":
    main()
