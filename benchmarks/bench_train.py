"""Training throughput of both stages of a recipe, in crops per second, with a breakdown.

Times ``--steps`` optimiser steps of stage 1 (DeformNet) and stage 2 (RegistrationNet,
DeformNet frozen) exactly as ``catpose train`` runs them (the stage's ``loss``, backward,
Adam), on scenes generated for the benchmark (``catpose synth`` + ``catpose coarse-pc``,
cached in ``--data``). The breakdown times the functions a step calls:

* data: reading crops and collating the batch;
* deform net / registration net: the networks' forward passes;
* surface sampling, chamfer (kNN), mesh regularisers (Laplacian, normal consistency);
* template views: posing and ray casting the deformed template (stage 2);
* contrastive loss, rendering loss (when the recipe weighs it);
* backward, optimiser.

``--compare-src DIR`` also runs the benchmark on another checkout's ``src`` (e.g. a
``git worktree`` of an older commit) with the same data, threads and steps, and prints
this tree's crops/s as a ratio to it: a baseline measured in the same run. The two trees
run ``--rounds`` times alternately, each round in fresh processes, and each stage's best
round on each side is compared (the rounds are printed too).

    .venv/bin/python benchmarks/bench_train.py [--recipe training/cpu.yaml] [--steps 20]
        [--data benchmarks/.data/train] [--compare-src /tmp/old/src [--rounds 3]]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

REGIONS = {
    # module attribute -> region name
    "stages.sample_surface": "surface sampling",
    "stages.surface_points": "surface sampling",
    "stages.chamfer_loss": "chamfer (kNN)",
    "stages.chamfer_distance": "chamfer (kNN)",
    "stages.mesh_laplacian_loss": "mesh regularisers",
    "stages.normal_consistency": "mesh regularisers",
    "stages.render_template_view": "template views",
    "stages.correspondence_contrastive_loss": "contrastive loss",
    "stages.geometric_consistency_loss": "rendering loss",
}


class Timers:
    """Accumulated wall time per region; a region entered inside another is not counted
    twice (the outer one is charged only for its own time)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []

    def wrap(self, fn, region: str):
        def timed(*args, **kwargs):
            frame = [region, time.perf_counter(), 0.0]
            self._stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                self._stack.pop()
                spent = time.perf_counter() - frame[1]
                self.total[region] += spent - frame[2]
                if self._stack:
                    self._stack[-1][2] += spent

        return timed

    def region(self, region: str, fn, *args, **kwargs):
        return self.wrap(fn, region)(*args, **kwargs)


def _generate(data: Path, scenes: int) -> None:
    """Synthesize the benchmark's scenes and their coarse clouds once."""
    if (data / "coarse" / "summary.json").is_file():
        return
    cli = [str(Path(sys.executable).with_name("catpose"))]
    spec = Path(__file__).resolve().parents[1] / "scenes" / "demo.yaml"
    subprocess.run(
        [*cli, "synth", "--spec", str(spec), "--out", str(data), "--num-scenes", str(scenes),
         "--seed", "424242", "--shape-split", "train", "--workers", "2", "--quiet"],
        check=True,
    )  # fmt: skip
    subprocess.run([*cli, "coarse-pc", "--data", str(data), "--views", "8", "--quiet"], check=True)


def _instrument(timers: Timers) -> None:
    import catpose.train.stages as stages

    for name, region in REGIONS.items():
        attr = name.split(".", 1)[1]
        if hasattr(stages, attr):
            setattr(stages, attr, timers.wrap(getattr(stages, attr), region))


def _run_stage(stage, config, train, steps: int, timers: Timers) -> dict:
    """``steps`` optimiser steps after a one-epoch warm-up; returns the timing record."""
    import torch

    from catpose.train.batches import collate_crops, epoch_batches

    net = stage.net
    net.forward = timers.wrap(
        net.forward, f"{'deform' if stage.name == 'deform' else 'registration'} net"
    )
    if hasattr(stage, "deform_net"):
        stage.deform_net.forward = timers.wrap(stage.deform_net.forward, "deform net")
    optimizer = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-4)
    # warm-up: one epoch (kernel compiles; what a stage remembers after its first epoch,
    # e.g. crops read and the frozen deformation, as in every later epoch of training)
    warmup = len(epoch_batches(train.categories, config.data.batch_size, config.seed, 0, 0, 1))
    batches = []
    epoch = 0
    while len(batches) < steps + warmup:
        batches += epoch_batches(train.categories, config.data.batch_size, config.seed, epoch, 0, 1)
        epoch += 1
    net.train()
    crops, elapsed = 0, 0.0
    for step, indices in enumerate(batches[: steps + warmup]):
        if step == warmup:
            timers.total.clear()
            start = time.perf_counter()
        batch = timers.region(
            "data", lambda idx=indices: collate_crops([train[i] for i in idx], idx)
        )
        loss, _ = stage.loss(batch, step)
        optimizer.zero_grad(set_to_none=True)
        timers.region("backward", loss.backward)
        timers.region("optimiser", optimizer.step)
        if step >= warmup:
            crops += len(indices)
    elapsed = time.perf_counter() - start
    parts = dict(timers.total)
    parts["other"] = max(0.0, elapsed - sum(parts.values()))
    return {
        "steps": steps,
        "crops": crops,
        "seconds": elapsed,
        "crops_per_s": crops / elapsed,
        "breakdown_ms_per_step": {k: 1e3 * v / steps for k, v in parts.items()},
    }


def measure(recipe: str, data: Path, steps: int, threads: int) -> dict:
    """Both stages' timing records (stage 2 starts from the untrained stage-1 network)."""
    import torch

    from catpose import backend
    from catpose.train import DeformStage, RegisterStage, load_config
    from catpose.train.config import config_to_dict
    from catpose.train.datasets import training_datasets

    torch.set_num_threads(threads)
    backend.init(threads=threads)
    config = load_config(recipe)
    torch.manual_seed(config.seed)
    train, _ = training_datasets(config, data, None)
    timers = Timers()
    _instrument(timers)
    deform = DeformStage(config)
    record = {"deform": _run_stage(deform, config, train, steps, timers)}
    state = {"model": deform.net.state_dict(), "config": config_to_dict(config)}
    torch.manual_seed(config.seed)
    register = RegisterStage(config, state)
    timers.total.clear()
    record["register"] = _run_stage(register, config, train, steps, timers)
    return record


def _print(record: dict, label: str, baseline: dict | None) -> None:
    for stage in ("deform", "register"):
        r = record[stage]
        ratio = ""
        if baseline is not None:
            ratio = f"  ({r['crops_per_s'] / baseline[stage]['crops_per_s']:.2f}x the baseline)"
        print(
            f"[{label}] stage {stage}: {r['crops_per_s']:.1f} crops/s, "
            f"{1e3 * r['seconds'] / r['steps']:.0f} ms/step{ratio}"
        )
        total = sum(r["breakdown_ms_per_step"].values())
        for name, ms in sorted(r["breakdown_ms_per_step"].items(), key=lambda kv: -kv[1]):
            base = ""
            if baseline is not None:
                old = baseline[stage]["breakdown_ms_per_step"].get(name)
                base = f"   baseline {old:7.1f} ms" if old is not None else ""
            print(f"    {name:20s} {ms:7.1f} ms  {100 * ms / total:5.1f} %{base}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="training/cpu.yaml")
    parser.add_argument("--data", type=Path, default=Path("benchmarks/.data/train"))
    parser.add_argument("--scenes", type=int, default=8, help="scenes generated into --data")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per stage")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compare-src", type=Path, help="another checkout's src/ (baseline)")
    parser.add_argument(
        "--rounds", type=int, default=3, help="with --compare-src: alternating rounds, best kept"
    )
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    _generate(args.data, args.scenes)
    if args.json:  # the subprocess form used by --compare-src
        print(json.dumps(measure(args.recipe, args.data, args.steps, args.threads)))
        return
    if args.compare_src is None:
        _print(measure(args.recipe, args.data, args.steps, args.threads), "this tree", None)
        return
    # Alternate the two trees, each in a fresh process, and keep each stage's best round:
    # this VM's speed drifts by a quarter within minutes.
    rounds: dict[str, list[dict]] = {"baseline": [], "this tree": []}
    for _ in range(args.rounds):
        rounds["baseline"].append(_measure_in_subprocess(args, args.compare_src))
        rounds["this tree"].append(_measure_in_subprocess(args, None))
    best = {side: _best_rounds(records) for side, records in rounds.items()}
    for side, records in rounds.items():
        shown = "; ".join(
            f"{stage} " + ", ".join(f"{r[stage]['crops_per_s']:.1f}" for r in records)
            for stage in ("deform", "register")
        )
        print(f"[{side}] crops/s per round: {shown}")
    _print(best["baseline"], f"baseline {args.compare_src}, best of {args.rounds}", None)
    _print(best["this tree"], f"this tree, best of {args.rounds}", best["baseline"])


def _measure_in_subprocess(args, src: Path | None) -> dict:
    """:func:`measure` in a fresh process, on ``src`` (another checkout's src/) or this tree."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src.resolve())
    out = subprocess.run(
        [sys.executable, __file__, "--recipe", args.recipe, "--data", str(args.data),
         "--steps", str(args.steps), "--threads", str(args.threads), "--json"],
        check=True, capture_output=True, text=True, env=env,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _best_rounds(records: list[dict]) -> dict:
    """Per stage, the round with the most crops/s."""
    return {
        stage: max((r[stage] for r in records), key=lambda r: r["crops_per_s"])
        for stage in ("deform", "register")
    }


if __name__ == "__main__":
    main()
