"""Procedural shape families of the six categories.

Each family maps a parameter vector (a small dataclass, sampled from a seed) to a
closed, manifold, outward-oriented triangle mesh, built from surfaces of
revolution, boxes and cylinders joined by exact boolean unions (manifold3d).
Canonical orientation (before NOCS normalisation): +y up; the mug's handle and the
camera's grip on +x; the camera's lens and the laptop's screen face +z.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

__all__ = [
    "FAMILIES",
    "SPLITS",
    "MovablePart",
    "BottleParams",
    "BowlParams",
    "CanParams",
    "MugParams",
    "LaptopParams",
    "CameraParams",
]

SECTIONS = 48  # around the axis of revolved shapes


@dataclass(frozen=True)
class MovablePart:
    """The part of a family's shape that one parameter moves rigidly or stretches, in
    the family's own coordinates (before NOCS normalisation), about its mean shape.

    Attributes:
        parameter: The family parameter the motion follows (None: a motion that follows
            no single parameter, such as a bowl's taper, which its base radius and its
            flare both change).
        kind: ``"turn"``: the part turns about the line through ``origin`` along
            ``axis`` (the value is the angle, radians, right-handed about ``axis``);
            ``"extend"``: the part stretches along ``axis`` away from the plane through
            ``origin`` normal to it (the value is the factor); ``"slide"``: the part
            between the heights ``stops[0]`` and ``stops[1]`` above the plane through
            ``origin`` (along ``axis``) slides along ``axis`` by the value (a length),
            the shape below it stretching from the plane and the shape between it and
            ``stops[2]`` compressing up to there (a piecewise-linear map of the height;
            nothing above ``stops[2]`` moves); ``"taper"``: every point's distance from
            the line through ``origin`` along ``axis`` is scaled by ``1 + value (a /
            stops[0] - 1/2)``, ``a`` its height above ``origin`` along ``axis`` and
            ``stops[0]`` the shape's height (the mid-height keeps its radius, the top
            widens by ``value / 2`` of it and the bottom narrows as much).
        origin: ``(3,)`` a point of the hinge line or of the plane the part grows from.
        axis: ``(3,)`` unit direction.
        contains: ``(N, 3)`` points -> ``(N,)`` bool: which of the mean shape's points
            belong to the part.
        low, high: The motion's range that the parameter's range allows.
        per_unit: The parameter's change per unit of the motion (degrees per radian for
            a turn; the parameter's mean value for an extension, whose factor multiplies
            it; 1 for a slide, whose length adds to it; unused for a taper).
        at_rest: The motion's value of the mean shape (0 for a turn, a slide or a taper,
            1 for an extension).
        stops: A slide's three heights above ``origin`` along ``axis``: where the part
            starts, where it ends, and the fixed top; a taper's one: the shape's height
            (empty for the other kinds).
    """

    parameter: str | None
    kind: Literal["turn", "extend", "slide", "taper"]
    origin: tuple[float, float, float]
    axis: tuple[float, float, float]
    contains: Callable[[np.ndarray], np.ndarray]
    low: float
    high: float
    per_unit: float
    at_rest: float
    stops: tuple[float, ...] = ()

    def parameter_value(self, mean: float, motion: float) -> float:
        """The family parameter of the shape moved by ``motion`` from the mean shape
        (whose parameter is ``mean``; a motion without one, a taper: ``motion``)."""
        if self.parameter is None:
            return motion
        if self.kind in ("turn", "slide"):
            return mean + self.per_unit * motion
        return self.per_unit * motion


def _taper(low: float, high: float, height: float) -> MovablePart:
    """A taper of the whole shape about the +y axis through the origin, ``height`` high,
    over the values ``[low, high]`` (see :class:`MovablePart`); no family parameter."""
    return MovablePart(
        None,
        "taper",
        (0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        lambda points: np.ones(np.asarray(points).shape[0], dtype=bool),
        low,
        high,
        1.0,
        0.0,
        (height,),
    )


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


SPLITS = ("all", "train", "test")
"""Parts of a family's parameter space: ``test`` is one quadrant of its two
:meth:`~_Params.split_parameters` (the first above its midpoint, the second below), ``train``
the rest, so test shapes are combinations that training never sees."""


@dataclass(frozen=True)
class _Params:
    """Base: ranges are ``{field: (lo, hi)}``; ``sample`` draws each uniformly and
    ``mean`` takes the midpoints (the category template)."""

    @classmethod
    def ranges(cls) -> dict[str, tuple[float, float]]:
        raise TypeError(f"{cls.__name__} is not a shape family (families define their ranges)")

    @classmethod
    def split_parameters(cls) -> tuple[str, str]:
        """The two parameters whose held-out combination makes the ``test`` split."""
        raise TypeError(f"{cls.__name__} is not a shape family")

    @classmethod
    def sample(cls, rng: np.random.Generator, split: str = "all"):
        """Draw every parameter uniformly from its range, within ``split`` (see :data:`SPLITS`).

        Raises:
            InputError: ``split`` is not one of :data:`SPLITS`.
        """
        if split not in SPLITS:
            from catpose.errors import InputError

            raise InputError(f"shape split must be one of {', '.join(SPLITS)}, got {split!r}")
        ranges = cls.ranges()
        while True:  # rejection: the test quadrant is 1/4 of the space, train 3/4
            params = cls(**{f.name: _uniform(rng, *ranges[f.name]) for f in fields(cls)})
            if split == "all" or params.split() == split:
                return params

    def split(self) -> str:
        """``"test"`` if these parameters lie in the held-out quadrant, else ``"train"``."""
        first, second = self.split_parameters()
        ranges = self.ranges()

        def unit(name):
            lo, hi = ranges[name]
            return (getattr(self, name) - lo) / (hi - lo) if hi > lo else 0.5

        return "test" if unit(first) > 0.5 and unit(second) < 0.5 else "train"

    def movable_part(self) -> MovablePart | None:
        """The part of this shape that one parameter moves, or a motion of the whole shape
        that follows no single parameter (a bowl's taper); None: the family has none.

        Only meaningful for the mean shape (the template): the part is found by position.
        """
        return None

    def parts_bounds(self) -> np.ndarray:
        """``(2, 3)`` the bounding box of the built shape (the union's box is its
        parts' box), without building it."""
        return np.asarray(self.build().bounds, dtype=np.float64)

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


def _lerp(lo: float, hi: float, t: float) -> float:
    return lo + (hi - lo) * t


def _difference(solid, cut):
    import trimesh

    return trimesh.boolean.difference([solid, cut], engine="manifold")


def _tube_loop(path: np.ndarray, radius: float, sides: int = 12):
    """A closed tube of circular cross-section along a closed planar path in the x-y plane.

    Args:
        path: ``(N, 3)`` points of the closed centre line (the last joins the first), z = 0.
        radius: Tube radius.
        sides: Vertices around each cross-section.
    """
    import trimesh

    n = len(path)
    tangent = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 0.0, 1.0])  # in the path's plane, perpendicular to it
    angles = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    rings = (
        path[:, None, :]
        + radius * np.cos(angles)[None, :, None] * normal[:, None, :]
        + radius * np.sin(angles)[None, :, None] * np.array([0.0, 0.0, 1.0])
    )
    vertices = rings.reshape(-1, 3)
    faces = []
    for i in range(n):
        j = (i + 1) % n
        for k in range(sides):
            l = (k + 1) % sides
            a, b, c, d = i * sides + k, i * sides + l, j * sides + l, j * sides + k
            faces += [[a, b, c], [a, c, d]]
    mesh = trimesh.Trimesh(vertices, np.asarray(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _superellipse(centre, a: float, b: float, exponent: float, n: int = 40) -> np.ndarray:
    """``(n, 3)`` points of |x/a|^p + |y/b|^p = 1 around ``centre`` in the x-y plane (p = 2:
    an ellipse; larger p: squarer)."""
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    x = centre[0] + a * np.sign(c) * np.abs(c) ** (2 / exponent)
    y = centre[1] + b * np.sign(s) * np.abs(s) ** (2 / exponent)
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def _box(extents, centre):
    import trimesh

    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


@dataclass(frozen=True)
class BottleParams(_Params):
    """Bottles from squat jars to wine bottles (family height 1).

    ``shoulder_shape`` is the exponent of a superellipse quarter from the body to the neck:
    1 a straight slope, 2 a round shoulder, larger values a square one. ``waist`` narrows
    the middle of the body; ``cap`` above 0.03 adds a screw cap of that height (minus 0.03).
    """

    body_radius: float
    body_height: float
    shoulder_height: float
    shoulder_shape: float
    neck_ratio: float
    waist: float
    cap: float

    @classmethod
    def split_parameters(cls):
        return ("body_radius", "neck_ratio")

    @classmethod
    def ranges(cls):
        return {
            "body_radius": (0.11, 0.36),
            "body_height": (0.3, 0.68),
            "shoulder_height": (0.06, 0.24),
            "shoulder_shape": (0.8, 4.0),
            "neck_ratio": (0.22, 0.7),
            "waist": (0.0, 0.14),
            "cap": (0.0, 0.11),
        }

    def _neck_top(self) -> float:
        return max(1.0 - max(self.cap - 0.03, 0.0), self.body_height + self.shoulder_height + 0.05)

    def build(self):
        r, hb, hs = self.body_radius, self.body_height, self.shoulder_height
        rn = max(self.neck_ratio * r, 0.03)
        cap = max(self.cap - 0.03, 0.0)
        neck_top = self._neck_top()
        ts = np.linspace(0.0, 1.0, 9)
        body = [(r * (1 - self.waist * math.sin(math.pi * t) ** 2), hb * t) for t in ts[1:-1]]
        p = self.shoulder_shape
        shoulder = [(rn + (r - rn) * (1 - t**p) ** (1 / p), hb + hs * t) for t in ts]
        profile = [(0.0, 0.0), (r - 0.015, 0.0), (r, 0.015), *body, *shoulder]
        profile += [(rn, neck_top)]
        if cap > 0:
            profile += [(rn * 1.22, neck_top), (rn * 1.22, neck_top + cap)]
            profile += [(0.0, neck_top + cap)]
        else:
            profile += [(rn * 1.12, neck_top), (rn * 1.12, neck_top + 0.02), (0.0, neck_top + 0.02)]
        return _revolve(profile)

    def movable_part(self) -> MovablePart:
        """The shoulder, sliding up the bottle with ``body_height``: the body below it
        stretches from the base, the neck above it shortens up to the neck's top (the
        cap and the bottom stay). Raising ``body_height`` by ``h`` slides the shoulder up
        by ``h``, which is what the profile does: the body's points keep their fraction
        of its height, the neck's their fraction of its length. Inside the range, the
        neck keeps at least 0.05 of length while the neck's top stays where it is."""
        hb, hs, top = self.body_height, self.shoulder_height, self._neck_top()
        tolerance = 1e-4

        def contains(points: np.ndarray) -> np.ndarray:
            height = np.asarray(points, dtype=np.float64)[:, 1]
            return (height > tolerance) & (height < top - tolerance)

        lo, hi = self.ranges()["body_height"]
        high = min(hi, top - 0.05 - hs)  # the neck keeps some length
        return MovablePart(
            "body_height",
            "slide",
            (0.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            contains,
            lo - hb,
            high - hb,
            1.0,
            0.0,
            (hb, hb + hs, top),
        )


@dataclass(frozen=True)
class BowlParams(_Params):
    """Bowls from shallow, plate-like dishes to deep bowls (rim radius 1).

    ``flare`` bends the wall (below 1: steep sides, above 1: a rounded, flaring one);
    ``foot`` above 0.02 adds a foot ring of that height (minus 0.02).
    """

    depth: float
    wall: float
    base_radius: float
    flare: float
    foot: float
    lip: float

    @classmethod
    def split_parameters(cls):
        return ("depth", "flare")

    @classmethod
    def ranges(cls):
        return {
            "depth": (0.1, 1.0),
            "wall": (0.025, 0.08),
            "base_radius": (0.22, 0.65),
            "flare": (0.6, 2.6),
            "foot": (0.0, 0.08),
            "lip": (0.0, 0.06),
        }

    def build(self):
        d, w, rb, k = self.depth, self.wall, self.base_radius, self.flare
        foot = max(self.foot - 0.02, 0.0)
        ts = np.linspace(0.0, 1.0, 14)
        outer = [(rb + (1.0 - rb) * t ** (1 / k), foot + d * t) for t in ts]
        outer[-1] = (1.0 + self.lip, foot + d)
        inner_base = max(rb - w, 0.05)
        inner = [
            (inner_base + (1.0 - w - inner_base) * t ** (1 / k), foot + w + (d - w) * t)
            for t in ts[::-1]
        ]
        inner[0] = (1.0 + self.lip - w, foot + d)
        if foot > 0:
            base = [(0.0, foot), (rb * 0.8, foot), (rb * 0.8, 0.0), (rb, 0.0)]
        else:
            base = [(0.0, 0.0), (rb, 0.0)]
        profile = base + outer[1:] + inner + [(0.0, foot + w)]
        return _revolve(profile)

    def movable_part(self) -> MovablePart:
        """The whole bowl tapering about its axis. The family's base radius and flare
        both change how a bowl narrows to its base; the taper follows neither exactly
        (no parameter), and its range is the one that spans the rim-to-base radius
        ratios of the family's base radii: ``q = (1 + v / 2) / (1 - v / 2)`` from
        ``base_radius / max`` to ``base_radius / min``."""
        lo, hi = self.ranges()["base_radius"]
        ratios = (self.base_radius / hi, self.base_radius / lo)
        low, high = (2 * (q - 1) / (q + 1) for q in ratios)
        return _taper(low, high, max(self.foot - 0.02, 0.0) + self.depth)


@dataclass(frozen=True)
class CanParams(_Params):
    """Cans from tuna tins to tall energy drinks (radius 1): ``height`` 0.7 to 4.8 radii,
    a ``neck`` narrowing the top by that fraction of the radius, a rolled ``rim``."""

    height: float
    neck: float
    neck_height: float
    rim: float

    @classmethod
    def split_parameters(cls):
        return ("height", "neck")

    @classmethod
    def ranges(cls):
        return {
            "height": (0.7, 4.8),
            "neck": (0.0, 0.2),
            "neck_height": (0.05, 0.4),
            "rim": (0.02, 0.08),
        }

    def build(self):
        h, e = self.height, self.rim
        top = 1.0 - self.neck
        hn = min(self.neck_height, 0.3 * h)
        profile = [(0.0, 0.0), (1.0 - 2 * e, 0.0), (1.0, 2 * e), (1.0, h - hn - e)]
        profile += [(top, h - e), (top - e, h), (0.0, h)]
        return _revolve(profile)


@dataclass(frozen=True)
class MugParams(_Params):
    """Mugs from espresso cups to tall travel mugs (family height 1), handle on +x.

    The cup's outer radius at height fraction ``t`` is ``radius * (1 + (taper - 1) t +
    belly sin(pi t) + flare ((t - 0.8) / 0.2)^2 [t > 0.8])``. The handle is a tube along a
    superellipse loop (``squareness`` 2: round, larger: D-shaped to square) reaching
    ``reach`` beyond the wall, ``span`` high (half), centred at ``attach`` of the height;
    the cup's cavity is cut out after the union, so nothing of the loop shows inside.
    """

    radius: float
    taper: float
    belly: float
    flare: float
    wall: float
    span: float
    reach: float
    squareness: float
    thickness: float
    attach: float

    @classmethod
    def split_parameters(cls):
        return ("radius", "squareness")

    @classmethod
    def ranges(cls):
        return {
            "radius": (0.24, 0.8),
            "taper": (0.7, 1.35),
            "belly": (-0.04, 0.14),
            "flare": (0.0, 0.14),
            "wall": (0.025, 0.06),
            "span": (0.16, 0.36),
            "reach": (0.1, 0.32),
            "squareness": (2.0, 6.0),
            "thickness": (0.025, 0.06),
            "attach": (0.38, 0.62),
        }

    def outer_radius(self, y: np.ndarray | float) -> np.ndarray:
        """The cup's outer radius at family height ``y`` (the cup stands on y = 0, top y = 1)."""
        t = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
        rim = np.where(t > 0.8, ((t - 0.8) / 0.2) ** 2, 0.0)
        return self.radius * (
            1 + (self.taper - 1) * t + self.belly * np.sin(math.pi * t) + self.flare * rim
        )

    def build(self, with_handle: bool = True):
        """The mug's mesh (``with_handle=False``: the cup alone, same cavity)."""
        heights = np.linspace(0.0, 1.0, 16)
        outer = [(0.0, 0.0)] + [(float(self.outer_radius(y)), float(y)) for y in heights]
        solid = _revolve(outer + [(0.0, 1.0)])
        w = self.wall
        cavity_heights = np.linspace(w, 1.0, 14)
        cavity = [(0.0, w)] + [(float(self.outer_radius(y)) - w, float(y)) for y in cavity_heights]
        cavity += [(float(self.outer_radius(1.0)) - w, 1.05), (0.0, 1.05)]
        centre_y = self.attach
        span = min(self.span, 0.95 - self.thickness - centre_y, centre_y - self.thickness - 0.05)
        wall_x = float(self.outer_radius(centre_y))
        inset = 0.5 * self.radius
        a = 0.5 * (self.reach + inset)
        loop = _superellipse((wall_x - inset + a, centre_y), a, span, self.squareness)
        if with_handle:
            solid = _union([solid, _tube_loop(loop, self.thickness)])
        return _difference(solid, _revolve(cavity))


@dataclass(frozen=True)
class LaptopParams(_Params):
    """Laptops (width 1): lid opening angle 70-150 deg, base and lid thickness, aspect."""

    depth: float
    thickness: float
    lid_ratio: float
    lid_angle_deg: float

    @classmethod
    def split_parameters(cls):
        return ("lid_angle_deg", "depth")

    @classmethod
    def ranges(cls):
        return {
            "depth": (0.55, 0.8),
            "thickness": (0.015, 0.05),
            "lid_ratio": (0.4, 1.0),
            "lid_angle_deg": (70.0, 150.0),
        }

    def _parts(self):
        import trimesh

        w, d, t = 1.0, self.depth, self.thickness
        tl = max(t * self.lid_ratio, 0.008)
        base = _box([w, t, d], [0.0, t / 2, 0.0])
        lid = _box([w, tl, d], [0.0, tl / 2, d / 2])
        # The lid hinges on the base's back edge (z = -d/2, y = t) and opens towards +z.
        angle = math.radians(self.lid_angle_deg)
        lid.apply_transform(
            trimesh.transformations.rotation_matrix(-(math.pi - angle), [1, 0, 0], [0, 0, 0])
        )
        lid.apply_transform(trimesh.transformations.rotation_matrix(math.pi, [0, 1, 0]))
        lid.apply_translation([0.0, t, -d / 2])
        hinge = trimesh.creation.cylinder(radius=self._hinge_radius(), height=w * 0.98, sections=16)
        hinge.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
        hinge.apply_translation([0.0, t, -d / 2])
        return [base, lid, hinge]

    def _hinge_radius(self) -> float:
        return max(self.thickness, max(self.thickness * self.lid_ratio, 0.008)) * 0.6

    def build(self):
        return _union(self._parts())

    def parts_bounds(self) -> np.ndarray:
        return _bounds_of(self._parts())

    def movable_part(self) -> MovablePart:
        """The lid: every point outside the base and farther from the hinge's axis than
        the hinge's radius. It turns about the hinge's axis; opening it by ``a`` radians
        raises ``lid_angle_deg`` by ``degrees(a)`` (the lid's direction from the hinge is
        ``(0, sin angle, cos angle)``, so the opening turn is about -x)."""
        d, t = self.depth, self.thickness
        origin = np.array([0.0, t, -d / 2])
        radius = self._hinge_radius()
        tolerance = 1e-4

        def contains(points: np.ndarray) -> np.ndarray:
            points = np.asarray(points, dtype=np.float64)
            in_base = (points[:, 1] <= t + tolerance) & (np.abs(points[:, 2]) <= d / 2 + tolerance)
            from_axis = np.linalg.norm(points[:, 1:] - origin[1:], axis=1)
            return ~in_base & (from_axis > radius * (1 + 1e-3))

        lo, hi = self.ranges()["lid_angle_deg"]
        return MovablePart(
            "lid_angle_deg",
            "turn",
            tuple(origin),
            (-1.0, 0.0, 0.0),
            contains,
            math.radians(lo - self.lid_angle_deg),
            math.radians(hi - self.lid_angle_deg),
            math.degrees(1.0),
            0.0,
        )


@dataclass(frozen=True)
class CameraParams(_Params):
    """Cameras (body width 1): compact to DSLR proportions, pancake to zoom lenses, an
    off-centre lens, a grip (above 0.05) and a viewfinder hump (above 0.04)."""

    body_height: float
    body_depth: float
    lens_radius: float
    lens_length: float
    lens_offset: float
    grip: float
    hump: float

    @classmethod
    def split_parameters(cls):
        return ("lens_length", "body_depth")

    @classmethod
    def ranges(cls):
        return {
            "body_height": (0.45, 0.8),
            "body_depth": (0.18, 0.5),
            "lens_radius": (0.14, 0.32),
            "lens_length": (0.05, 0.95),
            "lens_offset": (-0.22, 0.12),
            "grip": (0.0, 0.26),
            "hump": (0.0, 0.24),
        }

    def _lens_radius(self) -> float:
        return min(self.lens_radius, 0.45 * self.body_height)

    def _parts(self):
        import trimesh

        w, h, d = 1.0, self.body_height, self.body_depth
        radius = self._lens_radius()
        parts = [_box([w, h, d], [0.0, 0.0, 0.0])]
        lens = trimesh.creation.cylinder(
            radius=radius, height=self.lens_length + d / 2, sections=32
        )
        lens.apply_translation([self.lens_offset * w, -0.05 * h, (self.lens_length + d / 2) / 2])
        parts.append(lens)
        if self.grip > 0.05:
            g = self.grip * w
            parts.append(_box([g, 0.9 * h, d * 1.5], [0.5 * w - 0.5 * g, -0.03 * h, 0.2 * d]))
        if self.hump > 0.04:
            parts.append(
                _box([0.3 * w, self.hump * h * 2, 0.6 * d], [self.lens_offset * w, 0.5 * h, 0.0])
            )
        return parts

    def build(self):
        return _union(self._parts())

    def parts_bounds(self) -> np.ndarray:
        return _bounds_of(self._parts())

    def movable_part(self) -> MovablePart:
        """The lens in front of the body (``z > depth / 2``, within the lens's radius of
        its axis). It extends along +z away from the body's front face; a factor ``k``
        makes ``lens_length`` ``k`` times the mean's."""
        w, h, d = 1.0, self.body_height, self.body_depth
        radius, tolerance = self._lens_radius(), 1e-4
        centre = np.array([self.lens_offset * w, -0.05 * h])

        def contains(points: np.ndarray) -> np.ndarray:
            points = np.asarray(points, dtype=np.float64)
            off_axis = np.linalg.norm(points[:, :2] - centre, axis=1)
            return (points[:, 2] > d / 2 + tolerance) & (off_axis <= radius * (1 + 1e-3))

        lo, hi = self.ranges()["lens_length"]
        return MovablePart(
            "lens_length",
            "extend",
            (0.0, 0.0, d / 2),
            (0.0, 0.0, 1.0),
            contains,
            lo / self.lens_length,
            hi / self.lens_length,
            self.lens_length,
            1.0,
        )


def _bounds_of(meshes) -> np.ndarray:
    """``(2, 3)`` bounding box of the union of ``meshes`` (that of their vertices)."""
    vertices = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
    return np.stack([vertices.min(0), vertices.max(0)])


FAMILIES = {
    "bottle": BottleParams,
    "bowl": BowlParams,
    "camera": CameraParams,
    "can": CanParams,
    "laptop": LaptopParams,
    "mug": MugParams,
}
