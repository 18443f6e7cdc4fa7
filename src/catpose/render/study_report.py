"""Outputs of the gradient study: JSON, markdown tables and derivative-image figures."""

from __future__ import annotations

import io
import json
import platform
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
import torch

from catpose.io.atomic import atomic_write_bytes, atomic_write_text, ensure_directory
from catpose.render.mitsuba import MitsubaDepthRenderer
from catpose.render.study import StudyConfig, make_renderer, pose_vertices, standard_cases

__all__ = [
    "summary_tables",
    "write_study_outputs",
    "derivative_figure",
    "README_BEGIN",
    "README_END",
]

README_BEGIN = "<!-- study-results:begin -->"
README_END = "<!-- study-results:end -->"


def _machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}"


def summary_tables(results: dict[str, Any]) -> str:
    """Markdown: a per-renderer summary, the full per-case table and pose recovery."""
    renderers = [spec["name"] for spec in results["config"]["renderers"]]
    lines = [
        f"Measured {date.today().isoformat()} on {_machine()}; preset `{results['config']['name']}`, "
        f"{results['config']['width']}x{results['config']['height']} pixels, reference: central "
        f"differences of {results['config']['reference_spp']}-spp Mitsuba forward renders.",
        "",
        "**Summary** (median over the cases; relative error |g - g_ref| / |g_ref| of the 7-parameter "
        "pose gradient, cosine to the reference, seed-to-seed spread / |g_ref|):",
        "",
        "| renderer | loss | rel. error | cosine | spread | ms fwd+bwd |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for name in renderers:
        for loss in ("depth", "chamfer"):
            rows = [case["losses"][loss]["renderers"][name] for case in results["cases"]]
            med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "gradient"}
            lines.append(
                f"| {name} | {loss} | {med['relative_error']:.3f} | {med['cosine']:.3f} | "
                f"{med['seed_spread']:.3f} | {med['ms_forward_backward']:.1f} |"
            )
    lines += ["", "**Per case**:", "", "| case | loss | " + " | ".join(renderers) + " |"]
    lines.append("|---|---|" + "---:|" * len(renderers))
    for case in results["cases"]:
        for loss in ("depth", "chamfer"):
            cells = []
            for name in renderers:
                r = case["losses"][loss]["renderers"][name]
                cells.append(f"{r['relative_error']:.3f} / {r['cosine']:.2f}")
            lines.append(f"| {case['case']} | {loss} | " + " | ".join(cells) + " |")
    lines += ["", "Cells: relative error / cosine.", ""]
    if results.get("recovery"):
        lines += [
            "**Pose recovery** (Adam on s, R, t towards the target depth image):",
            "",
            "| case | renderer | rot. err (deg) | trans. err (cm) | scale err (%) | iters to 5 % of best | s |",
            "|---|---|---:|---:|---:|---:|---:|",
        ]
        for case, per in results["recovery"].items():
            for name, r in per.items():
                lines.append(
                    f"| {case} | {name} | {r['rotation_error_deg']:.2f} | {r['translation_error_cm']:.2f} | "
                    f"{r['scale_error_percent']:.2f} | {r['iterations_to_within_5pct_of_best']} | {r['seconds']:.1f} |"
                )
        first = next(iter(results["recovery"].values()))
        start = next(iter(first.values()))
        lines += [
            "",
            f"Start: {start['start_rotation_deg']:.1f} deg, {start['start_translation_cm']:.1f} cm and 7 % "
            f"of scale from the target.",
            "",
        ]
    return "\n".join(lines)


def _derivative_images(config: StudyConfig, case_name: str = "mug", with_wall: bool = True):
    """d(weighted depth)/d(tx) images: FD reference and each renderer (forward-mode AD)."""
    import torch.autograd.forward_ad as forward_ad

    case = next(c for c in standard_cases([case_name]) if (c.wall is not None) == with_wall)
    eps = config.fd_translation
    reference = MitsubaDepthRenderer(
        config.intrinsics, spp=config.reference_spp, boundary=False,
        static_geometry=[case.wall] if case.wall is not None else [],
    )  # fmt: skip
    images = {}
    with torch.no_grad():
        plus = torch.zeros(7, dtype=torch.float64)
        plus[0] = eps
        a = reference.render(pose_vertices(case, plus), case.mesh.faces, seed=17).weighted_depth
        b = reference.render(pose_vertices(case, -plus), case.mesh.faces, seed=17).weighted_depth
    images["finite differences"] = ((a - b) / (2 * eps)).double().numpy()
    for spec in config.renderers:
        renderer = make_renderer(spec, config.intrinsics, case.wall)
        tangent = torch.zeros(7, dtype=torch.float64)
        tangent[0] = 1.0
        try:
            with forward_ad.dual_level():
                theta = forward_ad.make_dual(torch.zeros(7, dtype=torch.float64), tangent)
                out = renderer.render(pose_vertices(case, theta), case.mesh.faces, seed=3)
                derivative = forward_ad.unpack_dual(out.weighted_depth).tangent
        except (RuntimeError, NotImplementedError, TypeError):
            derivative = None
        images[spec.name] = None if derivative is None else derivative.detach().double().numpy()
    return case.label, images


def derivative_figure(config: StudyConfig) -> bytes:
    """PNG bytes: the tx-derivative images side by side (shared colour scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label, images = _derivative_images(config)
    finite = [np.abs(img).max() for img in images.values() if img is not None]
    scale = max(finite) if finite else 1.0
    fig, axes = plt.subplots(1, len(images), figsize=(3.2 * len(images), 3.0))
    for ax, (name, img) in zip(np.atleast_1d(axes), images.items(), strict=True):
        if img is None:
            ax.text(0.5, 0.5, "reverse mode only\n(Dr.Jit custom op)", ha="center", va="center")
        else:
            ax.imshow(img, cmap="coolwarm", vmin=-scale, vmax=scale)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"d(weighted depth)/d(tx), {label}", fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def write_study_outputs(
    results: dict[str, Any], config: StudyConfig, out: Path, figures: bool = True
) -> list[Path]:
    """Write ``results.json``, ``results.md`` and ``derivatives_tx.png`` into ``out``."""
    out = ensure_directory(out)
    written = [
        atomic_write_text(out / "results.json", json.dumps(results, indent=2) + "\n"),
        atomic_write_text(out / "results.md", summary_tables(results) + "\n"),
    ]
    if figures:
        written.append(atomic_write_bytes(out / "derivatives_tx.png", derivative_figure(config)))
    return written


def update_readme(readme: Path, table: str) -> None:
    """Replace the results block between the markers of ``renderers/README.md``."""
    text = readme.read_text() if readme.exists() else f"{README_BEGIN}\n{README_END}\n"
    if README_BEGIN not in text or README_END not in text:
        text += f"\n{README_BEGIN}\n{README_END}\n"
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    atomic_write_text(readme, f"{head}{README_BEGIN}\n{table}\n{README_END}{tail}")
