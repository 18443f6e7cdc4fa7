"""``catpose eval`` outputs: ``metrics.json``, ``report.md``, ``mAP.png``, overlays."""

from __future__ import annotations

import json
from datetime import date
from pathlib import Path

import numpy as np

from catpose.eval.nocs_metrics import SUMMARY_METRICS
from catpose.io.atomic import atomic_write_text, ensure_directory
from catpose.machine import describe_machine, machine_line

__all__ = ["write_report", "summary_table"]


def _fmt(value: float) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.1f}"


def summary_table(metrics: dict) -> str:
    """The NOCS table (mAP %, mean over the classes) as Markdown."""
    head = [
        "method",
        *SUMMARY_METRICS,
        "CD (x1e-3)",
        "ADD AUC",
        "ADD-S AUC",
        "score AUC",
        "s/object",
        "failures",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in metrics["methods"].items():
        row = [name, *(_fmt(m["mean"][k]) for k in SUMMARY_METRICS), f"{m['mean']['CD']:.2f}",
               _fmt(m["mean"]["ADD_AUC"]), _fmt(m["mean"]["ADDS_AUC"]),
               _auc(m.get("score_auc_10deg5cm")),
               f"{m['seconds_per_object']:.2f}", str(m["failures"])]  # fmt: skip
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _auc(value) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.2f}"


def _ratio(deformed: float, template: float) -> str:
    ok = np.isfinite(deformed) and np.isfinite(template) and template > 0
    return f"{deformed / template:.2f}" if ok else "–"


def _shape_table(metrics: dict) -> str:
    """Template and deformed CD per category and their mean; ratio = deformed / template
    (the template column is the test instances' variety: how far they are from it)."""
    lines = ["| method | category | template CD | deformed CD | ratio |", "|---|---|---|---|---|"]
    for name, m in metrics["methods"].items():
        pairs = []
        for category, values in m["per_category"].items():
            tpl = m["template_CD"].get(category, float("nan"))
            pairs.append((tpl, values["CD"]))
            lines.append(
                f"| {name} | {category} | {tpl:.2f} | {values['CD']:.2f} | "
                f"{_ratio(values['CD'], tpl)} |"
            )
        finite = [(t, d) for t, d in pairs if np.isfinite(t) and np.isfinite(d)]
        if finite:
            t, d = np.mean([p[0] for p in finite]), np.mean([p[1] for p in finite])
            lines.append(f"| {name} | **mean** | {t:.2f} | {d:.2f} | {_ratio(d, t)} |")
    return "\n".join(lines)


def _per_category_table(metrics: dict) -> str:
    head = ["method", "category", *SUMMARY_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in metrics["methods"].items():
        for category, values in m["per_category"].items():
            lines.append(
                "| "
                + " | ".join([name, category, *(_fmt(values[k]) for k in SUMMARY_METRICS)])
                + " |"
            )
    return "\n".join(lines)


_ABLATION_ROWS = (
    ("ours", "full (Ours-M)"),
    ("ours+icp", "full (Ours-M) + ICP"),
    ("ours+rc", "full (Ours-M) + RC"),
    ("ours[template-views]", "template views only (no self-training through the renderer)"),
    ("ours+icp[template-views]", "template views only + ICP"),
    ("ours+rc[template-views]", "template views only + RC"),
    ("ours[paper-loss]", "the paper's loss alone (10 L_geo + 0.1 L_wcorr, no template views)"),
    ("ours+icp[paper-loss]", "the paper's loss alone + ICP"),
    ("ours+rc[paper-loss]", "the paper's loss alone + RC"),
    ("ours-nodef", "w/o deformation (DEF)"),
    ("ours[no-render]", "w/o rendering (REN): whole posed mesh in L_geo"),
    ("ours[no-register]", "w/o registration (REG): pose regressed from global features"),
    ("ours[points]", "Ours-P: 2048-point template, no mesh losses"),
    ("ours[mitsuba-interior]", "renderer: Mitsuba, interior gradients only"),
    ("ours[mitsuba-projective]", "renderer: Mitsuba projective sampling"),
    ("ours[softras]", "renderer: soft rasterizer"),
)


def ablation_table(metrics: dict) -> str:
    """Module ablation, training and renderer choice (the rows that were evaluated; a
    sibling run without a row of its own is named by its method key), or "" when no
    ablation was evaluated."""
    methods = metrics["methods"]
    if not any(k == "ours-nodef" or k.endswith("]") for k in methods):
        return ""
    head = ["variant", "IoU50", "IoU75", "5deg5cm", "10deg5cm", "CD (x1e-3)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    known = dict(_ABLATION_ROWS)
    rows = [*_ABLATION_ROWS, *((k, k) for k in methods if k.endswith("]") and k not in known)]
    for key, label in rows:
        m = methods.get(key)
        if m is None:
            continue
        values = [_fmt(m["mean"][k]) for k in ("IoU50", "IoU75", "5deg5cm", "10deg5cm")]
        lines.append("| " + " | ".join([label, *values, f"{m['mean']['CD']:.2f}"]) + " |")
    return "\n".join(lines)


def write_report(evaluation, out: Path, data: Path, model: Path | None, overlays: int = 4) -> dict:
    """Write ``metrics.json``, ``report.md``, ``mAP.png`` (+ ``mAP_<method>.png``) and
    ``overlays/*.png`` (prediction green, ground truth white) into ``out``.

    ``metrics.json`` gains ``machine`` (:func:`catpose.machine.describe_machine`: the
    processor, its cores, the threads and the libraries' versions), which ``report.md``
    names under the table: timings and trained weights depend on it."""
    from catpose.eval.plots import draw_boxes, plot_ap_curves
    from catpose.io.nocs import read_frame_depth

    out = ensure_directory(out)
    metrics = {**evaluation.metrics(), "machine": describe_machine()}
    atomic_write_text(out / "metrics.json", json.dumps(_finite(metrics), indent=1) + "\n")
    main = "ours" if "ours" in evaluation.methods else next(iter(evaluation.methods))
    for name in evaluation.methods:
        curves = evaluation.curves(name)
        plot_ap_curves(
            curves,
            out / ("mAP.png" if name == main else f"mAP_{name.replace('+', '_')}.png"),
            title=name,
        )
    overlay_dir = ensure_directory(out / "overlays")
    for frame, record in list(evaluation.frames.items())[:overlays]:
        folder, name = (data / frame).parent, Path(frame).name
        try:
            depth = read_frame_depth(folder, name)
        except Exception:  # noqa: BLE001 - overlays are a courtesy
            continue
        boxes = []
        for inst in record["instances"]:
            if inst["method"] == main:
                boxes.append((inst["truth_srt"], inst["truth_extents"], (255, 255, 255)))
                boxes.append((inst["srt"], inst["extents"], (0, 220, 0)))
        draw_boxes(
            depth,
            boxes,
            record["intrinsics"],
            overlay_dir / f"{frame.replace('/', '_')}_{main.replace('+', '_')}.png",
        )
    text = [
        f"# catpose evaluation ({date.today().isoformat()})",
        "",
        f"Data: `{data}` ({metrics['instances']} instances); model: `{model}`; protocol: "
        f"**{evaluation.protocol}**; IoU mode: **{evaluation.iou_mode}**"
        + (
            " (the reference code's axis behaviour, comparable with published tables)"
            if evaluation.iou_mode == "legacy"
            else " (per-axis extents)"
        )
        + f"; observed points per instance: **{evaluation.observed_points}**"
        + (
            f"; **{evaluation.workers} worker processes** (s/object: the wall time over the "
            "instances, the throughput)"
            if evaluation.workers > 1
            else ""
        ),
        "",
        "## NOCS metrics (mAP %, mean over classes)",
        "",
        summary_table(metrics),
        "",
        f"Machine: {machine_line(metrics['machine'])} (s/object, and the weights a run "
        "trains, depend on the processor).",
        "",
        "## Per category",
        "",
        _per_category_table(metrics),
        "",
        'score AUC: ROC AUC of each method\'s score for "within 10 deg 5 cm" (0.5: the score '
        "does not rank; the AP columns rank detections by it).",
        "",
        "## Shape: Chamfer distance x1e-3 to the true instance (normalised frame)",
        "",
        _shape_table(metrics),
        "",
        *(["## Ablations", "", ablation_table(metrics), ""] if ablation_table(metrics) else []),
        f"Figures: `mAP.png` ({main}), overlays in `overlays/` (prediction green, ground truth white).",
        "",
    ]
    atomic_write_text(out / "report.md", "\n".join(text))
    return metrics


def _finite(value):
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
