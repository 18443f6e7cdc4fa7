"""Renderer speed at 640x480 as ratios to the ray-casting floor, and pose-gradient quality.

The floor, measured in the same run: Mitsuba's BVH rebuild for the changed mesh
plus one primary-ray cast of the whole frame (``ray_intersect_preliminary``,
synchronised). Every renderer time is printed as a multiple of it (best of
``--repeats`` each); the edge estimator's fwd+bwd is also timed alternately with the
floor, which keeps a shared machine's drifts out of that ratio.

Gradient quality: the pose gradient (tx, ty and three rotations, from the vertex
gradient of a weighted depth sum) of a renderer at 1 spp, across seeds, against a
high-spp reference; the error is the RMS over seeds of |g - g_ref| / |g_ref|.

    .venv/bin/python benchmarks/bench_render.py [--repeats 15] [--seeds 8]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
import trimesh

from catpose import backend
from catpose.geometry import Intrinsics, Similarity, axis_angle_to_matrix
from catpose.render import MitsubaDepthRenderer, SoftRasterizer
from catpose.shapes import template

CAMERA = Intrinsics.nocs_real()


def _posed(vertices: torch.Tensor, scale: float) -> torch.Tensor:
    rotation = axis_angle_to_matrix(torch.tensor([math.pi + 0.6, 0.5, 0.0]))
    pose = Similarity(torch.tensor(scale), rotation, torch.tensor([0.01, 0.02, 0.55]))
    return pose.apply(vertices.float())


def _meshes():
    """The ~2.5k-face non-convex case (the bowl template, ~2.9k faces) and a 20k-face sphere."""
    bowl = template("bowl")
    sphere = trimesh.creation.icosphere(subdivisions=5)
    return {
        f"bowl ({bowl.num_faces} faces)": (_posed(bowl.vertices, 0.25), bowl.faces),
        f"sphere ({len(sphere.faces)} faces)": (
            _posed(torch.tensor(sphere.vertices) * 0.5, 0.25),
            torch.tensor(sphere.faces),
        ),
    }


def _best(fn, repeats: int) -> float:
    fn()  # warm-up: compiles kernels
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _floor_step(vertices: torch.Tensor, faces: torch.Tensor):
    """One floor measurement's work as a function: Mitsuba's BVH rebuild for the changed
    mesh, then one primary ray per pixel (rays built once, outside the timing)."""
    mi, dr = backend.mitsuba(), backend.drjit()
    mesh = mi.Mesh(
        "m", vertices.shape[0], faces.shape[0], has_vertex_normals=False, has_vertex_texcoords=False
    )
    params = mi.traverse(mesh)
    params["faces"] = mi.UInt(faces.numpy().astype(np.uint32).ravel())
    params["vertex_positions"] = mi.Float(vertices.numpy().ravel())
    params.update()
    scene = mi.load_dict({"type": "scene", "m": mesh})
    scene_params = mi.traverse(scene)
    v, u = np.mgrid[0 : CAMERA.height, 0 : CAMERA.width]
    d = np.stack(
        [(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, np.ones(u.shape)], -1
    ).reshape(-1, 3)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
    flat = vertices.numpy().ravel()
    step = [0]

    def run():
        step[0] += 1
        scene_params["m.vertex_positions"] = mi.Float(flat + 1e-6 * (step[0] % 2))
        scene_params.update()  # BVH rebuild
        hit = scene.ray_intersect_preliminary(ray, coherent=True)
        dr.eval(hit.t)
        dr.sync_thread()

    return run


def _floor(vertices: torch.Tensor, faces: torch.Tensor, repeats: int) -> float:
    return _best(_floor_step(vertices, faces), repeats)


def _interleaved_ratio(vertices, faces, repeats: int) -> tuple[float, float]:
    """The edge estimator's fwd+bwd (1 spp) over the floor, the two timed alternately
    ``repeats`` times: (best over best, median of the per-pair ratios). Alternating keeps
    the slow drifts of a shared VM out of the ratio."""
    floor = _floor_step(vertices, faces)
    renderer = MitsubaDepthRenderer(CAMERA, spp=1)

    def ours():
        leaf = vertices.clone().requires_grad_()
        out = renderer.render(leaf, faces)
        out.weighted_depth.sum().backward()
        leaf.grad.sum().item()

    floor(), ours()  # warm-up
    pairs = []
    for _ in range(repeats):
        start = time.perf_counter()
        floor()
        middle = time.perf_counter()
        ours()
        pairs.append((middle - start, time.perf_counter() - middle))
    best = min(p[1] for p in pairs) / min(p[0] for p in pairs)
    return best, float(np.median([p[1] / p[0] for p in pairs]))


def _renderer_times(renderer, vertices, faces, repeats: int) -> tuple[float, float]:
    def forward():
        with torch.no_grad():
            out = renderer.render(vertices, faces)
            out.depth.sum().item()

    def forward_backward():
        leaf = vertices.clone().requires_grad_()
        out = renderer.render(leaf, faces)
        out.weighted_depth.sum().backward()
        leaf.grad.sum().item()

    return _best(forward, repeats), _best(forward_backward, repeats)


def _pose_gradient(renderer, vertices, faces, weights, seed) -> np.ndarray:
    leaf = vertices.clone().double().requires_grad_()
    out = renderer.render(leaf, faces, seed=seed)
    (out.weighted_depth.double() * weights).sum().backward()
    g = leaf.grad
    centre = vertices.double().mean(0)
    arm = vertices.double() - centre
    rotations = [
        float((g * torch.linalg.cross(axis.expand_as(arm), arm, dim=-1)).sum())
        for axis in torch.eye(3, dtype=torch.float64)
    ]
    return np.array([float(g[:, 0].sum()), float(g[:, 1].sum()), *rotations])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--seeds", type=int, default=8)
    args = parser.parse_args()
    info = backend.init()
    print(
        f"backend {info.variant}, {info.threads} threads; {CAMERA.width}x{CAMERA.height}; best of {args.repeats}"
    )
    meshes = _meshes()
    renderers = {
        "ours edge 1spp": lambda: MitsubaDepthRenderer(CAMERA, spp=1),
        "ours edge interior 1spp": lambda: MitsubaDepthRenderer(CAMERA, spp=1, boundary=False),
        "ours edge 4spp": lambda: MitsubaDepthRenderer(CAMERA, spp=4),
        "stock projective 1spp": lambda: MitsubaDepthRenderer(
            CAMERA, spp=1, estimator="projective"
        ),
        "projective interior 1spp": lambda: MitsubaDepthRenderer(
            CAMERA, spp=1, boundary=False, estimator="projective"
        ),
        "softras sigma=0.5": lambda: SoftRasterizer(CAMERA, sigma=0.5),
    }
    print(
        f"{'mesh':22s} {'renderer':26s} {'fwd ms':>8s} {'fwd+bwd ms':>11s} {'fwd/floor':>10s} {'f+b/floor':>10s}"
    )
    for mesh_name, (vertices, faces) in meshes.items():
        floor = _floor(vertices, faces, args.repeats)
        print(f"{mesh_name:22s} {'floor (BVH + 1 ray/px)':26s} {1e3 * floor:8.1f}")
        for name, make in renderers.items():
            fwd, fb = _renderer_times(make(), vertices, faces, args.repeats)
            print(
                f"{mesh_name:22s} {name:26s} {1e3 * fwd:8.1f} {1e3 * fb:11.1f} {fwd / floor:10.1f} {fb / floor:10.1f}"
            )

    for mesh_name, (vertices, faces) in meshes.items():
        best, median = _interleaved_ratio(vertices, faces, 2 * args.repeats)
        print(
            f"{mesh_name}: ours edge 1spp fwd+bwd / floor, timed alternately "
            f"{2 * args.repeats} times: best/best {best:.2f}, median of pairs {median:.2f}"
        )
    for mesh_name, (vertices, faces) in meshes.items():
        _breakdown(mesh_name, vertices, faces, args.repeats)
    _refinement_steps(args.repeats)

    vertices, faces = next(iter(meshes.values()))
    weights = _pose_loss_weights()
    reference = _finite_difference_pose_gradient(vertices, faces, weights)
    print(
        f"pose-gradient reference (central differences, 256 spp): {np.array2string(reference, precision=1)}"
    )
    candidates = {
        "ours edge 1 spp": MitsubaDepthRenderer(CAMERA, spp=1),
        "stock projective 1 spp": MitsubaDepthRenderer(CAMERA, spp=1, estimator="projective"),
        "ours edge 4 spp": MitsubaDepthRenderer(CAMERA, spp=4),
        "stock projective 4 spp": MitsubaDepthRenderer(CAMERA, spp=4, estimator="projective"),
        "interior only 1 spp": MitsubaDepthRenderer(CAMERA, spp=1, boundary=False),
    }
    for name, renderer in candidates.items():
        grads = np.stack(
            [_pose_gradient(renderer, vertices, faces, weights, 100 + s) for s in range(args.seeds)]
        )
        rel = np.linalg.norm(grads - reference, axis=1) / np.linalg.norm(reference)
        spread = np.linalg.norm(grads.std(0)) / np.linalg.norm(reference)
        rms = np.sqrt((rel**2).mean())
        print(f"{name:28s} relative error RMS {rms:.3f}, seed spread {spread:.3f}")

    print("sample budget of the edge estimator (1 spp): silhouette samples per pixel of silhouette")
    for density in (1.0, 4.0, 16.0):
        renderer = MitsubaDepthRenderer(CAMERA, spp=1, silhouette_density=density)
        grads = np.stack(
            [_pose_gradient(renderer, vertices, faces, weights, 200 + s) for s in range(args.seeds)]
        )
        rel = np.linalg.norm(grads - reference, axis=1) / np.linalg.norm(reference)
        spread = np.linalg.norm(grads.std(0)) / np.linalg.norm(reference)
        _, fb = _renderer_times(renderer, vertices, faces, args.repeats)
        print(
            f"  density {density:4.0f}: relative error RMS {np.sqrt((rel**2).mean()):.3f}, "
            f"seed spread {spread:.3f}, fwd+bwd {1e3 * fb:.1f} ms"
        )
    peak, base = _softras_peak_mib()
    print(
        f"soft rasterizer at 640x480, {faces.shape[0]} faces, fwd+bwd: peak resident memory "
        f"{peak:.0f} MiB for the whole process ({base:.0f} MiB before rendering)"
    )


def _refinement_step(renderer, vertices, faces, call: int, through_frame: bool) -> float:
    """Seconds of one fwd+bwd render of ``vertices`` at the ``call``-th pose of a turn."""
    angle = torch.tensor([0.0, 0.01 * call, 0.0], dtype=torch.float64)
    shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    pose = Similarity(
        torch.tensor(0.25, dtype=torch.float64),
        axis_angle_to_matrix(angle),
        torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64) + shift,
    )
    start = time.perf_counter()
    if through_frame:
        out = renderer.render(vertices, faces, seed=call, frame=pose)
    else:
        out = renderer.render(pose.apply(vertices), faces, seed=call)
    (out.weighted_depth.double().sum() + out.mask.double().sum()).backward()
    return time.perf_counter() - start


def _refinement_steps(repeats: int) -> None:
    """A refinement step's render (64x64 crop, fwd+bwd, each call a new pose of the same
    mesh) through ``render(..., frame=pose)`` against rendering the posed vertices, which
    rebuilds the BVH every call; both timed alternately, median of the per-pair ratios."""
    crop = Intrinsics(fx=180.0, fy=180.0, cx=32.0, cy=32.0, width=64, height=64)
    for category in ("mug", "camera"):
        mesh = template(category)
        vertices, faces = mesh.vertices.double(), mesh.faces
        renderer = MitsubaDepthRenderer(crop, spp=1)
        for call, through_frame in ((0, True), (1, False)):  # compile
            _refinement_step(renderer, vertices, faces, call, through_frame)
        pairs = [
            tuple(
                _refinement_step(renderer, vertices, faces, 2 * i + j, through_frame)
                for j, through_frame in enumerate((False, True))
            )
            for i in range(1, 2 * repeats + 1)
        ]
        posed = float(np.median([a for a, _ in pairs]))
        framed = float(np.median([b for _, b in pairs]))
        ratio = float(np.median([a / b for a, b in pairs]))
        print(
            f"refinement step, {category} template ({faces.shape[0]} faces), 64x64 fwd+bwd: "
            f"posed vertices {1e3 * posed:.1f} ms, through the frame {1e3 * framed:.1f} ms, "
            f"speed-up {ratio:.2f}x (median of {len(pairs)} alternating pairs)"
        )


def _breakdown(mesh_name: str, vertices, faces, repeats: int) -> None:
    """Where one fwd+bwd of the edge estimator (1 spp) spends its time: the BVH update,
    the primary cast (one Dr.Jit kernel, hits listed), the silhouette-edge pass (edge
    samples in torch and their visibility cast), and the rest in torch (interior depth
    from the hit triangles, assembling the images, the backward pass)."""
    import catpose.render.edge_sampling as es

    spent: dict[str, float] = {}
    wrapped = {
        "BVH update": (es.MitsubaRayCaster, "update"),
        "primary cast": (es.MitsubaRayCaster, "primary"),
        "silhouette pass": (es, "_silhouette_contributions"),
    }
    originals = {name: getattr(owner, attr) for name, (owner, attr) in wrapped.items()}

    def timed(name, fn):
        def inner(*a, **k):
            start = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - start

        return inner

    renderer = MitsubaDepthRenderer(CAMERA, spp=1)
    total = {"forward": 0.0, "backward": 0.0}

    def once():
        leaf = vertices.clone().requires_grad_()
        start = time.perf_counter()
        out = renderer.render(leaf, faces)
        middle = time.perf_counter()
        out.weighted_depth.sum().backward()
        leaf.grad.sum().item()
        total["forward"] += middle - start
        total["backward"] += time.perf_counter() - middle

    for name, (owner, attr) in wrapped.items():
        setattr(owner, attr, timed(name, originals[name]))
    try:
        once()  # warm-up
        spent.clear()
        total.update(forward=0.0, backward=0.0)
        for _ in range(repeats):
            once()
    finally:
        for name, (owner, attr) in wrapped.items():
            setattr(owner, attr, originals[name])
    parts = {k: v / repeats for k, v in spent.items()}
    parts["backward pass"] = total["backward"] / repeats
    parts["other torch (interior depth, images)"] = (
        total["forward"] / repeats - sum(spent.values()) / repeats
    )
    shown = ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in parts.items())
    print(f"breakdown, ours edge 1spp fwd+bwd, {mesh_name}, mean of {repeats}: {shown}")


def _softras_peak_mib() -> tuple[float, float]:
    """(peak, baseline) resident memory in MiB of a fresh process doing one
    soft-rasterizer fwd+bwd. The peak is VmHWM after resetting it (``clear_refs``)
    once the imports and meshes are done; a forked child would otherwise inherit the
    benchmark's own high-water mark."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "sys.path.insert(0, 'benchmarks')\n"
        "import bench_render as b\n"
        "from catpose.render import SoftRasterizer\n"
        "def status(key):\n"
        "    line = [l for l in open('/proc/self/status') if l.startswith(key)][0]\n"
        "    return float(line.split()[1]) / 1024\n"
        "v, f = next(iter(b._meshes().values()))\n"
        "open('/proc/self/clear_refs', 'w').write('5')\n"
        "base = status('VmRSS')\n"
        "leaf = v.clone().requires_grad_()\n"
        "out = SoftRasterizer(b.CAMERA, sigma=0.5).render(leaf, f)\n"
        "out.weighted_depth.sum().backward()\n"
        "print(status('VmHWM'), base)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    peak, base = result.stdout.strip().splitlines()[-1].split()
    return float(peak), float(base)


def _pose_loss_weights() -> torch.Tensor:
    """Per-pixel weights of the test loss: ramps (so that no pose derivative cancels
    out and finite differences are well conditioned) plus smooth noise."""
    gen = torch.Generator().manual_seed(0)
    noise = torch.rand(CAMERA.height, CAMERA.width, generator=gen, dtype=torch.float64)
    noise = torch.nn.functional.avg_pool2d(noise[None, None], 9, 1, 4)[0, 0]
    v, u = torch.meshgrid(
        torch.arange(CAMERA.height, dtype=torch.float64),
        torch.arange(CAMERA.width, dtype=torch.float64),
        indexing="ij",
    )
    return 0.5 + u / CAMERA.width + 0.7 * v / CAMERA.height + 0.3 * noise


def _pose_perturbation(vertices: torch.Tensor, params: np.ndarray) -> torch.Tensor:
    """Move vertices by tx, ty (metres) and rotations about the centroid (radians)."""
    v = vertices.double()
    centre = v.mean(0)
    rotation = axis_angle_to_matrix(torch.tensor(params[2:], dtype=torch.float64))
    shift = torch.tensor([params[0], params[1], 0.0], dtype=torch.float64)
    return (v - centre) @ rotation.T + centre + shift


def _finite_difference_pose_gradient(vertices, faces, weights) -> np.ndarray:
    renderer = MitsubaDepthRenderer(CAMERA, spp=256, boundary=False)
    steps = [2e-3, 2e-3, 4e-3, 4e-3, 4e-3]  # large enough for 256 spp, still linear
    out = []
    for i, eps in enumerate(steps):
        e = np.zeros(5)
        e[i] = eps
        values = []
        for sign in (1, -1):
            with torch.no_grad():
                image = renderer.render(_pose_perturbation(vertices, sign * e), faces, seed=7)
            values.append(float((image.weighted_depth.double() * weights).sum()))
        out.append((values[0] - values[1]) / (2 * eps))
    return np.array(out)


if __name__ == "__main__":
    main()
