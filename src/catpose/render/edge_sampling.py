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
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import TriangleMesh, edge_neighbours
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
    import torch.autograd.forward_ad as forward_ad

    return forward_ad.unpack_dual(tensor).tangent is not None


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


def _to_torch(values, dtype) -> torch.Tensor:
    """A torch copy of an evaluated Dr.Jit array (``.numpy()`` is a fast view; the
    generic ``np.array`` conversion is hundreds of times slower)."""
    return torch.from_numpy(values.numpy().astype(dtype, copy=True))


def aligned_copy(values: torch.Tensor) -> torch.Tensor:
    """A fresh contiguous copy (torch allocates 64-byte aligned buffers).

    Dr.Jit maps CPU buffers without copying and bakes their alignment into the kernel
    IR: unaligned numpy views would give a new kernel (a recompilation) per call.
    """
    out = torch.empty(values.shape, dtype=values.dtype)
    out.copy_(values)
    return out


class PrimaryPass(NamedTuple):
    """Per-pixel results of the camera rays and the samples that hit dynamic meshes.

    ``object_coverage``, ``coverage`` and ``weighted_depth`` are flat ``(H*W,)``
    float32 images; the other fields describe the dynamic hits: their flat pixel,
    mesh and face index, depth and ray direction (``d_z = 1``).
    """

    object_coverage: torch.Tensor
    coverage: torch.Tensor
    weighted_depth: torch.Tensor
    pixel: torch.Tensor
    mesh: torch.Tensor
    face: torch.Tensor
    depth: torch.Tensor
    direction: torch.Tensor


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
        ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes]
        self.dynamic_ids = ids[: len(sizes)]
        lookup = np.full(max(ids) + 1, -1, dtype=np.int64)
        lookup[ids] = np.arange(len(ids))
        self._lookup = torch.from_numpy(lookup)

    def update(self, vertices: Sequence[torch.Tensor], faces: Sequence[torch.Tensor]) -> None:
        """Load new dynamic vertex positions and faces (rebuilds the BVH)."""
        mi = self._mi
        for i, (v, f) in enumerate(zip(vertices, faces, strict=True)):
            self.params[f"dynamic{i}.vertex_positions"] = mi.Float(
                aligned_copy(v.detach().float().reshape(-1))
            )
            loaded = self._faces[i]
            if loaded is None or loaded.shape != f.shape or not torch.equal(loaded, f):
                self.params[f"dynamic{i}.faces"] = mi.UInt(f.numpy().astype(np.uint32).ravel())
                self._faces[i] = f.clone()
        self.params.update()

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
        Depths and directions stay the camera's.
        """
        if not jitter and spp != 1:
            raise ValueError("rays through pixel centres need spp=1")
        mi, dr = self._mi, self._dr
        h, w = window.height, window.width
        count = h * w * spp
        k = int(round(spp**0.5))
        index = dr.arange(mi.UInt32, count)
        spp_o = dr.opaque(mi.UInt32, spp)
        pixel = index // spp_o
        sub = index - pixel * spp_o
        width_o = dr.opaque(mi.UInt32, w)
        row = pixel // width_o
        col = pixel - row * width_o
        if jitter:
            rng = mi.PCG32(
                size=count, initstate=mi.UInt64(index), initseq=dr.opaque(mi.UInt64, seed)
            )
            jx, jy = rng.next_float32(), rng.next_float32()
        else:
            jx = jy = mi.Float(0.5)
        if k * k == spp and k > 1:
            k_o = dr.opaque(mi.UInt32, k)
            sy = sub // k_o
            sx = sub - sy * k_o
            inv_k = dr.opaque(mi.Float, 1.0 / k)
            jx, jy = (mi.Float(sx) + jx) * inv_k, (mi.Float(sy) + jy) * inv_k
        u = mi.Float(col) + dr.opaque(mi.Float, window.x0 - 0.5) + jx
        v = mi.Float(row) + dr.opaque(mi.Float, window.y0 - 0.5) + jy
        d = mi.Vector3f(
            (u - dr.opaque(mi.Float, intrinsics.cx)) * dr.opaque(mi.Float, 1.0 / intrinsics.fx),
            (v - dr.opaque(mi.Float, intrinsics.cy)) * dr.opaque(mi.Float, 1.0 / intrinsics.fy),
            1.0,
        )
        norm = dr.norm(d)
        unit = d / norm
        start = dr.opaque(mi.Float, near) * norm
        origin, along = unit * start, unit
        if to_scene is not None:
            m = [[dr.opaque(mi.Float, float(x)) for x in row] for row in to_scene.tolist()]

            def linear(v):
                return mi.Vector3f(
                    *(m[r][0] * v.x + m[r][1] * v.y + m[r][2] * v.z for r in range(3))
                )

            origin = linear(origin) + mi.Vector3f(m[0][3], m[1][3], m[2][3])
            along = linear(along)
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
        prim = hit.prim_index
        # One kernel traces the rays; everything below reads its stored results.
        dr.eval(z, object_hit, any_hit, is_dynamic, shape_id, prim)
        if spp == 1:  # one ray per pixel: the per-ray values are the pixel values
            sums = [object_hit, any_hit, z]
        else:
            sums = [
                dr.block_sum(object_hit, spp),
                dr.block_sum(any_hit, spp),
                dr.block_sum(z * inv_spp, spp),
            ]
        if not with_hits:
            dr.eval(*sums)
            images = [_to_torch(x, np.float32) for x in sums]
            empty = torch.zeros(0, dtype=torch.long)
            return PrimaryPass(
                *images,
                empty,
                empty,
                empty,
                torch.zeros(0, dtype=torch.float64),
                torch.zeros((0, 3), dtype=torch.float64),
            )
        chosen = dr.compress(is_dynamic)
        picked = [
            dr.gather(mi.UInt32, pixel, chosen),
            dr.gather(mi.UInt32, shape_id, chosen),
            dr.gather(mi.UInt32, prim, chosen),
            dr.gather(mi.Float, z, chosen),
            dr.gather(mi.Float, d.x, chosen),
            dr.gather(mi.Float, d.y, chosen),
        ]
        dr.eval(*sums, *picked)
        images = [_to_torch(x, np.float32) for x in sums]
        pix, sid, face, z_hit, dx, dy = (x.numpy() for x in picked)
        mesh = self._lookup[torch.from_numpy(sid.astype(np.int64))]
        directions = torch.from_numpy(np.stack([dx, dy, np.ones_like(dx)], -1).astype(np.float64))
        return PrimaryPass(
            *images,
            torch.from_numpy(pix.astype(np.int64)),
            mesh,
            torch.from_numpy(face.astype(np.int64)),
            torch.from_numpy(z_hit.astype(np.float64)),
            directions,
        )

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
            mi.Point3f(*(mi.Float(x) for x in o)), mi.Vector3f(*(mi.Float(x) for x in d))
        )
        ray.maxt = mi.Float(aligned_copy(max_t.detach().float()))
        hit = self.scene.ray_intersect_preliminary(ray, coherent=True)
        shape = dr.reinterpret_array(mi.UInt32, hit.shape)
        dr.eval(hit.t, shape, hit.prim_index)
        t = _to_torch(hit.t, np.float64)
        shape_id = _to_torch(shape, np.int64)
        face = _to_torch(hit.prim_index, np.int64)
        valid = torch.isfinite(t) & (shape_id > 0) & (shape_id < self._lookup.shape[0])
        mesh = torch.where(valid, self._lookup[shape_id.clamp(0, self._lookup.shape[0] - 1)], -1)
        valid &= mesh >= 0
        return CastResult(
            torch.where(valid, t, torch.inf),
            torch.where(valid, mesh, -1),
            torch.where(valid, face, 0),
        )


def _directions(intrinsics: Intrinsics, uv: torch.Tensor) -> torch.Tensor:
    """Unnormalised ray directions with ``d_z = 1`` through full-image pixel coords."""
    return torch.stack(
        (
            (uv[:, 0] - intrinsics.cx) / intrinsics.fx,
            (uv[:, 1] - intrinsics.cy) / intrinsics.fy,
            torch.ones_like(uv[:, 0]),
        ),
        dim=-1,
    )


def _cast_camera_rays(caster, directions, near, far):
    """Cast rays from the near plane along ``directions`` (d_z = 1); returns hits and z."""
    norm = directions.norm(dim=-1)
    unit = directions / norm[:, None]
    start = near * norm  # distance from the camera centre to the near plane along the ray
    hit = caster.cast(unit * start[:, None], unit, (far - near) * norm)
    z = (start + hit.t) / norm  # since d_z = 1 and |d| = norm
    return hit, z


def _face_planes(vertices, faces, mesh_index, face_index) -> torch.Tensor:
    """Plane ``(n, n . p0)`` of each hit face, ``(N, 4)``, with ``n = (p1 - p0) x (p2 - p0)``.

    Planes are formed once per face of each dynamic mesh and then gathered per hit, so
    the per-hit work (and its backward) is a gather, a dot product and a division.
    """
    out = None
    for i, (v, f) in enumerate(zip(vertices, faces, strict=True)):
        p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        normal = torch.linalg.cross(p1 - p0, p2 - p0, dim=-1)
        planes = torch.cat((normal, (normal * p0).sum(-1, keepdim=True)), dim=-1)  # (F, 4)
        if len(vertices) == 1:
            return planes[face_index]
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


_NEIGHBOUR_CACHE: dict[tuple, torch.Tensor] = {}


def _cached_edge_neighbours(faces: torch.Tensor) -> torch.Tensor:
    """:func:`edge_neighbours`, cached by the face array's contents."""
    key = (tuple(faces.shape), hash(faces.numpy().tobytes()))
    found = _NEIGHBOUR_CACHE.get(key)
    if found is None:
        if len(_NEIGHBOUR_CACHE) > 32:
            _NEIGHBOUR_CACHE.clear()
        found = edge_neighbours(faces)
        _NEIGHBOUR_CACHE[key] = found
    return found


def _silhouette_samples(v, f, intrinsics, window, density, near, generator):
    """Stratified samples on the screen-space silhouette edges of one mesh.

    Returns ``(s, normal, weight, z_fg)``: screen points ``(N, 2)`` in full-image pixel
    coordinates (differentiable), outward unit normals ``(N, 2)``, the screen length
    each stands for ``(N,)`` and the silhouette depth ``(N,)`` (the last three detached).
    """
    with torch.no_grad():
        vd = v.detach()
        p0, p1, p2 = vd[f[:, 0]], vd[f[:, 1]], vd[f[:, 2]]
        front = (torch.linalg.cross(p1 - p0, p2 - p0, dim=-1) * (p0 + p1 + p2)).sum(-1) < 0
        across = _cached_edge_neighbours(f)
        boundary = across < 0
        silhouette = boundary | (front[:, None] & ~front[across.clamp(min=0)])
        face_id, edge_id = torch.nonzero(silhouette, as_tuple=True)
        a = f[face_id, (edge_id + 1) % 3]
        b = f[face_id, (edge_id + 2) % 3]
        c = f[face_id, edge_id]
        in_front = (vd[a, 2] > near) & (vd[b, 2] > near) & (vd[c, 2] > near)
        a, b, c = a[in_front], b[in_front], c[in_front]

    def project(points: torch.Tensor) -> torch.Tensor:  # only vertices in front of the camera
        return torch.stack(
            (
                intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx,
                intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy,
            ),
            -1,
        )

    with torch.no_grad():
        sa, sb, sc = project(vd[a]), project(vd[b]), project(vd[c])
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
        a, b, c, sa, sb, sc, edge, length = (x[inside] for x in (a, b, c, sa, sb, sc, edge, length))
        empty = a.shape[0] == 0
    if empty:
        zeros = v.new_zeros((0, 2))
        return zeros, zeros.detach(), zeros[:, 0].detach(), zeros[:, 0].detach()
    with torch.no_grad():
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
        inv_z = (1 - tau) / vd[a[which], 2] + tau / vd[b[which], 2]
        z_fg = 1.0 / inv_z
    s = (1 - tau)[:, None] * project(v[a[which]]) + tau[:, None] * project(v[b[which]])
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
) -> RenderOutput:
    """Render dynamic meshes (plus the caster's static geometry); see the module doc."""
    generator = torch.Generator().manual_seed(int(seed))
    dtype = torch.float64 if any(v.dtype == torch.float64 for v in vertices) else torch.float32
    vertices = [v.to(dtype) for v in vertices]
    caster.update(vertices, faces)
    h, w = window.height, window.width
    needs_grad = any(_carries_derivatives(v) for v in vertices)
    primary = caster.primary(intrinsics, window, spp, near, far, seed, with_hits=needs_grad)
    # Channels: object coverage, coverage, coverage-weighted depth; (3, H*W).
    images = torch.stack((primary.object_coverage, primary.coverage, primary.weighted_depth)).to(
        dtype
    )
    needs_grad = any(_carries_derivatives(v) for v in vertices)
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
    if boundary and needs_grad:
        found = _silhouette_contributions(
            caster, vertices, faces, intrinsics, window, density, near, far, generator
        )
        if found is not None:
            pixels.append(found[0])
            values.append(found[1].to(dtype))
    if pixels:
        images = images.index_add(1, torch.cat(pixels), torch.cat(values, dim=1))
    elif needs_grad:  # keep the outputs attached even when nothing in view depends on them
        images = images + sum(v.sum() for v in vertices) * 0.0
    obj, cover, weighted = images.reshape(3, h, w).unbind(0)
    depth = torch.where(
        cover.detach() > 0, weighted / cover.clamp(min=1e-6), torch.zeros_like(weighted)
    )
    return RenderOutput(depth, obj, cover, weighted, window)


def _silhouette_contributions(
    caster, vertices, faces, intrinsics, window, density, near, far, generator
):
    """Edge-sampling contributions ``(pixel (N,), values (3, N))`` or None when no sample."""
    parts = [
        _silhouette_samples(v, f, intrinsics, window, density, near, generator)
        for v, f in zip(vertices, faces, strict=True)
    ]
    s = torch.cat([p[0] for p in parts])
    if s.shape[0] == 0:
        return None
    normal = torch.cat([p[1] for p in parts])
    weight = torch.cat([p[2] for p in parts])
    z_fg = torch.cat([p[3] for p in parts])
    with torch.no_grad():
        sd = s.detach().double()
        n = sd.shape[0]
        col = torch.floor(sd[:, 0] - window.x0 + 0.5).long()
        row = torch.floor(sd[:, 1] - window.y0 + 0.5).long()
        inside = (col >= 0) & (col < window.width) & (row >= 0) & (row < window.height)
        inside &= (z_fg > near) & (z_fg < far)
        # One cast for both questions: is the silhouette point visible, and what lies
        # just outside it (the background the silhouette moves over)?
        directions = _directions(
            intrinsics, torch.cat((sd, sd + _OUTSIDE_OFFSET_PX * normal.double()))
        )
        hit, z = _cast_camera_rays(caster, directions, near, far)
        point_hit, point_z = hit.mesh[:n], z[:n]
        bg_mesh, bg_z = hit.mesh[n:], z[n:]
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
