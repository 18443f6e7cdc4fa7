"""Differentiable depth rendering with Mitsuba 3, bridged to torch with ``drjit.wrap``."""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from catpose import backend
from catpose.errors import InputError
from catpose.geometry.affine import Affine
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import TriangleMesh
from catpose.geometry.similarity import Similarity
from catpose.render.base import (
    RenderOutput,
    Window,
    canonical_transform,
    check_frame,
    check_mesh_list,
    posed,
)
from catpose.render.edge_sampling import (
    MitsubaRayCaster,
    aligned_copy,
    mitsuba_mesh,
    render_edge_sampled,
)
from catpose.render.integrator import register_depth_integrator

__all__ = ["MitsubaDepthRenderer"]


@dataclass
class _SceneSlot:
    """A loaded Mitsuba scene for one combination of window size and mesh sizes."""

    scene: object
    params: object
    integrator: object
    dynamic_keys: list[str]
    static_keys: list[str]


class MitsubaDepthRenderer:
    """Camera-space z-depth of triangle meshes, differentiable in their vertices.

    Renders on Mitsuba's LLVM (or CUDA) backend. With ``boundary=True`` gradients
    include the motion of silhouettes across pixels; with ``boundary=False`` they are
    interior (per-hit) derivatives only, like Mitsuba's ``aov`` depth. Two
    estimators of the same quantities:

    * ``"edge"`` (default, :mod:`catpose.render.edge_sampling`): Mitsuba casts the
      rays; depth and its interior derivative are rebuilt in torch from the hit
      triangles; silhouette derivatives come from edge sampling stratified along the
      silhouette (``silhouette_density`` samples per pixel of silhouette length).
    * ``"projective"`` (:mod:`catpose.render.integrator`): Mitsuba's own projective
      sampling (``PSIntegrator``) with ``silhouette_spp`` silhouette samples per
      *image* pixel, bridged with ``drjit.wrap``; intrinsics are honoured through a
      canonical square-pixel camera and a z-preserving linear map of the geometry
      (:func:`canonical_transform`).

    Both honour intrinsics exactly (``fx != fy``, any principal point, OpenCV pixel
    centres) and render windows of the image. Scenes are cached per window size and
    mesh sizes, so calls with the same sizes never recompile kernels.

    Args:
        intrinsics: The camera (the image the windows are cut from).
        spp: Samples per pixel of the primal render and the interior derivative.
        boundary: Include silhouette (boundary) gradients.
        estimator: ``"edge"`` or ``"projective"``.
        silhouette_density: Edge samples per pixel of silhouette length (``"edge"``).
        silhouette_spp: Silhouette samples per image pixel (``"projective"``; default
            ``spp``).
        near, far: Clip planes on camera z in metres.
        static_geometry: Camera-frame meshes that occlude and contribute depth but
            carry no gradient (a table plane, other objects).
        max_cached_scenes: How many scene/size combinations stay compiled.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        spp: int = 4,
        boundary: bool = True,
        estimator: str = "edge",
        silhouette_density: float = 2.0,
        silhouette_spp: int | None = None,
        near: float = 1e-3,
        far: float = 100.0,
        static_geometry: Sequence[TriangleMesh] = (),
        max_cached_scenes: int = 8,
    ):
        if not isinstance(intrinsics, Intrinsics):
            raise InputError("intrinsics must be a catpose.geometry.Intrinsics")
        if int(spp) < 1:
            raise InputError(f"spp must be at least 1, got {spp}")
        silhouette_spp = int(spp) if silhouette_spp is None else int(silhouette_spp)
        if silhouette_spp < 0 or (boundary and silhouette_spp == 0):
            raise InputError("silhouette_spp must be >= 1 with boundary=True (0 disables the term)")
        if not 0 < near < far:
            raise InputError(f"need 0 < near < far, got near={near}, far={far}")
        if estimator not in ("edge", "projective"):
            raise InputError(f"estimator must be 'edge' or 'projective', got {estimator!r}")
        if not silhouette_density > 0:
            raise InputError(f"silhouette_density must be positive, got {silhouette_density}")
        self.estimator = estimator
        self.silhouette_density = float(silhouette_density)
        self.intrinsics = intrinsics
        self.spp = int(spp)
        self.boundary = bool(boundary)
        self.silhouette_spp = silhouette_spp if boundary else 0
        self.near, self.far = float(near), float(far)
        self.max_cached_scenes = int(max_cached_scenes)
        self._focal = float(intrinsics.fy)
        # Jittered strata when the count allows it: far less noise on smooth depth.
        self.sampler = "stratified" if math.isqrt(self.spp) ** 2 == self.spp else "independent"
        self._scenes: OrderedDict[tuple, _SceneSlot] = OrderedDict()
        self._calls = 0
        self.static_geometry = list(static_geometry)

    # ------------------------------------------------------------------ static geometry
    @property
    def static_geometry(self) -> list[TriangleMesh]:
        return self._static

    @static_geometry.setter
    def static_geometry(self, meshes: Sequence[TriangleMesh]) -> None:
        meshes = list(meshes)
        for mesh in meshes:
            if not isinstance(mesh, TriangleMesh):
                raise InputError("static_geometry must be a sequence of catpose TriangleMesh")
        self._static = meshes
        self._scenes.clear()

    # ------------------------------------------------------------------ scenes
    def _build(self, window: Window, sizes: tuple[tuple[int, int], ...]) -> _SceneSlot:
        mi = backend.mitsuba()
        dr = backend.drjit()
        integrator_name = register_depth_integrator()
        fov = math.degrees(2 * math.atan(window.width / (2 * self._focal)))
        scene_dict: dict = {
            "type": "scene",
            "sensor": {
                "type": "perspective",
                "fov": fov,
                "fov_axis": "x",
                "near_clip": self.near,
                "far_clip": self.far,
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]
                ),
                "film": {
                    "type": "hdrfilm",
                    "width": window.width,
                    "height": window.height,
                    "rfilter": {"type": "box"},
                    "pixel_format": "rgb",
                    "sample_border": True,
                },
                "sampler": {"type": self.sampler, "sample_count": self.spp},
            },
            "integrator": {"type": integrator_name, "sppc": self.spp, "sppp": self.silhouette_spp},
        }
        dynamic_keys, static_keys, static_meshes = [], [], []
        for i, (num_v, num_f) in enumerate(sizes):
            name = f"dynamic{i}"
            scene_dict[name] = mitsuba_mesh(name, num_v, num_f)
            dynamic_keys.append(name)
        for i, mesh in enumerate(self._static):
            name = f"static{i}"
            shape = mitsuba_mesh(name, mesh.num_vertices, mesh.num_faces, faces=mesh.faces)
            scene_dict[name] = shape
            static_keys.append(name)
            static_meshes.append(shape)
        scene = mi.load_dict(scene_dict)
        integrator = scene.integrator()
        integrator.static_ids = [
            int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in static_meshes
        ]
        return _SceneSlot(scene, mi.traverse(scene), integrator, dynamic_keys, static_keys)

    def _caster(self, sizes: tuple[tuple[int, int], ...]) -> MitsubaRayCaster:
        key = ("edge", sizes)
        caster = self._scenes.get(key)
        if caster is None:
            caster = MitsubaRayCaster(sizes, self._static)
            self._scenes[key] = caster
            while len(self._scenes) > self.max_cached_scenes:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(key)
        return caster

    def _slot(self, window: Window, sizes: tuple[tuple[int, int], ...]) -> _SceneSlot:
        key = (window.width, window.height, sizes)
        slot = self._scenes.get(key)
        if slot is None:
            slot = self._build(window, sizes)
            self._scenes[key] = slot
            while len(self._scenes) > self.max_cached_scenes:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(key)
        return slot

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        vertices: torch.Tensor | Sequence[torch.Tensor],
        faces: torch.Tensor | Sequence[torch.Tensor],
        seed: int | None = None,
        window: Window | None = None,
        frame: Similarity | Affine | None = None,
    ) -> RenderOutput:
        """Render one or several meshes (plus the static geometry) to depth.

        Args:
            vertices: ``(V, 3)`` camera-frame vertices in metres (float32/64), or a
                sequence of them for several meshes in one image.
            faces: ``(F, 3)`` integer faces, or a sequence matching ``vertices``.
            seed: Monte Carlo seed (default: a fresh one per call).
            window: Part of the image to render (default: the whole image).
            frame: Object-to-camera similarity or affine map (a stretched pose,
                :meth:`catpose.geometry.Affine.stretched`): ``vertices`` are object-frame
                and are rendered as ``frame.apply(vertices)``, differentiable in both. With the
                edge estimator, one mesh and no static geometry the BVH then holds the
                object-frame mesh and is not rebuilt while only ``frame`` changes
                (refinement loops: a rebuild is ~1.5 us per face, 2-5 ms a template).

        Returns:
            :class:`RenderOutput` of the window, float32, differentiable in ``vertices``.

        Raises:
            InputError: empty meshes, NaN vertices, faces out of range, wrong
                shapes/dtypes. A mesh entirely behind the camera renders empty.
        """
        mi = backend.mitsuba()
        dr = backend.drjit()
        checked = check_mesh_list(vertices, faces)
        rigid = frame is not None and self.estimator == "edge" and len(checked) == 1
        rigid = rigid and not self._static
        if frame is not None and not rigid:  # no faster path: pose the vertices here
            moved = posed([v for v, _ in checked], frame)
            checked = [(v, f) for v, (_, f) in zip(moved, checked, strict=True)]
        elif rigid:
            check_frame(frame)
        window = window or Window.full(self.intrinsics)
        if window.width < 1 or window.height < 1:
            raise InputError(f"window must have a positive size, got {window}")
        sizes = tuple((int(v.shape[0]), int(f.shape[0])) for v, f in checked)
        if seed is None:
            seed = self._calls
        self._calls += 1
        seed = int(seed) & 0x7FFFFFFF
        if self.estimator == "edge":
            caster = self._caster(sizes)
            return render_edge_sampled(
                caster, [v for v, _ in checked], [f for _, f in checked], self.intrinsics, window,
                self.spp, self.boundary, self.silhouette_density, self.near, self.far, seed,
                frame if rigid else None,
            )  # fmt: skip
        slot = self._slot(window, sizes)
        params = slot.params

        transform = canonical_transform(self.intrinsics, window, self._focal)
        for key, (_, f) in zip(slot.dynamic_keys, checked, strict=True):
            params[f"{key}.faces"] = mi.UInt(f.numpy().astype(np.uint32).ravel())
        for key, mesh in zip(slot.static_keys, self._static, strict=True):
            moved = mesh.vertices.double() @ transform.T
            params[f"{key}.vertex_positions"] = mi.Float(aligned_copy(moved.float().reshape(-1)))
        flat = [
            (v.to(torch.float32) @ transform.to(torch.float32).T).reshape(-1).contiguous()
            for v, _ in checked
        ]

        keys = [f"{key}.vertex_positions" for key in slot.dynamic_keys]

        @dr.wrap(source="torch", target="drjit")
        def render_channels(*positions):
            for key, value in zip(keys, positions, strict=True):
                params[key] = value.array if hasattr(value, "array") else value
            params.update()
            return mi.render(slot.scene, params, seed=seed)

        image = render_channels(*flat)  # (h, w, 3) torch
        object_cov, any_cov, weighted = image[..., 0], image[..., 1], image[..., 2]
        depth = torch.where(
            any_cov > 0, weighted / any_cov.clamp(min=1e-6), torch.zeros_like(weighted)
        )
        return RenderOutput(depth, object_cov, any_cov, weighted, window)
