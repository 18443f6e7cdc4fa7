"""Procedural shape families of the six categories.

Each family maps a parameter vector (a small dataclass, sampled from a seed) to a
closed, manifold, outward-oriented triangle mesh, built from surfaces of
revolution, boxes and cylinders joined by exact boolean unions (manifold3d).
Canonical orientation (before NOCS normalisation): +y up; the mug's handle and the
camera's grip on +x; the camera's lens and the laptop's screen face +z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "FAMILIES",
    "BottleParams",
    "BowlParams",
    "CanParams",
    "MugParams",
    "LaptopParams",
    "CameraParams",
]

SECTIONS = 48  # around the axis of revolved shapes


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


@dataclass(frozen=True)
class _Params:
    """Base: ranges are ``{field: (lo, hi)}``; ``sample`` draws each uniformly and
    ``mean`` takes the midpoints (the category template)."""

    @classmethod
    def ranges(cls) -> dict[str, tuple[float, float]]:
        raise TypeError(f"{cls.__name__} is not a shape family (families define their ranges)")

    @classmethod
    def sample(cls, rng: np.random.Generator):
        ranges = cls.ranges()
        return cls(**{f.name: _uniform(rng, *ranges[f.name]) for f in fields(cls)})

    @classmethod
    def mean(cls):
        ranges = cls.ranges()
        return cls(**{f.name: 0.5 * (ranges[f.name][0] + ranges[f.name][1]) for f in fields(cls)})


def _revolve(profile: list[tuple[float, float]]):
    """Revolve a (radius, height) profile from the axis back to the axis around +y."""
    import trimesh

    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=SECTIONS)
    if mesh.volume < 0:
        mesh.invert()
    mesh.apply_transform(
        trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0])
    )  # z-up -> y-up
    return mesh


def _arc(centre: tuple[float, float], radius: float, start: float, stop: float, n: int):
    return [
        (centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a))
        for a in np.linspace(start, stop, n)
    ]


def _union(meshes):
    import trimesh

    return trimesh.boolean.union(meshes, engine="manifold")


@dataclass(frozen=True)
class BottleParams(_Params):
    body_radius: float
    body_height: float
    shoulder_height: float
    neck_radius: float
    neck_length: float

    @classmethod
    def ranges(cls):
        return {
            "body_radius": (0.16, 0.26),
            "body_height": (0.45, 0.65),
            "shoulder_height": (0.08, 0.2),
            "neck_radius": (0.05, 0.09),
            "neck_length": (0.12, 0.3),
        }

    def build(self):
        r, h, s, rn, ln = (
            self.body_radius,
            self.body_height,
            self.shoulder_height,
            self.neck_radius,
            self.neck_length,
        )
        profile = [(0.0, 0.0), (r - 0.02, 0.0)] + _arc((r - 0.02, 0.02), 0.02, -math.pi / 2, 0, 4)[
            1:
        ]
        profile += [(r, h)]
        profile += [(rn + (r - rn) * (1 - t) ** 1.5, h + s * t) for t in np.linspace(0.1, 1.0, 8)]
        profile += [
            (rn, h + s + ln),
            (rn * 1.15, h + s + ln),
            (rn * 1.15, h + s + ln + 0.04),
            (0.0, h + s + ln + 0.04),
        ]
        return _revolve(profile)


@dataclass(frozen=True)
class BowlParams(_Params):
    radius: float
    depth: float
    wall: float
    foot_radius: float
    flare: float

    @classmethod
    def ranges(cls):
        return {
            "radius": (0.5, 0.6),
            "depth": (0.22, 0.34),
            "wall": (0.02, 0.04),
            "foot_radius": (0.18, 0.28),
            "flare": (0.6, 1.4),
        }

    def build(self):
        r, d, w, rf, k = self.radius, self.depth, self.wall, self.foot_radius, self.flare
        ts = np.linspace(0.0, 1.0, 14)
        outer = [(rf + (r - rf) * t ** (1 / k), d * t) for t in ts]
        inner = [
            (max(rf - w, 0.02) + (r - w - max(rf - w, 0.02)) * t ** (1 / k), w + (d - w) * t)
            for t in ts[::-1]
        ]
        profile = [(0.0, 0.0)] + outer + inner + [(0.0, w)]
        return _revolve(profile)


@dataclass(frozen=True)
class CanParams(_Params):
    radius: float
    height: float
    rim: float

    @classmethod
    def ranges(cls):
        return {"radius": (0.18, 0.3), "height": (0.6, 0.9), "rim": (0.01, 0.025)}

    def build(self):
        r, h, e = self.radius, self.height, self.rim
        profile = [(0.0, 0.0), (r - 2 * e, 0.0), (r, 2 * e), (r, h - 2 * e), (r - e, h), (0.0, h)]
        return _revolve(profile)


@dataclass(frozen=True)
class MugParams(_Params):
    radius: float
    height: float
    wall: float
    handle_size: float
    handle_height: float
    handle_thickness: float

    @classmethod
    def ranges(cls):
        return {
            "radius": (0.32, 0.45),
            "height": (0.8, 1.1),
            "wall": (0.03, 0.06),
            "handle_size": (0.22, 0.34),
            "handle_height": (0.4, 0.6),
            "handle_thickness": (0.035, 0.06),
        }

    def build(self):
        import trimesh

        r, h, w = self.radius, self.height, self.wall
        cup = _revolve([(0.0, 0.0), (r, 0.0), (r, h), (r - w, h), (r - w, w), (0.0, w)])
        handle = trimesh.creation.torus(
            major_radius=self.handle_size * h * 0.8,
            minor_radius=self.handle_thickness * h,
            major_sections=32,
            minor_sections=12,
        )
        # The torus ring lies in the x-y plane, centred beside the wall at the handle height.
        handle.apply_translation([r + 0.35 * self.handle_size * h, self.handle_height * h, 0.0])
        return _union([cup, handle])


@dataclass(frozen=True)
class LaptopParams(_Params):
    width: float
    depth: float
    thickness: float
    lid_angle_deg: float

    @classmethod
    def ranges(cls):
        return {
            "width": (1.0, 1.0),
            "depth": (0.62, 0.75),
            "thickness": (0.02, 0.04),
            "lid_angle_deg": (60.0, 130.0),
        }

    def build(self):
        import trimesh

        w, d, t = self.width, self.depth, self.thickness
        base = trimesh.creation.box(extents=[w, t, d])
        base.apply_translation([0.0, t / 2, 0.0])
        lid = trimesh.creation.box(extents=[w, t * 0.8, d])
        # The lid hinges on the base's back edge (z = -d/2, y = t) and opens towards +z.
        lid.apply_translation([0.0, t * 0.4, d / 2])
        angle = math.radians(self.lid_angle_deg)
        lid.apply_transform(
            trimesh.transformations.rotation_matrix(-(math.pi - angle), [1, 0, 0], [0, 0, 0])
        )
        lid.apply_transform(trimesh.transformations.rotation_matrix(math.pi, [0, 1, 0]))
        lid.apply_translation([0.0, t, -d / 2])
        hinge = trimesh.creation.cylinder(radius=t * 0.6, height=w * 0.98, sections=16)
        hinge.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
        hinge.apply_translation([0.0, t, -d / 2])
        return _union([base, lid, hinge])


@dataclass(frozen=True)
class CameraParams(_Params):
    body_width: float
    body_height: float
    body_depth: float
    lens_radius: float
    lens_length: float
    grip: float

    @classmethod
    def ranges(cls):
        return {
            "body_width": (1.0, 1.0),
            "body_height": (0.55, 0.75),
            "body_depth": (0.3, 0.45),
            "lens_radius": (0.18, 0.28),
            "lens_length": (0.2, 0.6),
            "grip": (0.12, 0.22),
        }

    def build(self):
        import trimesh

        w, h, d = self.body_width, self.body_height, self.body_depth
        body = trimesh.creation.box(extents=[w, h, d])
        lens = trimesh.creation.cylinder(
            radius=self.lens_radius, height=self.lens_length + d / 2, sections=32
        )
        lens.apply_translation([-0.08 * w, -0.05 * h, (self.lens_length + d / 2) / 2])
        grip = trimesh.creation.box(extents=[self.grip * w, 0.9 * h, d * 1.35])
        grip.apply_translation([0.5 * w - 0.5 * self.grip * w, -0.03 * h, 0.1 * d])
        finder = trimesh.creation.box(extents=[0.3 * w, 0.16 * h, 0.6 * d])
        finder.apply_translation([-0.08 * w, 0.5 * h + 0.06 * h, 0.0])
        return _union([body, lens, grip, finder])


FAMILIES = {
    "bottle": BottleParams,
    "bowl": BowlParams,
    "camera": CameraParams,
    "can": CanParams,
    "laptop": LaptopParams,
    "mug": MugParams,
}
