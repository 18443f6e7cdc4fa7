"""``catpose eval``: the paper's tables on a labelled folder."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser(
        "eval",
        help="evaluate pose, size and shape (NOCS metrics) on a labelled folder",
        description=(
            "Run the chosen methods on every instance of --data (a catpose synth folder or "
            "a NOCS folder) and write REPORT/metrics.json, REPORT/report.md, REPORT/mAP.png "
            "and box overlays. The icp method needs no model."
        ),
    )
    parser.add_argument("--data", type=Path, required=True, help="labelled folder")
    parser.add_argument(
        "--model", type=Path, help="training run folder (RUN) for the learned methods"
    )
    parser.add_argument("--out", type=Path, required=True, help="report folder")
    parser.add_argument(
        "--methods", default="ours,ours+icp,icp", help="comma-separated: ours, ours+icp, icp"
    )
    parser.add_argument(
        "--iou-mode", choices=("correct", "legacy"), default="correct", help="3D IoU convention"
    )
    parser.add_argument(
        "--max-items", type=int, default=0, help="evaluate at most this many instances (0: all)"
    )
    parser.add_argument(
        "--protocol", choices=("category", "instance"), default="category",
        help="category: category templates; instance: each instance's own mesh perturbed by a "
        "box-cage deformation as template (the paper's YCB-Video protocol)",
    )  # fmt: skip
    parser.add_argument(
        "--cage-strength", type=float, default=0.1,
        help="instance protocol: box-cage corner displacement, fraction of the extent (default 0.1)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from catpose.errors import InputError, MissingFileError
    from catpose.eval.evaluate import evaluate
    from catpose.eval.report import summary_table, write_report

    if not args.data.is_dir():
        raise MissingFileError(args.data)
    if args.max_items < 0:
        raise InputError("--max-items must be >= 0")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    if not methods:
        raise InputError("--methods is empty")
    if any(m != "icp" for m in methods):
        from catpose import backend

        backend.init()
    if args.cage_strength < 0:
        raise InputError("--cage-strength must be >= 0")
    evaluation = evaluate(
        args.data, args.model, methods, args.iou_mode, args.max_items, progress=not args.quiet,
        protocol=args.protocol, cage_strength=args.cage_strength,
    )  # fmt: skip
    metrics = write_report(evaluation, args.out, args.data, args.model)
    print(summary_table(metrics))
    print(f"report: {args.out / 'report.md'}")
    return 0
