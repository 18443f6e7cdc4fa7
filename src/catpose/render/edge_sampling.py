"""Depth rendering with Mitsuba ray casting and edge-sampled silhouette gradients.

The forward pass casts ``spp`` stratified rays per pixel through Mitsuba's BVH
(``ray_intersect_preliminary``, no integrator, no film) and rebuilds each hit's
depth in torch from the hit triangle, ``z = d_z (n . P0) / (n . d)``: exact, and
differentiable in the vertices (the interior derivative, computed from the
forward pass's triangle ids instead of a second trace).

The silhouette derivative is estimated by edge sampling (Li et al. 2018): the
silhouette edges of every dynamic mesh are found in torch (boundary edges and
edges between a front- and a back-facing triangle), points are drawn on them
stratified along each edge (``ceil(density * length)`` samples per edge, so every
edge's weights add up to its exact screen length),
and each visible point contributes ``(f_fg - f_bg) * (n . ds/dtheta) * length``
to the pixel it lies in, where ``n`` is the edge's outward screen normal,
``f_fg`` the values of the silhouette point and ``f_bg`` those seen just outside
it. The contribution enters the image as ``c * (m - stop_gradient(m))`` with
``m = n . s(theta)``: zero in value, exactly that derivative under autograd.

Compared with Mitsuba's stock projective estimator (``PSIntegrator``), which
spends ``sppp`` silhouette samples per *pixel of the image*, the samples here
scale with the silhouette's length and are stratified along it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from catpose import backend
from catpose.cache import BoundedCache, content_key
from catpose.errors import InputError
from catpose.geometry.affine import Affine
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import TriangleMesh, edge_neighbours
from catpose.geometry.similarity import Similarity
from catpose.render.base import RenderOutput, Window

__all__ = [
    "MitsubaRayCaster",
    "CastResult",
    "PrimaryPass",
    "render_edge_sampled",
    "mitsuba_mesh",
    "aligned_copy",
]

_VISIBILITY_SLACK = 1e-3  # relative distance before a silhouette point that may hold its own faces
_OUTSIDE_OFFSET_PX = 1e-2  # the background is looked up this far outside the silhouette


@dataclass
class CastResult:
    """Ray-cast hits: ``t`` (N,) float64 (inf on a miss), ``mesh`` (N,) int64 (index into
    dynamic then static meshes, -1 on a miss), ``face`` (N,) int64."""

    t: torch.Tensor
    mesh: torch.Tensor
    face: torch.Tensor


def _carries_derivatives(tensor: torch.Tensor) -> bool:
    """Whether reverse-mode (autograd) or forward-mode (dual tensor) derivatives are wanted."""
    if torch.is_grad_enabled() and tensor.requires_grad:
        return True
    return _has_tangent(tensor)


def mitsuba_mesh(
    name: str,
    num_vertices: int,
    num_faces: int,
    vertices: torch.Tensor | None = None,
    faces: torch.Tensor | None = None,
):
    """A Mitsuba mesh shape of fixed size, optionally filled with ``vertices``/``faces``."""
    mi = backend.mitsuba()
    shape = mi.Mesh(
        name, num_vertices, num_faces, has_vertex_normals=False, has_vertex_texcoords=False
    )
    if vertices is not None or faces is not None:
        params = mi.traverse(shape)
        if faces is not None:
            params["faces"] = mi.UInt(faces.numpy().astype(np.uint32).ravel())
        if vertices is not None:
            params["vertex_positions"] = mi.Float(
                aligned_copy(vertices.detach().float().reshape(-1))
            )
        params.update()
    return shape


def _to_torch(values, dtype: torch.dtype) -> torch.Tensor:
    """An evaluated Dr.Jit array as a CPU torch tensor of ``dtype``."""
    return _shared_with_torch(values).to(dtype)


def _shared_with_torch(values) -> torch.Tensor:
    """An evaluated Dr.Jit array as a CPU torch tensor: its own memory through DLPack on
    the LLVM backend (no copy; the tensor keeps the buffer alive), a host copy on CUDA
    (which a CPU-only torch could not import)."""
    if backend.is_cuda():
        return torch.from_numpy(values.numpy().copy())
    return torch.from_dlpack(values)


class _ZeroValuedContributions(torch.autograd.Function):
    """The rendered images, with derivatives entering through zero-valued contributions.

    ``forward(values (3, N), pixel (N,), (base,))`` returns ``(obj, cover, weighted,
    depth)`` as flat ``(P,)`` images: the four rows of ``base`` (a ``(4, P)`` tensor or four
    ``(P,)`` tensors; the contributions are zero
    in value; ``depth = weighted / max(cover, 1e-6)`` where ``cover > 0``, else 0). Their
    derivatives are those of adding each column of ``values`` to its pixel of ``base``
    and forming the depth from the sum; the backward pass reads the incoming gradients at
    the N contributing pixels only (no full-image operation). Reverse mode only: forward
    mode takes :func:`_assembled_in_torch`.
    """

    @staticmethod
    def forward(values, pixel, held):
        (base,) = held  # in a tuple: not an input to autograd (the outputs are its rows)
        return tuple(row.view_as(row) for row in base)

    @staticmethod
    def setup_context(ctx, inputs, output):
        _, pixel, (base,) = inputs
        ctx.save_for_backward(pixel, base[1], base[2])
        ctx.set_materialize_grads(False)  # outputs no loss reads get no zero-filled images

    @staticmethod
    def _depth_derivatives(pixel, cover_image, weighted_image):
        """d depth / d weighted and d depth / d cover at ``pixel`` (as the clamped
        division and the ``where`` give them)."""
        cover, weighted = cover_image[pixel], weighted_image[pixel]
        covered = cover > 0
        clamped = cover.clamp(min=1e-6)
        d_weighted = torch.where(covered, 1.0 / clamped, torch.zeros_like(cover))
        d_cover = torch.where(
            covered & (cover >= 1e-6), -weighted / clamped**2, torch.zeros_like(cover)
        )
        return d_weighted, d_cover

    @staticmethod
    def backward(ctx, g_obj, g_cover, g_weighted, g_depth):
        with backend.serial_torch():
            return _ZeroValuedContributions._backward(ctx, g_obj, g_cover, g_weighted, g_depth)

    @staticmethod
    def _backward(ctx, g_obj, g_cover, g_weighted, g_depth):
        pixel, cover_image, weighted_image = ctx.saved_tensors
        zeros = cover_image.new_zeros(pixel.shape[0])

        def at(g):
            return zeros if g is None else g.index_select(0, pixel)

        grad_cover, grad_weighted = at(g_cover), at(g_weighted)
        if g_depth is not None:
            d_weighted, d_cover = _ZeroValuedContributions._depth_derivatives(
                pixel, cover_image, weighted_image
            )
            depth_at = g_depth.index_select(0, pixel)
            grad_cover = grad_cover + depth_at * d_cover
            grad_weighted = grad_weighted + depth_at * d_weighted
        return torch.stack((at(g_obj), grad_cover, grad_weighted)), None, None


class _SerialSubgraph(torch.autograd.Function):
    """Joins a graph built on detached copies of the inputs back to the inputs.

    ``forward((value, leaves), *inputs)`` returns ``value`` (computed from ``leaves``,
    detached copies of ``inputs`` that require gradients); ``backward`` differentiates
    ``value`` with respect to ``leaves`` inside :func:`catpose.backend.serial_torch`, so
    every backward operation of that graph runs single-threaded, next to Dr.Jit. The
    inner graph is kept until this node is freed (a second backward with
    ``retain_graph=True`` works as for any graph).
    """

    @staticmethod
    def forward(ctx, held, *inputs):
        value, leaves = held
        ctx.held = held
        return value.detach()

    @staticmethod
    def backward(ctx, grad):
        value, leaves = ctx.held
        with backend.serial_torch():
            found = torch.autograd.grad(value, leaves, grad, retain_graph=True, allow_unused=True)
        return (None, *found)


def _has_tangent(tensor: torch.Tensor) -> bool:
    """Whether ``tensor`` carries a forward-mode (dual tensor) tangent."""
    import torch.autograd.forward_ad as forward_ad

    return forward_ad.unpack_dual(tensor).tangent is not None


def _assembled_in_torch(values, pixel, base):
    """What :class:`_ZeroValuedContributions` computes, as plain torch operations on the
    whole images (any autograd mode; forward-mode AD uses it)."""
    obj, cover, weighted = torch.stack(tuple(base)[:3]).index_add(1, pixel, values).unbind(0)
    depth = torch.where(
        cover.detach() > 0, weighted / cover.clamp(min=1e-6), torch.zeros_like(weighted)
    )
    return obj, cover, weighted, depth


def aligned_copy(values: torch.Tensor) -> torch.Tensor:
    """A fresh contiguous copy (torch allocates 64-byte aligned buffers).

    Dr.Jit maps CPU buffers without copying and bakes their alignment into the kernel
    IR: unaligned numpy views would give a new kernel (a recompilation) per call.
    """
    out = torch.empty(values.shape, dtype=values.dtype)
    out.copy_(values)
    return out


def _camera_rays(mi, dr, u, v, intrinsics: Intrinsics, near: float):
    """Dr.Jit camera rays through full-image pixel coordinates ``u``, ``v`` (opaque
    intrinsics: one kernel for every camera). Returns ``(d, norm, unit, start)``: the
    direction with ``d_z = 1``, its length, the unit direction and the distance along it
    to the near plane."""
    d = mi.Vector3f(
        (u - dr.opaque(mi.Float, intrinsics.cx)) * dr.opaque(mi.Float, 1.0 / intrinsics.fx),
        (v - dr.opaque(mi.Float, intrinsics.cy)) * dr.opaque(mi.Float, 1.0 / intrinsics.fy),
        1.0,
    )
    norm = dr.norm(d)
    return d, norm, d / norm, dr.opaque(mi.Float, near) * norm


def _row_and_column(mi, dr, pixel, width: int):
    """``(pixel // width, pixel % width)`` of a UInt32 array, for an opaque ``width``.

    Integer division by a run-time value is not vectorised on the CPU (about 2 ns per
    element, a third of a 640x480 trace); the quotient is estimated in float32 instead
    and corrected by one where the rounding put it off (exact for any ``pixel``).
    """
    width_o = dr.opaque(mi.UInt32, width)
    guess = mi.Int32(dr.floor((mi.Float(pixel) + 0.5) * dr.opaque(mi.Float, 1.0 / width)))
    rest = mi.Int32(pixel) - guess * mi.Int32(width_o)
    low, high = rest < 0, rest >= mi.Int32(width_o)
    row = dr.select(low, guess - 1, dr.select(high, guess + 1, guess))
    col = dr.select(low, rest + mi.Int32(width_o), dr.select(high, rest - mi.Int32(width_o), rest))
    return mi.UInt32(row), mi.UInt32(col)


def _no_hits() -> tuple[torch.Tensor, ...]:
    """The hit fields of a :class:`PrimaryPass` without hits."""
    empty = torch.zeros(0, dtype=torch.long)
    return (
        empty,
        empty,
        empty,
        torch.zeros(0, dtype=torch.float64),
        torch.zeros((0, 3), dtype=torch.float64),
    )


class PrimaryPass(NamedTuple):
    """Per-pixel results of the camera rays and the samples that hit dynamic meshes.

    ``images`` are four ``(H*W,)`` float32 images (Dr.Jit's memory, shared): object
    coverage, coverage, coverage-weighted depth and depth (``weighted / coverage`` where
    covered, else 0; also as ``object_coverage``, ``coverage``, ``weighted_depth``,
    ``pixel_depth``); the other
    fields describe the dynamic hits: their flat pixel, mesh and face index, depth and
    ray direction (``d_z = 1``).
    """

    images: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
    pixel: torch.Tensor
    mesh: torch.Tensor
    face: torch.Tensor
    depth: torch.Tensor
    direction: torch.Tensor

    @property
    def object_coverage(self) -> torch.Tensor:
        return self.images[0]

    @property
    def coverage(self) -> torch.Tensor:
        return self.images[1]

    @property
    def weighted_depth(self) -> torch.Tensor:
        return self.images[2]

    @property
    def pixel_depth(self) -> torch.Tensor:
        return self.images[3]


class MitsubaRayCaster:
    """A Mitsuba scene used only as a BVH: dynamic meshes (updated each call) and static ones.

    Args:
        sizes: ``(vertex_count, face_count)`` of each dynamic mesh.
        static_geometry: Meshes that never move (their BVH part is still rebuilt with
            the rest on every update; Mitsuba rebuilds one BVH per scene).
    """

    def __init__(
        self, sizes: Sequence[tuple[int, int]], static_geometry: Sequence[TriangleMesh] = ()
    ):
        mi = backend.mitsuba()
        dr = backend.drjit()
        self._mi, self._dr = mi, dr
        scene_dict: dict = {"type": "scene"}
        shapes = []
        for i, (num_v, num_f) in enumerate(sizes):
            shapes.append((f"dynamic{i}", mitsuba_mesh(f"dynamic{i}", num_v, num_f)))
        for i, mesh in enumerate(static_geometry):
            name = f"static{i}"
            shapes.append(
                (
                    name,
                    mitsuba_mesh(
                        name, mesh.num_vertices, mesh.num_faces, mesh.vertices, mesh.faces
                    ),
                )
            )
        scene_dict.update(shapes)
        shapes = [shape for _, shape in shapes]
        self.scene = mi.load_dict(scene_dict)
        self.params = mi.traverse(self.scene)
        self.num_dynamic = len(sizes)
        self._faces: list[torch.Tensor | None] = [None] * len(sizes)  # what Mitsuba holds
        self._positions: list[torch.Tensor | None] = [None] * len(sizes)  # (float32, flat)
        self.num_static = len(static_geometry)
        self._to_scene: torch.Tensor | None = None  # (3, 4) camera -> scene, see update
        ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes]
        self.dynamic_ids = ids[: len(sizes)]
        lookup = np.full(max(ids) + 1, -1, dtype=np.int64)
        lookup[ids] = np.arange(len(ids))
        self._lookup = torch.from_numpy(lookup)

    def update(
        self,
        vertices: Sequence[torch.Tensor],
        faces: Sequence[torch.Tensor],
        frame: Similarity | Affine | None = None,
    ) -> None:
        """Load dynamic vertex positions and faces; the BVH is rebuilt only when they
        differ from what it holds.

        Args:
            vertices: ``(V, 3)`` per dynamic mesh: camera-frame, or object-frame with
                ``frame``.
            faces: ``(F, 3)`` per dynamic mesh.
            frame: Object-to-camera similarity or affine map of the (one) dynamic mesh.
                Every later cast (:meth:`primary`, :meth:`cast_pixels`, :meth:`cast`)
                then takes its camera rays into the object's frame instead (an affine
                map keeps a ray's hits at the same ``t``), so a mesh that only moves or
                stretches is never rebuilt (a rebuild costs about 1.5 us per face). Needs a scene
                without static geometry (it would move with the mesh).

        Raises:
            InputError: ``frame`` with static geometry or several dynamic meshes.
        """
        mi = self._mi
        if frame is not None and (self.num_static or self.num_dynamic != 1):
            raise InputError("update(frame=) needs one dynamic mesh and no static geometry")
        changed = False
        for i, (v, f) in enumerate(zip(vertices, faces, strict=True)):
            positions = v.detach().float().reshape(-1)
            held = self._positions[i]
            if held is None or held.shape != positions.shape or not torch.equal(held, positions):
                self.params[f"dynamic{i}.vertex_positions"] = mi.Float(aligned_copy(positions))
                self._positions[i] = positions.clone()
                changed = True
            loaded = self._faces[i]
            if loaded is None or loaded.shape != f.shape or not torch.equal(loaded, f):
                self.params[f"dynamic{i}.faces"] = mi.UInt(f.numpy().astype(np.uint32).ravel())
                self._faces[i] = f.clone()
                changed = True
        if changed:
            self.params.update()
        # camera -> object: the [sR | t] rows of the inverse similarity
        self._to_scene = (
            None if frame is None else frame.detach().to(torch.float64).inverse().matrix()[:3]
        )

    def _into_scene(self, origin, along, to_scene: torch.Tensor | None):
        """Ray origins and directions (Dr.Jit ``Vector3f``) mapped by the ``(3, 4)``
        affine ``to_scene`` (unchanged when None): a ray ``o + t d`` becomes
        ``A o + b + t A d``, so its hits keep their camera ``t``."""
        if to_scene is None:
            return origin, along
        mi, dr = self._mi, self._dr
        m = [[dr.opaque(mi.Float, float(x)) for x in row] for row in to_scene.tolist()]

        def linear(v):
            return mi.Vector3f(*(m[r][0] * v.x + m[r][1] * v.y + m[r][2] * v.z for r in range(3)))

        return linear(origin) + mi.Vector3f(m[0][3], m[1][3], m[2][3]), linear(along)

    def primary(
        self,
        intrinsics: Intrinsics,
        window: Window,
        spp: int,
        near: float,
        far: float,
        seed: int,
        with_hits: bool = True,
        jitter: bool = True,
        to_scene: torch.Tensor | None = None,
    ) -> PrimaryPass:
        """Cast ``spp`` jittered rays per window pixel, entirely inside one Dr.Jit kernel.

        Sub-pixel positions are stratified on a ``k x k`` grid when ``spp = k^2``
        (uniform otherwise), drawn from PCG32 streams seeded by ``seed``; with
        ``jitter=False`` (and ``spp = 1``) every ray goes through its pixel's centre. Every
        per-call value is opaque, so one compiled kernel serves all windows,
        intrinsics and seeds. ``with_hits=False`` skips listing the dynamic hits (only
        needed for derivatives).

        ``to_scene`` (a ``(3, 4)`` affine ``[A | b]``) maps camera coordinates to the
        scene's: every ray is cast as ``A o + b + t A d``, so a mesh loaded once in its own
        frame is seen as if it were posed by the inverse map (no BVH rebuild per pose).
        Depths and directions stay the camera's. Default: the map :meth:`update`'s
        ``frame`` set (none without it).
        """
        if not jitter and spp != 1:
            raise ValueError("rays through pixel centres need spp=1")
        mi, dr = self._mi, self._dr
        count = window.height * window.width * spp
        index = dr.arange(mi.UInt32, count)
        pixel, d, norm, unit, start = self._rays(index, intrinsics, window, spp, near, seed, jitter)
        origin, along = self._into_scene(
            unit * start, unit, self._to_scene if to_scene is None else to_scene
        )
        ray = mi.Ray3f(origin, along)
        ray.maxt = dr.opaque(mi.Float, far - near) * norm
        hit = self.scene.ray_intersect_preliminary(ray, coherent=True)
        valid = hit.is_valid()
        shape_id = dr.reinterpret_array(mi.UInt32, hit.shape)
        is_dynamic = mi.Bool(False)
        for shape in self.dynamic_ids:
            is_dynamic |= shape_id == dr.opaque(mi.UInt32, shape)
        is_dynamic &= valid
        zero = mi.Float(0.0)
        inv_spp = dr.opaque(mi.Float, 1.0 / spp)
        z = dr.select(valid, (start + hit.t) / norm, zero)
        object_hit = dr.select(is_dynamic, inv_spp, zero)
        any_hit = dr.select(valid, inv_spp, zero)
        # Per-hit values are stored only at the dynamic hits (masked writes; the rest of
        # these arrays is never touched), to be read at the compressed ray indices.
        per_hit = [(mi.Float, z), (mi.UInt32, hit.prim_index)] if with_hits else []
        if with_hits and self.num_dynamic > 1:
            per_hit.append((mi.UInt32, shape_id))
        stored = [dr.empty(kind, count) for kind, _ in per_hit]
        for target, (_, value) in zip(stored, per_hit, strict=True):
            dr.scatter(target, value, index, active=is_dynamic)
        if spp == 1:  # one ray per pixel: the per-ray values are the pixel values (and
            # the depth is the hit's z, 0 on a miss: its own array, the same values)
            sums = [object_hit, any_hit, z, dr.select(valid, z, zero)]
            dr.eval(*sums, is_dynamic, *stored)  # one kernel traces and writes everything
        else:
            dr.eval(z, object_hit, any_hit, is_dynamic, *stored)  # the tracing kernel
            sums = [
                dr.block_sum(object_hit, spp),
                dr.block_sum(any_hit, spp),
                dr.block_sum(z * inv_spp, spp),
            ]
            # depth = weighted / coverage where covered (the clamp as in the derivatives)
            sums.append(dr.select(sums[1] > 0, sums[2] / dr.maximum(sums[1], 1e-6), mi.Float(0.0)))
            dr.eval(*sums)

        def images() -> tuple[torch.Tensor, ...]:
            return tuple(_shared_with_torch(x) for x in sums)

        if not with_hits:
            return PrimaryPass(images(), *_no_hits())
        chosen = dr.compress(is_dynamic)
        if dr.width(chosen) == 0:
            return PrimaryPass(images(), *_no_hits())
        hit_pixel, hit_d, *_ = self._rays(chosen, intrinsics, window, spp, near, seed, jitter)
        picked = [hit_pixel, hit_d.x, hit_d.y]
        picked += [
            dr.gather(kind, target, chosen)
            for target, (kind, _) in zip(stored, per_hit, strict=True)
        ]
        dr.eval(*picked)  # the rays' directions are recomputed, not stored
        pix, dx, dy, z_hit, face, *sid = (_shared_with_torch(x) for x in picked)
        if sid:
            mesh = self._lookup[sid[0].long()]
        else:
            mesh = torch.zeros(pix.shape[0], dtype=torch.long)
        return PrimaryPass(
            images(),
            pix.long(),
            mesh,
            face.long(),
            z_hit.double(),
            torch.stack((dx, dy, torch.ones_like(dx)), -1).double(),
        )

    def _rays(self, index, intrinsics, window, spp, near, seed, jitter):
        """Camera rays of ray indices ``index`` (``spp`` per window pixel, row-major):
        ``(pixel, d, norm, unit, start)`` as :func:`_camera_rays`, with the window pixel
        of each ray. A ray's sub-pixel position depends only on its index and ``seed``,
        so the same rays can be rebuilt for any subset of indices."""
        mi, dr = self._mi, self._dr
        k = int(round(spp**0.5))
        if spp == 1:
            pixel, sub = index, None
        else:  # a literal divisor: Dr.Jit divides by multiplying
            pixel = index // spp
            sub = index - pixel * spp
        row, col = _row_and_column(mi, dr, pixel, window.width)
        if jitter:
            # The stream PCG32(size, initstate=index, initseq=seed) gives lane i, seeded
            # from the ray's index instead of its lane (the constructor adds the lane).
            wide = mi.UInt64(index)
            rng = mi.PCG32()
            rng.seed(wide + wide, dr.opaque(mi.UInt64, seed) + wide)
            jx, jy = rng.next_float32(), rng.next_float32()
        else:
            jx = jy = mi.Float(0.5)
        if k * k == spp and k > 1:
            sy = sub // k
            sx = sub - sy * k
            inv_k = dr.opaque(mi.Float, 1.0 / k)
            jx, jy = (mi.Float(sx) + jx) * inv_k, (mi.Float(sy) + jy) * inv_k
        u = mi.Float(col) + dr.opaque(mi.Float, window.x0 - 0.5) + jx
        v = mi.Float(row) + dr.opaque(mi.Float, window.y0 - 0.5) + jy
        return (pixel, *_camera_rays(mi, dr, u, v, intrinsics, near))

    def cast_pixels(
        self, uv: torch.Tensor, intrinsics: Intrinsics, near: float, far: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera rays through full-image pixel coordinates ``uv (N, 2)``, clipped to
        ``[near, far]`` in z, built and cast in one Dr.Jit kernel.

        Returns:
            ``(mesh (N,) int64, z (N,) float64)``: the index of the first mesh hit
            (dynamic then static; -1 on a miss) and its camera z (inf on a miss).
        """
        mi, dr = self._mi, self._dr
        if uv.shape[0] == 0:
            return torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.float64)
        flat = aligned_copy(uv.detach().float().reshape(-1))
        both = mi.Float(flat)
        index = dr.arange(mi.UInt32, uv.shape[0])
        u = dr.gather(mi.Float, both, 2 * index)
        v = dr.gather(mi.Float, both, 2 * index + 1)
        _, norm, unit, start = _camera_rays(mi, dr, u, v, intrinsics, near)
        ray = mi.Ray3f(*self._into_scene(unit * start, unit, self._to_scene))
        ray.maxt = dr.opaque(mi.Float, far - near) * norm
        hit = self.scene.ray_intersect_preliminary(ray, coherent=False)
        z = dr.select(hit.is_valid(), (start + hit.t) / norm, dr.inf)
        shape = dr.reinterpret_array(mi.UInt32, hit.shape)
        dr.eval(z, shape)
        z_t = _to_torch(z, torch.float64)
        shape_id = _to_torch(shape, torch.int64)
        known = torch.isfinite(z_t) & (shape_id > 0) & (shape_id < self._lookup.shape[0])
        mesh = torch.where(known, self._lookup[shape_id.clamp(0, self._lookup.shape[0] - 1)], -1)
        z_t = torch.where(mesh >= 0, z_t, torch.inf)
        return mesh, z_t

    def cast(
        self, origins: torch.Tensor, directions: torch.Tensor, max_t: torch.Tensor
    ) -> CastResult:
        """First hits of rays ``o + t d`` with ``t < max_t``; all inputs ``(N, 3)`` / ``(N,)``."""
        mi, dr = self._mi, self._dr
        if origins.shape[0] == 0:
            empty = torch.zeros(0, dtype=torch.long)
            return CastResult(torch.zeros(0, dtype=torch.float64), empty, empty)
        o = [aligned_copy(origins[:, i].detach().float()) for i in range(3)]
        d = [aligned_copy(directions[:, i].detach().float()) for i in range(3)]
        ray = mi.Ray3f(
            *self._into_scene(
                mi.Vector3f(*(mi.Float(x) for x in o)),
                mi.Vector3f(*(mi.Float(x) for x in d)),
                self._to_scene,
            )
        )
        ray.maxt = mi.Float(aligned_copy(max_t.detach().float()))
        hit = self.scene.ray_intersect_preliminary(ray, coherent=True)
        shape = dr.reinterpret_array(mi.UInt32, hit.shape)
        dr.eval(hit.t, shape, hit.prim_index)
        t = _to_torch(hit.t, torch.float64)
        shape_id = _to_torch(shape, torch.int64)
        face = _to_torch(hit.prim_index, torch.int64)
        valid = torch.isfinite(t) & (shape_id > 0) & (shape_id < self._lookup.shape[0])
        mesh = torch.where(valid, self._lookup[shape_id.clamp(0, self._lookup.shape[0] - 1)], -1)
        valid &= mesh >= 0
        return CastResult(
            torch.where(valid, t, torch.inf),
            torch.where(valid, mesh, -1),
            torch.where(valid, face, 0),
        )


def _face_planes(vertices, faces, mesh_index, face_index) -> torch.Tensor:
    """Plane ``(n, n . p0)`` of each hit face, ``(N, 4)``, with ``n = (p1 - p0) x (p2 - p0)``.

    Planes are formed once per face of each dynamic mesh and then gathered per hit, so
    the per-hit work (and its backward) is a gather, a dot product and a division.
    """
    out = None
    for i, (v, f) in enumerate(zip(vertices, faces, strict=True)):
        p0, p1, p2 = (v.index_select(0, f[:, k]) for k in range(3))
        normal = torch.linalg.cross(p1 - p0, p2 - p0, dim=-1)
        planes = torch.cat((normal, (normal * p0).sum(-1, keepdim=True)), dim=-1)  # (F, 4)
        if len(vertices) == 1:
            return planes.index_select(0, face_index)
        rows = torch.nonzero(mesh_index == i, as_tuple=True)[0]
        if out is None:
            out = planes.new_zeros((mesh_index.shape[0], 4))
        if rows.numel():
            out = out.index_put((rows,), planes[face_index[rows]])
    return out


def _interior_depth(
    planes: torch.Tensor, directions: torch.Tensor, fallback: torch.Tensor
) -> torch.Tensor:
    """Depth of the ray-plane intersection, differentiable in the planes (so the vertices)."""
    denom = (planes[:, :3] * directions).sum(-1)
    ok = denom.detach().abs() > 1e-12
    t = planes[:, 3] / torch.where(ok, denom, torch.ones_like(denom))
    return torch.where(ok, t, fallback.to(t.dtype))  # d_z = 1, so t is z


class _EdgeTopology(NamedTuple):
    """Per face array: each face's edges as ``(F, 3)`` start ``a``, end ``b`` and
    opposite vertex ``c`` (edge ``k`` runs from vertex ``k+1`` to ``k+2``), the face
    across each edge (clamped to 0 where there is none) and whether there is none."""

    a: torch.Tensor
    b: torch.Tensor
    c: torch.Tensor
    across: torch.Tensor
    boundary: torch.Tensor


_TOPOLOGY_CACHE: BoundedCache[_EdgeTopology] = BoundedCache(32)


def _edge_topology(faces: torch.Tensor) -> _EdgeTopology:
    """:class:`_EdgeTopology` of ``faces``, cached by the face array's contents."""
    key = content_key(faces)
    found = _TOPOLOGY_CACHE.get(key)
    if found is None:
        across = edge_neighbours(faces)
        found = _EdgeTopology(
            faces[:, [1, 2, 0]].contiguous(),
            faces[:, [2, 0, 1]].contiguous(),
            faces.contiguous(),
            across.clamp(min=0),
            across < 0,
        )
        _TOPOLOGY_CACHE.put(key, found)
    return found


def _project(points: torch.Tensor, intrinsics: Intrinsics) -> torch.Tensor:
    """Pixel coordinates ``(N, 2)`` of camera-frame points ``(N, 3)`` (z > 0)."""
    scale = points.new_tensor([intrinsics.fx, intrinsics.fy])
    centre = points.new_tensor([intrinsics.cx, intrinsics.cy])
    return points[:, :2] / points[:, 2:] * scale + centre


def _silhouette_samples(v, f, intrinsics, window, density, near, generator):
    """Stratified samples on the screen-space silhouette edges of one mesh.

    Returns ``(s, normal, weight, z_fg)``: screen points ``(N, 2)`` in full-image pixel
    coordinates (differentiable), outward unit normals ``(N, 2)``, the screen length
    each stands for ``(N,)`` and the silhouette depth ``(N,)`` (the last three detached).
    """
    topology = _edge_topology(f)
    with torch.no_grad():
        vd = v.detach()
        p0, p1, p2 = vd[f].unbind(1)
        front = (torch.linalg.cross(p1 - p0, p2 - p0, dim=-1) * (p0 + p1 + p2)).sum(-1) < 0
        silhouette = topology.boundary | (front[:, None] & ~front[topology.across])
        z = vd[:, 2]
        # Only faces with every vertex in front of the camera are projected.
        silhouette &= (z[f] > near).all(1, keepdim=True)
        uv = _project(vd, intrinsics)  # vertices behind the camera are never read
        candidates = torch.nonzero(silhouette.reshape(-1), as_tuple=True)[0]
        a = topology.a.reshape(-1)[candidates]
        b = topology.b.reshape(-1)[candidates]
        c = topology.c.reshape(-1)[candidates]
        sa, sb, sc = uv[a], uv[b], uv[c]
        edge = sb - sa
        length = edge.norm(dim=-1)
        # Keep edges with a part inside the window (generous box test).
        lo = torch.minimum(sa, sb)
        hi = torch.maximum(sa, sb)
        inside = (
            (hi[:, 0] >= window.x0 - 1) & (lo[:, 0] <= window.x0 + window.width)
            & (hi[:, 1] >= window.y0 - 1) & (lo[:, 1] <= window.y0 + window.height)
            & (length > 1e-9)
        )  # fmt: skip
        kept = torch.nonzero(inside, as_tuple=True)[0]
        empty = kept.shape[0] == 0
    if empty:
        zeros = v.new_zeros((0, 2))
        return zeros, zeros.detach(), zeros[:, 0].detach(), zeros[:, 0].detach()
    with torch.no_grad():
        a, b, sa, sc, edge, length = (x[kept] for x in (a, b, sa, sc, edge, length))
        normal = torch.stack((edge[:, 1], -edge[:, 0]), -1) / length[:, None]
        flip = ((sc - sa) * normal).sum(-1) > 0  # point away from the face's own side
        normal = torch.where(flip[:, None], -normal, normal)
        # Stratified per edge: every edge gets ceil(density * length) samples whose weights
        # add up to its exact length (no sample-count noise between edges).
        counts = torch.ceil(density * length.double()).clamp(min=1).long()
        which = torch.repeat_interleave(torch.arange(length.shape[0]), counts)
        first = torch.cumsum(counts, 0) - counts
        slot = (torch.arange(int(counts.sum())) - first[which]).double()
        jitter = torch.rand(slot.shape[0], generator=generator, dtype=torch.float64)
        tau = ((slot + jitter) / counts[which].double()).clamp(0, 1).to(v.dtype)
        weight = (length.double()[which] / counts[which].double()).to(v.dtype)
        a, b = a[which], b[which]
        z_fg = 1.0 / ((1 - tau) / z[a] + tau / z[b])
    # Every vertex is projected differentiably, depth clamped to the near plane so that
    # vertices behind the camera (never read) stay finite in both passes.
    projected = _project(torch.cat((v[:, :2], v[:, 2:].clamp(min=near)), 1), intrinsics)
    start, end = projected.index_select(0, a), projected.index_select(0, b)
    s = (1 - tau)[:, None] * start + tau[:, None] * end
    return s, normal[which], weight, z_fg


def render_edge_sampled(
    caster: MitsubaRayCaster,
    vertices: Sequence[torch.Tensor],
    faces: Sequence[torch.Tensor],
    intrinsics: Intrinsics,
    window: Window,
    spp: int,
    boundary: bool,
    density: float,
    near: float,
    far: float,
    seed: int,
    frame: Similarity | Affine | None = None,
) -> RenderOutput:
    """Render dynamic meshes (plus the caster's static geometry); see the module doc.

    With ``frame`` (one dynamic mesh, no static geometry) ``vertices`` are object-frame:
    the caster keeps them loaded and casts its rays into the object's frame
    (:meth:`MitsubaRayCaster.update`), the derivatives are taken of
    ``frame.apply(vertices)``.

    Torch runs single-threaded meanwhile (:func:`catpose.backend.serial_torch`): the
    torch work between the Dr.Jit kernels is small, and idle torch workers would
    compete with Dr.Jit's for the cores.
    """
    with backend.serial_torch():
        return _render_edge_sampled(
            caster, vertices, faces, intrinsics, window, spp, boundary, density, near, far, seed,
            frame,
        )  # fmt: skip


def _render_edge_sampled(
    caster, vertices, faces, intrinsics, window, spp, boundary, density, near, far, seed, frame
) -> RenderOutput:
    generator = torch.Generator().manual_seed(int(seed))
    loaded = vertices  # what the caster holds: camera-frame, or object-frame with ``frame``
    if frame is not None:
        vertices = [frame.apply(v.to(frame.dtype)) for v in vertices]
    dtype = torch.float64 if any(v.dtype == torch.float64 for v in vertices) else torch.float32
    vertices = [v.to(dtype) for v in vertices]
    h, w = window.height, window.width
    needs_grad = any(_carries_derivatives(v) for v in vertices)
    forward_mode = any(_has_tangent(v) for v in vertices)
    outer = vertices
    if needs_grad and not forward_mode:
        # The derivative-carrying graph is built on detached copies and differentiated
        # by _SerialSubgraph, so that its backward pass also runs single-threaded.
        vertices = [v.detach().requires_grad_() for v in vertices]
    # The silhouette samples need no ray cast: drawn first, while torch workers that a
    # caller's parallel operation left spinning go idle before Dr.Jit builds the BVH.
    silhouette = None
    if boundary and needs_grad:
        silhouette = _silhouette_points(
            vertices, faces, intrinsics, window, density, near, generator
        )
    caster.update(outer if frame is None else loaded, faces, frame)
    primary = caster.primary(intrinsics, window, spp, near, far, seed, with_hits=needs_grad)
    # Rows: object coverage, coverage, coverage-weighted depth, depth; (4, H*W).
    images = tuple(x.to(dtype) for x in primary.images)
    pixels, values = [], []  # zero-valued contributions that carry the derivatives
    if needs_grad and primary.pixel.numel():
        # Interior derivative: each dynamic hit's depth rebuilt from its triangle, entered
        # as (z - stop_gradient(z)) / spp, so values stay Mitsuba's and gradients are exact.
        planes = _face_planes(vertices, faces, primary.mesh, primary.face)
        z = _interior_depth(planes, primary.direction.to(dtype), primary.depth)
        moving = (z - z.detach()) / spp
        zeros = torch.zeros_like(moving)
        pixels.append(primary.pixel)
        values.append(torch.stack((zeros, zeros, moving)))
    if silhouette is not None:
        found = _silhouette_contributions(caster, silhouette, intrinsics, window, near, far)
        pixels.append(found[0])
        values.append(found[1].to(dtype))
    if needs_grad:
        if pixels:
            pixel, value = torch.cat(pixels), torch.cat(values, dim=1)
        else:  # keep the outputs attached even when nothing in view depends on them
            pixel = torch.zeros(1, dtype=torch.long)
            value = (sum(v.sum() for v in vertices) * 0.0).expand(3, 1)
        if forward_mode:
            obj, cover, weighted, depth = _assembled_in_torch(value, pixel, images)
        else:
            value = _SerialSubgraph.apply((value, vertices), *outer)
            obj, cover, weighted, depth = _ZeroValuedContributions.apply(value, pixel, (images,))
    else:
        obj, cover, weighted, depth = images
    obj, cover, weighted, depth = (x.reshape(h, w) for x in (obj, cover, weighted, depth))
    return RenderOutput(depth, obj, cover, weighted, window)


def _silhouette_points(vertices, faces, intrinsics, window, density, near, generator):
    """:func:`_silhouette_samples` of every mesh, concatenated; None when no sample."""
    parts = [
        _silhouette_samples(v, f, intrinsics, window, density, near, generator)
        for v, f in zip(vertices, faces, strict=True)
    ]
    if sum(p[0].shape[0] for p in parts) == 0:
        return None
    return tuple(torch.cat([p[i] for p in parts]) for i in range(4))


def _silhouette_contributions(caster, points, intrinsics, window, near, far):
    """Edge-sampling contributions ``(pixel (N,), values (3, N))`` of the silhouette
    samples ``points`` (:func:`_silhouette_points`) against the loaded scene."""
    s, normal, weight, z_fg = points
    with torch.no_grad():
        sd = s.detach().double()
        n = sd.shape[0]
        col = torch.floor(sd[:, 0] - window.x0 + 0.5).long()
        row = torch.floor(sd[:, 1] - window.y0 + 0.5).long()
        inside = (col >= 0) & (col < window.width) & (row >= 0) & (row < window.height)
        inside &= (z_fg > near) & (z_fg < far)
        # One cast for both questions: is the silhouette point visible, and what lies
        # just outside it (the background the silhouette moves over)?
        found, z = caster.cast_pixels(
            torch.cat((sd, sd + _OUTSIDE_OFFSET_PX * normal.double())), intrinsics, near, far
        )
        point_hit, point_z = found[:n], z[:n]
        bg_mesh, bg_z = found[n:], z[n:]
        visible = (point_hit < 0) | (point_z >= z_fg.double() * (1 - _VISIBILITY_SLACK))
        keep = inside & visible
        bg_any = bg_mesh >= 0
        bg_obj = bg_any & (bg_mesh < caster.num_dynamic)
        delta = torch.stack(
            (
                1.0 - bg_obj.double(),
                1.0 - bg_any.double(),
                z_fg.double() - torch.where(bg_any, bg_z, 0.0),
            )
        )[:, keep]
        pixel = (row * window.width + col)[keep]
    motion = (normal.to(s.dtype) * s).sum(-1)[keep]
    moving = (motion - motion.detach()) * weight[keep].to(s.dtype)
    return pixel, delta.to(s.dtype) * moving
